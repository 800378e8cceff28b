"""Feature expressions compiled into one batched program (paper §3.1).

:class:`FeatureProgram` compiles many expressions — checked by
:func:`~lazyrl.model.expressions.parse_expression` — into one flat list of numpy
instructions with common subexpressions shared, so ``cos(theta)`` used by five features is
computed once per batch; :func:`compile_feature` makes one expression a function. The
language itself (what an expression may contain) is :mod:`lazyrl.model.expressions`.
"""

from __future__ import annotations

import ast
import operator
from collections.abc import Callable, Mapping, Sequence
from typing import Any, cast

import numpy as np
from numpy.typing import ArrayLike

from lazyrl.model.expressions import (
    _BINARY,
    _COMPARE,
    _UNARY,
    CONSTANTS,
    FUNCTIONS,
    RESERVED_NAMES,
    FeatureLike,
    _short,
    callable_inputs,
    feature_inputs,
    feature_label,
    parse_expression,
)
from lazyrl.types import FloatArray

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
    Implements the feature functions φ of paper §3.1 and docs/design.md §4.2.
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


__all__ = ["FeatureProgram", "Instruction", "compile_feature"]
