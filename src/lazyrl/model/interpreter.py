"""The feature program as opcodes for one compiled interpreter (paper §3.1; docs/design.md §4.2).

:class:`~lazyrl.model.features.FeatureProgram` evaluates its instructions one numpy call
at a time, about 1 µs each, which is most of a one-transition ``partial_fit``. Here the
same instructions are translated into rows ``(op, out, a, b)`` of an integer array and run
by :func:`run_code`, one numba loop over a fixed set of operations on a value store
``(slots, n)``. Nothing is generated from the expressions' text: an instruction's function
is looked up by identity in :data:`NATIVE` (the parser admits only the functions of
:mod:`lazyrl.model.expressions`), and its argument slots are checked to lie below its own.

The compiled results equal the numpy program's bit for bit, which keeps seeded runs
unchanged. So an operation is native only where numba does the same arithmetic as numpy:
``+ − × ÷``, negation, the comparisons, ``min``/``max`` (numpy's NaN and signed-zero
rules), ``abs``, ``sqrt``, ``sin``, ``cos`` (libm, as numpy's loops here), and ``x**c``
for the constant exponents numpy itself replaces (``2`` by ``x·x``, ``0.5`` by ``sqrt``,
``−1`` by ``1/x``). The others — ``tan exp log tanh``, any other power, ``clip`` (whose
signed-zero rule depends on its arguments' shapes) and Python callables — are *foreign*:
the interpreter stops at them and :meth:`CompiledProgram.run` applies numpy's own function
to rows of the store, then resumes. Subexpressions of constants only are folded once, by
numpy, into constants.
"""

from __future__ import annotations

import ast
import operator
from collections.abc import Sequence
from typing import Any

import numba
import numpy as np
from numpy.typing import NDArray

from lazyrl.model.expressions import _BINARY, _COMPARE, _UNARY, FUNCTIONS
from lazyrl.model.features import FeatureProgram
from lazyrl.types import FloatArray

# opcodes of the interpreter; FOREIGN hands the instruction back to numpy
FOREIGN, CONST, ADD, SUB, MUL, DIV, NEG, ABS, SQRT, SIN, COS, SQUARE, RECIP = range(13)
LT, LE, GT, GE, EQ, NE, MIN, MAX = range(13, 21)
TAN, EXP, LOG, TANH = range(21, 25)

NATIVE: dict[Any, int] = {
    operator.add: ADD, operator.sub: SUB, operator.mul: MUL, operator.truediv: DIV,
    operator.neg: NEG, np.abs: ABS, np.sqrt: SQRT, np.sin: SIN, np.cos: COS,
    _COMPARE[ast.Lt]: LT, _COMPARE[ast.LtE]: LE, _COMPARE[ast.Gt]: GT,
    _COMPARE[ast.GtE]: GE, _COMPARE[ast.Eq]: EQ, _COMPARE[ast.NotEq]: NE,
    FUNCTIONS["min"][0]: MIN, FUNCTIONS["max"][0]: MAX,
}
"""Functions of the expression language the interpreter computes itself."""
LOOSE: dict[Any, int] = {np.tan: TAN, np.exp: EXP, np.log: LOG, np.tanh: TANH}
"""Functions it computes itself only in *loose* code (:meth:`CompiledProgram.code` with
``loose=True``), whose results may differ from numpy's in the last bit: for queries that
need not reproduce the model's own numbers bit for bit (the rollouts of
:mod:`lazyrl.model.rollout`)."""
_LOOSE_IDS = {id(fn): (fn, op) for fn, op in LOOSE.items()}
_NATIVE_IDS = {id(fn): (fn, op) for fn, op in NATIVE.items()}
_POWERS = {2.0: SQUARE, 0.5: SQRT, -1.0: RECIP}
"""``x ** c`` for the constants numpy's ``ndarray.__pow__`` computes another way."""
_KNOWN_IDS = {id(fn): fn for fn in (*_BINARY.values(), *_UNARY.values(), *_COMPARE.values(),
                                    *(f for f, _, _ in FUNCTIONS.values()))}
"""The language's own functions: only these are folded over constants at build time."""


def _is_known(fn: Any) -> bool:
    return _KNOWN_IDS.get(id(fn)) is fn


def _native(fn: Any) -> int | None:
    entry = _NATIVE_IDS.get(id(fn))
    return entry[1] if entry is not None and entry[0] is fn else None


@numba.njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _min_max(op: int, x: float, y: float) -> float:
    """numpy's ``minimum``/``maximum``: a NaN wins, else ``x`` only if strictly
    smaller/larger (so of two equal zeros the second, as numpy's loops give)."""
    if x != x:
        return x
    if y != y:
        return y
    if op == MIN:
        return x if x < y else y
    return x if x > y else y


@numba.njit(cache=True, nogil=True, error_model="numpy")
def exec_code(code: NDArray[np.int64], consts: FloatArray, vals: FloatArray, pc: int) -> int:
    """Run ``code`` from row ``pc`` on the store ``vals (slots, n)`` in place; return the
    row of the first foreign instruction, or ``len(code)`` when done.

    One branch per instruction, then a plain loop over the ``n`` columns (which LLVM may
    vectorize: every operation is elementwise, nothing is reassociated)."""
    n = vals.shape[1]
    while pc < code.shape[0]:
        op, d, a, b = code[pc, 0], code[pc, 1], code[pc, 2], code[pc, 3]
        out, x, y = vals[d], vals[a], vals[b]
        if op == FOREIGN:
            return pc
        if op == CONST:
            out[:] = consts[a]
        elif op == ADD:
            for i in range(n):
                out[i] = x[i] + y[i]
        elif op == SUB:
            for i in range(n):
                out[i] = x[i] - y[i]
        elif op == MUL:
            for i in range(n):
                out[i] = x[i] * y[i]
        elif op == DIV:
            for i in range(n):
                out[i] = x[i] / y[i]
        elif op == NEG:
            for i in range(n):
                out[i] = -x[i]
        elif op == ABS:
            for i in range(n):
                out[i] = abs(x[i])
        elif op == SQRT:
            for i in range(n):
                out[i] = np.sqrt(x[i])
        elif op == SIN:
            for i in range(n):
                out[i] = np.sin(x[i])
        elif op == COS:
            for i in range(n):
                out[i] = np.cos(x[i])
        elif op == SQUARE:
            for i in range(n):
                out[i] = x[i] * x[i]
        elif op == RECIP:
            for i in range(n):
                out[i] = 1.0 / x[i]
        elif op == TAN:
            for i in range(n):
                out[i] = np.tan(x[i])
        elif op == EXP:
            for i in range(n):
                out[i] = np.exp(x[i])
        elif op == LOG:
            for i in range(n):
                out[i] = np.log(x[i])
        elif op == TANH:
            for i in range(n):
                out[i] = np.tanh(x[i])
        elif op == LT:
            for i in range(n):
                out[i] = 1.0 if x[i] < y[i] else 0.0
        elif op == LE:
            for i in range(n):
                out[i] = 1.0 if x[i] <= y[i] else 0.0
        elif op == GT:
            for i in range(n):
                out[i] = 1.0 if x[i] > y[i] else 0.0
        elif op == GE:
            for i in range(n):
                out[i] = 1.0 if x[i] >= y[i] else 0.0
        elif op == EQ:
            for i in range(n):
                out[i] = 1.0 if x[i] == y[i] else 0.0
        elif op == NE:
            for i in range(n):
                out[i] = 1.0 if x[i] != y[i] else 0.0
        else:  # MIN, MAX
            for i in range(n):
                out[i] = _min_max(op, x[i], y[i])
        pc += 1
    return pc


@numba.njit(cache=True, nogil=True, error_model="numpy")
def run_code(code: NDArray[np.int64], consts: FloatArray, vals: FloatArray, pc: int,
             obs: FloatArray, act: FloatArray) -> int:
    """:func:`exec_code`, first writing ``obs (n, n_obs)`` and ``act (n, n_act)`` into
    the store's first rows when ``pc`` is 0."""
    if pc == 0:
        n_obs = obs.shape[1]
        for i in range(obs.shape[0]):
            for j in range(n_obs):
                vals[j, i] = obs[i, j]
            for j in range(act.shape[1]):
                vals[n_obs + j, i] = act[i, j]
    return exec_code(code, consts, vals, pc)


Row = tuple[int, int, int, int]
Foreign = tuple[Any, tuple[Any, ...], tuple[bool, ...]]
"""A foreign step: numpy's function, its arguments (slots or constants), which are slots."""


class Code:
    """One evaluation order of a program, compiled: opcode rows and the foreign steps.

    Attributes
    ----------
    rows : (m, 4) int64 array
        ``(op, out slot, a, b)`` per instruction.
    foreign : dict of int to Foreign
        For each foreign row, numpy's function and its arguments: a slot of the store, or
        the constant (a numpy scalar) the numpy program itself would pass.
    """

    def __init__(self, rows: list[Row], foreign: dict[int, Foreign]) -> None:
        self.rows = np.array(rows, dtype=np.int64).reshape(-1, 4)
        self.foreign = foreign

    def finish(self, vals: FloatArray, pc: int) -> int:
        """Apply the foreign instruction at ``pc`` with numpy; return the next row."""
        fn, args, is_slot = self.foreign[pc]
        vals[self.rows[pc, 1]] = fn(*[vals[a] if s else a
                                      for a, s in zip(args, is_slot, strict=True)])
        return pc + 1


class CompiledProgram:
    """A :class:`~lazyrl.model.features.FeatureProgram` translated for :func:`exec_code`.

    The store has the program's slots plus two: :attr:`one` (1.0, the bias) and
    :attr:`zero` (0.0, the padding of stacked feature rows).

    Parameters
    ----------
    program : FeatureProgram

    Raises
    ------
    ValueError
        If a slot is out of range or an argument's slot is not below its instruction's
        (never for a compiled program; a guard for one restored from a file, since the
        kernel indexes the store without bounds checks).
    """

    def __init__(self, program: FeatureProgram) -> None:
        size = program.n_slots
        self.n_slots, self.one, self.zero = size + 2, size, size + 1
        self.scalars: dict[int, Any] = {}
        for slot, value in program.constants.items():
            _check_slot(slot, 0, size)
            self.scalars[slot] = value
        self.scalars[self.one], self.scalars[self.zero] = np.float64(1.0), np.float64(0.0)
        self._instr: dict[int, tuple[Any, tuple[int, ...]]] = {}
        for slot in sorted(program.instructions):
            fn, args = program.instructions[slot]
            _check_slot(slot, 0, size)
            for a in args:
                _check_slot(a, 0, slot)
            if _is_known(fn) and all(a in self.scalars for a in args):
                self.scalars[slot] = fn(*[self.scalars[a] for a in args])  # numpy's scalar
            else:
                self._instr[slot] = (fn, tuple(args))
        order = sorted(self.scalars)
        self.consts = np.array([float(self.scalars[s]) for s in order], dtype=np.float64)
        self._const_rows: list[Row] = [(CONST, s, i, 0) for i, s in enumerate(order)]

    def code(self, order: Sequence[int], constants: bool = False, loose: bool = False) -> Code:
        """Compile the instructions at ``order`` (evaluation order; folded ones are
        skipped), after rows that write every constant when ``constants``; with ``loose``,
        :data:`LOOSE`'s functions are computed by the kernel too."""
        rows = list(self._const_rows) if constants else []
        foreign: dict[int, Foreign] = {}
        for slot in order:
            if slot not in self._instr:
                continue
            fn, args = self._instr[slot]
            native = self._translate(slot, fn, args)
            if native is None and loose:
                entry = _LOOSE_IDS.get(id(fn))
                if entry is not None and entry[0] is fn and len(args) == 1:
                    native = [(entry[1], slot, args[0], args[0])]
            if native is None:
                foreign[len(rows)] = (fn, tuple(self.scalars.get(a, a) for a in args),
                                      tuple(a not in self.scalars for a in args))
                native = [(FOREIGN, slot, 0, 0)]
            rows.extend(native)
        return Code(rows, foreign)

    def _translate(self, slot: int, fn: Any, args: tuple[int, ...]) -> list[Row] | None:
        if fn is operator.pow and len(args) == 2 and args[1] in self.scalars:
            op = _POWERS.get(float(self.scalars[args[1]]))
            return None if op is None else [(op, slot, args[0], 0)]
        op = _native(fn)
        if op is None:
            return None
        if op in (MIN, MAX):  # numpy folds left to right; so do we, in the out row
            if len(args) < 2:
                return None
            return [(op, slot, args[0], args[1])] + [(op, slot, slot, a) for a in args[2:]]
        binary = op < NEG or op >= LT
        if len(args) != (2 if binary else 1):
            return None
        return [(op, slot, args[0], args[-1])]

    def new_store(self, n: int) -> FloatArray:
        """An uninitialised store for ``n`` rows (a code with ``constants`` fills those)."""
        return np.empty((self.n_slots, n))

    def run(self, code: Code, vals: FloatArray, obs: FloatArray, act: FloatArray) -> None:
        """Write ``obs (n, n_obs)``/``act (n, n_act)`` into ``vals`` and run ``code``."""
        self.drain(code, vals, run_code(code.rows, self.consts, vals, 0, obs, act))

    def resume(self, code: Code, vals: FloatArray, pc: int = 0) -> None:
        """Run ``code`` on ``vals`` from the row ``pc`` to its end."""
        self.drain(code, vals, exec_code(code.rows, self.consts, vals, pc))

    def drain(self, code: Code, vals: FloatArray, pc: int) -> None:
        """Finish ``code`` from the row ``pc`` a kernel returned (foreign, or the end)."""
        while pc < len(code.rows):
            pc = exec_code(code.rows, self.consts, vals, code.finish(vals, pc))


def _check_slot(slot: Any, lo: int, hi: int) -> None:
    if type(slot) is not int or not lo <= slot < hi:
        raise ValueError(f"the feature program's slot {slot!r} is not in [{lo}, {hi})")


__all__ = ["LOOSE", "NATIVE", "Code", "CompiledProgram", "exec_code", "run_code"]
