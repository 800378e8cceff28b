"""The compiled feature interpreter against the numpy program, its oracle (paper §3.1).

Where the interpreter does the arithmetic numpy does (``+ − × ÷``, comparisons, ``min``,
``max``, ``abs``, ``sqrt``, the replaced powers, and the foreign steps that numpy computes
itself) the values must be identical bit for bit, signed zeros and NaN positions included;
``sin`` and ``cos`` are libm's in the kernel and numpy's loops in the oracle, equal to
1e-12 (and bit for bit on the machines we measured).
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from lazyrl.envs import structure_for
from lazyrl.envs.structures import lane_following_structure
from lazyrl.model.features import FeatureProgram
from lazyrl.model.graph import CompiledGraph
from lazyrl.model.interpreter import FOREIGN, CompiledProgram
from lazyrl.model.structure import Structure

SHIPPED = ["lazyrl/CartCenteringSmall-v0", "lazyrl/CartCentering-v0", "lazyrl/CartPole-v0",
           "lazyrl/LaneFollowing-v0", "lazyrl/Tailgating-v0"]


def shipped_structures() -> list[Structure]:
    out = [structure_for(name) for name in SHIPPED]
    out.append(lane_following_structure(steering_lag=True))
    out.append(structure_for(gym.make("Pendulum-v1")))  # the generic quadratic structure
    return out


def _evaluate(program: FeatureProgram, order: list[int], x: np.ndarray
              ) -> tuple[list[np.ndarray], np.ndarray]:
    """The numpy oracle's values and the compiled store's, for variables ``x (n, nv)``."""
    n = x.shape[0]
    ref = program.new_values()
    for i in range(len(program.variables)):
        ref[i] = x[:, i]
    with np.errstate(all="ignore"):
        program.run(ref, order)
        comp = CompiledProgram(program)
        vals = comp.new_store(n)
        comp.run(comp.code(order, constants=True), vals, x, np.empty((n, 0)))
    return [np.broadcast_to(np.asarray(ref[s], dtype=np.float64), (n,)) for s in order], \
        vals[order]


def _assert_same(ref: np.ndarray, got: np.ndarray, exact: bool) -> None:
    np.testing.assert_array_equal(np.isnan(ref), np.isnan(got))
    ok = ~np.isnan(ref)
    if exact:
        np.testing.assert_array_equal(ref[ok].view(np.int64), got[ok].view(np.int64))
    else:
        np.testing.assert_allclose(got[ok], ref[ok], rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("structure", shipped_structures(), ids=lambda s: s.name)
@pytest.mark.parametrize("n", [1, 7])
def test_every_shipped_structure_evaluates_as_the_numpy_program(structure, n):
    g = CompiledGraph(structure)
    rng = np.random.default_rng(n)
    x = rng.uniform(-2.0, 2.0, (n, len(structure.variables)))
    refs, got = _evaluate(g.program, g.all_order, x)
    for slot, ref, row in zip(g.all_order, refs, got, strict=True):
        _assert_same(ref, row, exact=False)
        # on this arithmetic the interpreter is numpy's: bit for bit unless sin/cos entered
        uses_trig = any(g.program.instructions[s][0] in (np.sin, np.cos)
                        for s in g.program.dependencies([slot]))
        if not uses_trig:
            _assert_same(ref, row, exact=True)


def test_foreign_steps_are_exactly_the_ones_numba_would_compute_otherwise():
    g = CompiledGraph(structure_for("lazyrl/LaneFollowing-v0"))  # tan(u) is foreign
    code = g.compiled.code(g.all_order)
    assert [g.program.instructions[int(code.rows[pc, 1])][0] for pc in code.foreign] == [np.tan]
    assert all(code.rows[pc, 0] == FOREIGN for pc in code.foreign)
    cp = CompiledGraph(structure_for("lazyrl/CartPole-v0"))
    assert not cp.compiled.code(cp.all_order).foreign  # cart-pole runs in one kernel


# -- random expressions --------------------------------------------------------------

_LEAVES = st.sampled_from(["x", "y", "z", "0.5", "2", "3", "-1.5", "pi", "0", "1e-3"])


def _expressions() -> st.SearchStrategy[str]:
    def grow(inner: st.SearchStrategy[str]) -> st.SearchStrategy[str]:
        binary = st.tuples(inner, st.sampled_from(["+", "-", "*", "/", "**"]), inner).map(
            lambda t: f"({t[0]} {t[1]} {t[2]})")
        power = st.tuples(inner, st.sampled_from(["2", "0.5", "-1", "3", "2.0"])).map(
            lambda t: f"({t[0]})**{t[1]}")
        unary = st.tuples(st.sampled_from(["sin", "cos", "tan", "exp", "log", "sqrt",
                                           "abs", "tanh", "-", "+"]), inner).map(
            lambda t: f"{t[0]}({t[1]})")
        fold = st.tuples(st.sampled_from(["min", "max"]),
                         st.lists(inner, min_size=2, max_size=4)).map(
            lambda t: f"{t[0]}({', '.join(t[1])})")
        clip = st.tuples(inner, inner, inner).map(lambda t: f"clip({t[0]}, {t[1]}, {t[2]})")
        compare = st.tuples(inner, st.sampled_from(["<", "<=", ">", ">=", "==", "!="]), inner,
                            st.sampled_from(["", " < 1"])).map(
            lambda t: f"({t[0]} {t[1]} {t[2]}{t[3]})")
        return st.one_of(binary, power, unary, fold, clip, compare)

    return st.recursive(_LEAVES, grow, max_leaves=12)


@settings(max_examples=300, deadline=None)
@given(exprs=st.lists(_expressions(), min_size=1, max_size=4),
       seed=st.integers(0, 2**16), n=st.sampled_from([1, 3, 16]))
def test_random_expressions_evaluate_as_the_numpy_program(exprs, seed, n):
    program = FeatureProgram(["x", "y", "z"])
    slots = [program.add(e) for e in exprs]
    order = program.dependencies(slots)
    rng = np.random.default_rng(seed)
    special = rng.choice([-2.0, -1.0, -0.0, 0.0, 0.5, 1.0, 3.0, np.inf], size=(n, 3))
    x = np.where(rng.random((n, 3)) < 0.5, special, rng.normal(0.0, 2.0, (n, 3)))
    refs, got = _evaluate(program, order, x)
    for expr, slot in zip(exprs, slots, strict=True):
        if slot not in order:
            continue  # a variable or a constant: nothing to compute
        i = order.index(slot)
        _assert_same(refs[i], got[i], exact="sin" not in expr and "cos" not in expr)


def test_callable_features_run_as_foreign_steps():
    program = FeatureProgram(["x", "y"])
    slot = program.add(lambda x, y: np.hypot(x, y))
    const = program.add(lambda: 4.0)  # no inputs: never folded, it is called each time
    x = np.array([[3.0, 4.0], [5.0, 12.0]])
    refs, got = _evaluate(program, [slot, const], x)
    np.testing.assert_array_equal(got[0], [5.0, 13.0])
    np.testing.assert_array_equal(got[1], [4.0, 4.0])
    np.testing.assert_array_equal(refs[0], got[0])


def test_a_malformed_program_is_refused_before_the_kernel_sees_it():
    program = FeatureProgram(["x"])
    slot = program.add("x * 2")
    fn, _ = program.instructions[slot]
    program.instructions[slot] = (fn, (0, slot + 5))  # an argument beyond its own slot
    with pytest.raises(ValueError, match="slot"):
        CompiledProgram(program)
    program.instructions[slot] = (fn, (0, -1))
    with pytest.raises(ValueError, match="slot"):
        CompiledProgram(program)


@pytest.mark.parametrize("expr", ["min(x, y)", "max(x, y)", "min(x, 0)", "max(0, y)",
                                  "min(x, y, -0.0)", "x < y", "x <= y", "x == y", "x != y",
                                  "x >= y", "x > y", "x / y", "x**2", "y**0.5", "x**-1",
                                  "clip(x, y, 0.5)", "clip(x, -0.0, 0)", "abs(x) * -y"])
def test_special_values_follow_numpy_bit_for_bit(expr):
    special = [0.0, -0.0, 1.0, -1.0, np.nan, np.inf, -np.inf, 5e-324]
    x = np.array([(a, b) for a in special for b in special])
    program = FeatureProgram(["x", "y"])
    slot = program.add(expr)
    refs, got = _evaluate(program, program.dependencies([slot]), x)
    _assert_same(refs[-1], got[-1], exact=True)


@pytest.mark.parametrize("expr", ["tan(x)", "exp(x) - tanh(y)", "log(abs(x) + 1e-3) * z",
                                  "tan(x) / (1 - exp(-y))", "log(x)"])
def test_loose_code_computes_the_loose_functions_close_to_numpy(expr):
    """Loose code (for rollouts) runs tan, exp, log and tanh in the kernel: no foreign step,
    values within rounding of numpy's (NaN where numpy gives NaN); the default code still
    hands them to numpy."""
    program = FeatureProgram(("x", "y", "z"))
    slot = program.add(expr)
    order = program.dependencies([slot])
    comp = CompiledProgram(program)
    loose, strict = comp.code(order, constants=True, loose=True), comp.code(order, True)
    assert not loose.foreign and strict.foreign
    x = np.random.default_rng(5).uniform(-2.0, 2.0, (50, 3))
    ref = program.new_values()
    for i in range(3):
        ref[i] = x[:, i]
    vals = comp.new_store(50)
    with np.errstate(all="ignore"):
        program.run(ref, order)
        comp.run(loose, vals, x, np.empty((50, 0)))
    want = np.broadcast_to(np.asarray(ref[slot], dtype=np.float64), (50,))
    np.testing.assert_array_equal(np.isnan(want), np.isnan(vals[slot]))
    ok = ~np.isnan(want)
    np.testing.assert_allclose(vals[slot][ok], want[ok], rtol=1e-13, atol=1e-15)
