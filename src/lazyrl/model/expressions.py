"""The feature-expression language: its allow-list and its checked parser (paper §3.1).

A DPN node's mean is a linear combination ``θᵀφ(parents)`` of features of its parents
(docs/design.md §4.2). A feature is written as a string over named variables —
``"x"``, ``"v*a"``, ``"sin(theta)"``, ``"x**2"`` — so that a structure can be saved and put
in a config file, or given as a Python callable.

Strings are parsed with :mod:`ast` and every node of the tree is checked against an
allow-list: numbers, names, ``+ - * / **``, unary ``-``/``+``, the functions
``sin cos tan exp log sqrt abs tanh`` (one argument), ``min max`` (two or more,
elementwise) and ``clip(x, lo, hi)``, the constant ``pi``, and comparisons
``< <= > >= == !=`` (chains allowed) giving 0/1. The tables below map each allowed
construct to the numpy function that computes it; :mod:`lazyrl.model.features` compiles
checked trees into instructions of those functions (never ``eval`` of the text).
"""

from __future__ import annotations

import ast
import inspect
import math
import operator
from collections.abc import Callable, Sequence
from typing import Any, Union

import numpy as np

FeatureLike = Union[str, Callable[..., Any]]  # noqa: UP007 (a runtime alias on Python 3.10)
"""A feature as a user writes it: an expression string or a Python callable whose
parameter names are variable names (``lambda x, v: x * v``)."""

MAX_EXPRESSION_LENGTH = 2000
"""Longer expression strings are refused (the parser's recursion is not for hostile input)."""


def _indicator(compare: np.ufunc, name: str) -> Callable[[Any, Any], Any]:
    """``compare(a, b)`` as 0/1 float64 (a comparison's value in a feature), as the
    module-level function ``name``: pickle and the checkpoint tables find it by that name."""

    def indicator(a: Any, b: Any) -> Any:
        return compare(a, b).astype(np.float64)

    indicator.__name__ = indicator.__qualname__ = name
    return indicator


_less = _indicator(np.less, "_less")
_less_equal = _indicator(np.less_equal, "_less_equal")
_greater = _indicator(np.greater, "_greater")
_greater_equal = _indicator(np.greater_equal, "_greater_equal")
_equal = _indicator(np.equal, "_equal")
_not_equal = _indicator(np.not_equal, "_not_equal")


def _fold(combine: np.ufunc, name: str) -> Callable[..., Any]:
    """``combine`` folded over two or more arguments, elementwise (a feature's ``min`` and
    ``max``), as the module-level function ``name``, likewise."""

    def fold(*args: Any) -> Any:
        out = args[0]
        for a in args[1:]:
            out = combine(out, a)
        return out

    fold.__name__ = fold.__qualname__ = name
    return fold


_min = _fold(np.minimum, "_min")
_max = _fold(np.maximum, "_max")


# Module-level callables only, so compiled programs (and the DPN holding them) pickle.
_BINARY: dict[type, Callable[[Any, Any], Any]] = {
    ast.Add: operator.add,
    ast.Sub: operator.sub,
    ast.Mult: operator.mul,
    ast.Div: operator.truediv,
    ast.Pow: operator.pow,
}
_UNARY: dict[type, Callable[[Any], Any]] = {ast.USub: operator.neg, ast.UAdd: operator.pos}
_COMPARE: dict[type, Callable[[Any, Any], Any]] = {
    ast.Lt: _less,
    ast.LtE: _less_equal,
    ast.Gt: _greater,
    ast.GtE: _greater_equal,
    ast.Eq: _equal,
    ast.NotEq: _not_equal,
}
FUNCTIONS: dict[str, tuple[Callable[..., Any], int, int | None]] = {
    # name: (function, min args, max args)
    "sin": (np.sin, 1, 1),
    "cos": (np.cos, 1, 1),
    "tan": (np.tan, 1, 1),
    "exp": (np.exp, 1, 1),
    "log": (np.log, 1, 1),
    "sqrt": (np.sqrt, 1, 1),
    "abs": (np.abs, 1, 1),
    "tanh": (np.tanh, 1, 1),
    "min": (_min, 2, None),
    "max": (_max, 2, None),
    "clip": (np.clip, 3, 3),
}
"""The functions a feature expression may call: ``name -> (function, min, max args)``."""
CONSTANTS: dict[str, float] = {"pi": math.pi}
"""Named constants a feature expression may use."""
RESERVED_NAMES: frozenset[str] = frozenset(FUNCTIONS) | frozenset(CONSTANTS)
"""Names no variable may take."""

def parse_expression(expr: str, variables: Sequence[str]) -> ast.Expression:
    """Parse ``expr`` and check every node against the allow-list.

    Parameters
    ----------
    expr : str
        The feature expression, e.g. ``"sin(theta) / (4/3 - 0.09 * cos(theta)**2)"``.
    variables : sequence of str
        The names it may use.

    Returns
    -------
    ast.Expression
        The checked tree.

    Raises
    ------
    ValueError
        Naming the expression and the offending part.
    """
    if len(expr) > MAX_EXPRESSION_LENGTH:
        raise ValueError(f"feature expression longer than {MAX_EXPRESSION_LENGTH} characters")
    try:
        tree = ast.parse(expr.strip(), mode="eval")
    except (SyntaxError, RecursionError, MemoryError) as exc:
        raise ValueError(f"feature {_short(expr)} is not a valid expression: {exc}") from None
    try:
        _check(tree.body, expr, frozenset(variables))
    except RecursionError:
        raise ValueError(f"feature {_short(expr)} is nested too deeply") from None
    return tree


def _check(node: ast.AST, expr: str, allowed: frozenset[str]) -> None:
    """Check one node of the tree and recurse into its operands (never into a callee)."""

    def bad(what: str) -> ValueError:
        return ValueError(
            f"feature {_short(expr)}: {what} {_short(_source(node))} is not allowed"
        )

    children: list[ast.AST]
    if isinstance(node, ast.Constant):
        if isinstance(node.value, bool) or not isinstance(node.value, (int, float)):
            raise bad("the constant")
        # every constant becomes a float64: a 400-digit integer overflows (OverflowError
        # when compiled) and 1e999 parses as inf, which would poison every fit with it
        try:
            finite = math.isfinite(float(node.value))
        except OverflowError:
            finite = False
        if not finite:
            text = ast.get_source_segment(expr.strip(), node) or _source(node)
            raise ValueError(
                f"feature {_short(expr)}: the constant {_short(text)} is not a finite "
                "float64 number (its magnitude must stay below about 1.8e308)"
            )
        children = []
    elif isinstance(node, ast.Name):
        if node.id in FUNCTIONS:
            raise ValueError(f"feature {_short(expr)}: the function {node.id!r} is used as a value")
        if node.id not in allowed and node.id not in CONSTANTS:
            raise ValueError(
                f"feature {_short(expr)}: unknown name {node.id!r} "
                f"(known variables: {sorted(allowed)})"
            )
        children = []
    elif isinstance(node, ast.BinOp):
        if type(node.op) not in _BINARY:
            raise bad("the operator in")
        children = [node.left, node.right]
    elif isinstance(node, ast.UnaryOp):
        if type(node.op) not in _UNARY:
            raise bad("the operator in")
        children = [node.operand]
    elif isinstance(node, ast.Compare):
        if any(type(op) not in _COMPARE for op in node.ops):
            raise bad("the comparison")
        children = [node.left, *node.comparators]
    elif isinstance(node, ast.Call):
        name = node.func.id if isinstance(node.func, ast.Name) else None
        if name not in FUNCTIONS:
            raise bad("the call")
        if node.keywords or any(isinstance(a, ast.Starred) for a in node.args):
            raise bad("keyword or starred arguments in")
        _, lo, hi = FUNCTIONS[name]
        n = len(node.args)
        if n < lo or (hi is not None and n > hi):
            want = f"{lo}" if lo == hi else f"at least {lo}"
            raise ValueError(f"feature {_short(expr)}: {name}() takes {want} argument(s), got {n}")
        children = list(node.args)
    else:
        raise bad(f"the construct ({type(node).__name__})")
    for child in children:
        _check(child, expr, allowed)


def _short(expr: str, limit: int = 120) -> str:
    """The expression's repr, shortened for error messages."""
    text = repr(expr)
    return text if len(text) <= limit else text[: limit - 5] + "...'"


def _source(node: ast.AST) -> str:
    try:
        return ast.unparse(node)
    except Exception:  # pragma: no cover - unparse handles every parsed node
        return type(node).__name__


def callable_inputs(fn: Callable[..., Any], variables: Sequence[str]) -> tuple[str, ...]:
    """Return the variable names a callable feature takes, from its parameter names.

    Raises
    ------
    ValueError
        If a parameter is not a known variable, or the callable takes ``*args``/``**kw``.
    """
    name = getattr(fn, "__name__", repr(fn))
    try:
        params = inspect.signature(fn).parameters.values()
    except (TypeError, ValueError) as exc:
        raise ValueError(f"feature callable {name}: cannot read its signature") from exc
    inputs = []
    for p in params:
        if p.kind in (p.VAR_POSITIONAL, p.VAR_KEYWORD):
            raise ValueError(f"feature callable {name}: *args/**kwargs are not allowed")
        if p.name not in variables:
            raise ValueError(
                f"feature callable {name}: unknown name {p.name!r} "
                f"(known variables: {sorted(variables)})"
            )
        inputs.append(p.name)
    return tuple(inputs)


def feature_inputs(feature: FeatureLike, variables: Sequence[str]) -> tuple[str, ...]:
    """Return the variable names a feature uses (in first-use order), after checking it."""
    if isinstance(feature, str):
        tree = parse_expression(feature, variables)
        seen: dict[str, None] = {}
        for node in ast.walk(tree):
            if isinstance(node, ast.Name) and node.id in variables:
                seen[node.id] = None
        return tuple(seen)
    if callable(feature):
        return callable_inputs(feature, variables)
    raise TypeError(f"a feature must be a string or a callable, got {feature!r}")


def feature_label(feature: FeatureLike) -> str:
    """A readable name of a feature: the expression, or the callable's name."""
    if isinstance(feature, str):
        return feature.strip()
    return getattr(feature, "__name__", repr(feature))


__all__ = [
    "CONSTANTS",
    "FUNCTIONS",
    "MAX_EXPRESSION_LENGTH",
    "RESERVED_NAMES",
    "FeatureLike",
    "callable_inputs",
    "feature_inputs",
    "feature_label",
    "parse_expression",
]
