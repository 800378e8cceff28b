"""Feature expressions φ over named variables (the paper's "sufficient statistics", §3.1).

A DPN node's mean is a linear combination ``θᵀφ(parents)`` of features of its parents
(DESIGN.md "The DPN model"). A feature is written as a string over named variables —
``"x"``, ``"v*a"``, ``"sin(theta)"``, ``"x**2"`` — so that a structure can be saved and put
in a config file, or given as a Python callable.

Strings are parsed with :mod:`ast` and every node of the tree is checked against an
allow-list: numbers, names, ``+ - * / **``, unary ``-``/``+``, the functions
``sin cos tan exp log sqrt abs tanh`` (one argument), ``min max`` (two or more,
elementwise) and ``clip(x, lo, hi)``, the constant ``pi``, and comparisons
``< <= > >= == !=`` (chains allowed) giving 0/1. The checked tree is then translated into a
flat list of numpy instructions (never ``eval`` of the text). :class:`FeatureProgram`
compiles many expressions into one instruction list with common subexpressions shared, so
``cos(theta)`` used by five features is computed once per batch.
"""

from __future__ import annotations

import ast
import inspect
import math
import operator
from collections.abc import Callable, Mapping, Sequence
from typing import Any, Union, cast

import numpy as np
from numpy.typing import ArrayLike

from lazyrl.types import FloatArray

FeatureLike = Union[str, Callable[..., Any]]  # noqa: UP007 (a runtime alias on Python 3.10)
"""A feature as a user writes it: an expression string or a Python callable whose
parameter names are variable names (``lambda x, v: x * v``)."""

MAX_EXPRESSION_LENGTH = 2000
"""Longer expression strings are refused (the parser's recursion is not for hostile input)."""


def _less(a: Any, b: Any) -> Any:
    return np.less(a, b).astype(np.float64)


def _less_equal(a: Any, b: Any) -> Any:
    return np.less_equal(a, b).astype(np.float64)


def _greater(a: Any, b: Any) -> Any:
    return np.greater(a, b).astype(np.float64)


def _greater_equal(a: Any, b: Any) -> Any:
    return np.greater_equal(a, b).astype(np.float64)


def _equal(a: Any, b: Any) -> Any:
    return np.equal(a, b).astype(np.float64)


def _not_equal(a: Any, b: Any) -> Any:
    return np.not_equal(a, b).astype(np.float64)


def _min(*args: Any) -> Any:
    out = args[0]
    for a in args[1:]:
        out = np.minimum(out, a)
    return out


def _max(*args: Any) -> Any:
    out = args[0]
    for a in args[1:]:
        out = np.maximum(out, a)
    return out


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

Instruction = tuple[Callable[..., Any], tuple[int, ...]]
"""One step of a compiled program: a function and the slots of its arguments."""


class FeatureProgram:
    """Many feature expressions compiled into one instruction list with shared subexpressions.

    Slots ``0 .. len(variables)-1`` hold the input variables; every further slot is a
    constant or the result of one instruction. :meth:`add` compiles an expression and
    returns the slot of its value, reusing any identical subexpression already compiled
    (keyed by the canonical dump of its syntax tree).

    Parameters
    ----------
    variables : sequence of str
        The names expressions may use, in slot order.

    Notes
    -----
    Implements the feature functions φ of the paper's §3.1 and DESIGN.md "The DPN model".
    """

    def __init__(self, variables: Sequence[str]) -> None:
        names = tuple(variables)
        for name in names:
            if not isinstance(name, str) or not name.isidentifier():
                raise ValueError(f"variable names must be identifiers, got {name!r}")
            if name in RESERVED_NAMES:
                raise ValueError(f"variable name {name!r} is reserved (a function or constant)")
        if len(set(names)) != len(names):
            raise ValueError(f"variable names must be unique, got {list(names)}")
        self.variables: tuple[str, ...] = names
        self._index = {name: i for i, name in enumerate(names)}
        self.n_slots = len(names)
        self.instructions: dict[int, Instruction] = {}
        """``slot -> (function, argument slots)`` for every computed slot."""
        self.constants: dict[int, np.float64] = {}
        """``slot -> value`` for every constant slot."""
        self._cache: dict[str, int] = {}

    # -- compilation ---------------------------------------------------------------

    def add(self, feature: FeatureLike) -> int:
        """Compile one feature and return the slot holding its value.

        Raises
        ------
        ValueError
            Naming the expression and the offending part, for an unknown name, a
            disallowed construct or a syntax error.
        TypeError
            If ``feature`` is neither a string nor a callable.
        """
        if isinstance(feature, str):
            tree = parse_expression(feature, self.variables)
            try:
                return self._compile(tree.body, feature)
            except RecursionError:
                raise ValueError(f"feature {_short(feature)} is nested too deeply") from None
        if callable(feature):
            inputs = callable_inputs(feature, self.variables)
            return self._new_slot((feature, tuple(self._index[n] for n in inputs)), key=None)
        raise TypeError(f"a feature must be a string or a callable, got {feature!r}")

    def _new_slot(self, instr: Instruction | None, key: str | None, const: Any = None) -> int:
        slot = self.n_slots
        self.n_slots += 1
        if instr is None:
            self.constants[slot] = np.float64(const)
        else:
            self.instructions[slot] = instr
        if key is not None:
            self._cache[key] = slot
        return slot

    def _compile(self, node: ast.AST, expr: str) -> int:
        key = ast.dump(node)
        if key in self._cache:
            return self._cache[key]
        if isinstance(node, ast.Constant):
            return self._new_slot(None, key, const=float(cast(float, node.value)))
        if isinstance(node, ast.Name):
            if node.id in self._index:
                return self._index[node.id]
            return self._new_slot(None, key, const=CONSTANTS[node.id])
        if isinstance(node, ast.BinOp):
            args = (self._compile(node.left, expr), self._compile(node.right, expr))
            return self._new_slot((_BINARY[type(node.op)], args), key)
        if isinstance(node, ast.UnaryOp):
            if isinstance(node.op, ast.UAdd):
                return self._compile(node.operand, expr)
            operand = self._compile(node.operand, expr)
            return self._new_slot((_UNARY[type(node.op)], (operand,)), key)
        if isinstance(node, ast.Call):
            func = cast(ast.Name, node.func)  # parse_expression admits named callees only
            call_args = tuple(self._compile(a, expr) for a in node.args)
            return self._new_slot((FUNCTIONS[func.id][0], call_args), key)
        if isinstance(node, ast.Compare):
            operands = [node.left, *node.comparators]
            slot = -1
            for op, left, right in zip(node.ops, operands[:-1], operands[1:], strict=True):
                pair = (self._compile(left, expr), self._compile(right, expr))
                one = self._new_slot((_COMPARE[type(op)], pair), ast.dump(ast.Compare(
                    left=left, ops=[op], comparators=[right])))
                slot = one if slot < 0 else self._new_slot((operator.mul, (slot, one)), None)
            self._cache[key] = slot
            return slot
        raise AssertionError(f"unchecked {type(node).__name__} in {expr!r}")  # pragma: no cover

    # -- evaluation ------------------------------------------------------------------

    def dependencies(self, slots: Sequence[int]) -> list[int]:
        """Return the computed slots needed for ``slots``, in evaluation order."""
        needed: set[int] = set()
        stack = list(slots)
        while stack:
            s = stack.pop()
            if s in needed or s not in self.instructions:
                continue
            needed.add(s)
            stack.extend(self.instructions[s][1])
        return sorted(needed)  # arguments always have smaller slots than their results

    def new_values(self) -> list[Any]:
        """Return a value list with the constants filled in and the rest ``None``."""
        values: list[Any] = [None] * self.n_slots
        for slot, value in self.constants.items():
            values[slot] = value
        return values

    def run(self, values: list[Any], order: Sequence[int]) -> None:
        """Evaluate the instructions at ``order`` (from :meth:`dependencies`) in place."""
        instructions = self.instructions
        for slot in order:
            fn, args = instructions[slot]
            values[slot] = fn(*[values[a] for a in args])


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


def compile_feature(
    feature: FeatureLike, variables: Sequence[str]
) -> Callable[[Mapping[str, ArrayLike]], FloatArray]:
    """Compile one feature into a vectorized function of a mapping of named arrays.

    Parameters
    ----------
    feature : str or callable
        The expression (see the module docstring for the allow-list) or a callable.
    variables : sequence of str
        The names it may use.

    Returns
    -------
    callable
        ``f(values) -> (n,) array`` where ``values`` maps each used name to an array
        (or scalar); scalars broadcast against the arrays.

    Examples
    --------
    >>> f = compile_feature("v*a + x**2", ["x", "v", "a"])
    >>> f({"x": np.array([1.0, 2.0]), "v": np.array([0.5, 0.5]), "a": np.array([2.0, -2.0])})
    array([2., 3.])
    """
    program = FeatureProgram(variables)
    slot = program.add(feature)
    order = program.dependencies([slot])
    used = feature_inputs(feature, variables)

    def evaluate(values: Mapping[str, ArrayLike]) -> FloatArray:
        slots = program.new_values()
        for name in used:
            if name not in values:
                raise ValueError(f"feature {feature_label(feature)!r} needs the variable {name!r}")
            slots[program.variables.index(name)] = np.asarray(values[name], dtype=np.float64)
        program.run(slots, order)
        shape = np.broadcast_shapes(*(np.shape(slots[program.variables.index(n)]) for n in used))
        return np.broadcast_to(np.asarray(slots[slot], dtype=np.float64), shape).copy()

    return evaluate


__all__ = [
    "CONSTANTS",
    "FUNCTIONS",
    "RESERVED_NAMES",
    "FeatureLike",
    "FeatureProgram",
    "callable_inputs",
    "compile_feature",
    "feature_inputs",
    "feature_label",
    "parse_expression",
]
