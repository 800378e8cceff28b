"""The compiled kd-tree forest equals brute force bit for bit after any sequence of changes
(docs/design.md §3.7, §8.6)."""

from __future__ import annotations

import numba
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from lazyrl.memory.distances import brute_force_knn
from lazyrl.memory.forest import Forest, ball_into, knn_into

# coordinates on a coarse lattice make exact ties and duplicate points frequent; a few
# points far out and a dense cluster are the other shapes a memory takes
lattice = st.integers(0, 4).map(lambda v: v / 4.0)
fine = st.floats(0.0, 1.0, allow_nan=False, width=32)
cluster = st.floats(0.45, 0.55, allow_nan=False)
far = st.floats(-1e3, 1e3, allow_nan=False)
coord = st.one_of(lattice, fine, cluster, cluster, far)
radius = st.one_of(st.none(), st.sampled_from([0.0, 0.05, 0.25, 0.5, 0.8]))


def point(dim):
    return st.lists(coord, min_size=dim, max_size=dim)


def ops_for(dim):
    p = point(dim)
    return st.lists(st.one_of(
        st.tuples(st.just("add"), p),
        st.tuples(st.just("add_batch"), st.lists(p, min_size=1, max_size=20)),
        st.tuples(st.just("replace"), st.integers(0, 10_000), p),
        st.tuples(st.just("remove"), st.integers(0, 10_000)),
        st.tuples(st.just("knn"), st.lists(p, min_size=1, max_size=3), st.integers(1, 8),
                  radius),
        st.tuples(st.just("ball"), p, st.sampled_from([0.0, 0.1, 0.25, 0.5, 1.0])),
    ), min_size=1, max_size=50)


def check_knn(f, q, k, r):
    q = np.asarray(q, dtype=np.float64)
    ids, d2 = f.knn(q, k, r)
    b_ids, b_d2 = brute_force_knn(f.points, q, k, r)
    np.testing.assert_array_equal(ids, b_ids)
    np.testing.assert_array_equal(d2, b_d2)  # bit-equal: assert_array_equal is exact
    assert ids.dtype == np.int64 and d2.dtype == np.float64


def check_ball(f, q, r):
    q = np.asarray(q, dtype=np.float64)
    ids, d2 = f.ball(q, r)
    b_ids, b_d2 = brute_force_knn(f.points, q, max(f.size, 1), r)
    keep = b_ids[0] >= 0
    np.testing.assert_array_equal(ids, b_ids[0][keep])
    np.testing.assert_array_equal(d2, b_d2[0][keep])


def run_ops(f, ops):
    for o in ops:
        kind, live = o[0], np.flatnonzero(f.alive)
        if kind == "add":
            assert f.add(o[1]) == f.size - 1
        elif kind == "add_batch":
            ids = f.add_batch(o[1])
            assert ids.tolist() == list(range(f.size - len(o[1]), f.size))
        elif kind in ("replace", "remove") and live.size:
            i = int(live[o[1] % live.size])
            if kind == "replace":
                f.replace(i, o[2])
                np.testing.assert_array_equal(f.points[i], o[2])
            else:
                f.remove(i)
                assert not f.alive[i] and np.all(np.isinf(f.points[i]))
        elif kind == "knn":
            check_knn(f, o[1], o[2], o[3])
        elif kind == "ball":
            check_ball(f, o[1], o[2])
        assert f.n == int(f.alive.sum())
    check_knn(f, np.full((1, f.dim), 0.5), 5, None)
    check_knn(f, np.full((1, f.dim), 0.5), f.size + 3, None)  # k beyond the live count


@st.composite
def scenario(draw):
    dim = draw(st.integers(2, 8))
    params = draw(st.fixed_dictionaries({
        "leafsize": st.sampled_from([1, 2, 4, 12]),
        "buffer_factor": st.sampled_from([0.5, 2.0]),
        "min_buffer": st.sampled_from([1, 2, 5]),
        "growth": st.sampled_from([1.0, 2.0, 8.0]),
        "merge_below": st.sampled_from([0, 16]),
    }))
    return dim, params, draw(ops_for(dim))


@settings(max_examples=60, deadline=None)
@given(scenario())
def test_forest_equals_brute_force(case):
    dim, params, ops = case
    run_ops(Forest(dim, capacity=4, **params), ops)


def test_empty_forest():
    f = Forest(3)
    ids, d2 = f.knn([0.0, 0.0, 0.0], 3)
    assert ids.tolist() == [[-1, -1, -1]] and np.all(np.isinf(d2))
    ids, d2 = f.ball([0.0, 0.0, 0.0], 1.0)
    assert ids.size == 0 and d2.size == 0
    i = f.add([0.1, 0.2, 0.3])
    f.remove(i)
    check_knn(f, [[0.1, 0.2, 0.3]], 2, None)
    assert f.add([0.0, 0.0, 0.0]) == 1  # removed slots are not reused


def test_duplicates_and_lattice_ties_go_to_smaller_ids():
    rng = np.random.default_rng(5)
    f = Forest(2, leafsize=2, min_buffer=3)
    lattice = np.stack(np.meshgrid(np.arange(6) / 5, np.arange(6) / 5), -1).reshape(-1, 2)
    f.add_batch(np.repeat(lattice, 7, axis=0)[rng.permutation(36 * 7)])
    for _ in range(40):
        f.add(lattice[rng.integers(36)])
    q = np.concatenate([lattice, lattice + 0.1, rng.random((20, 2))])
    for k, r in ((1, None), (5, None), (9, 0.2), (30, 0.25), (400, None)):
        check_knn(f, q, k, r)
    check_ball(f, lattice[7], 0.2)


@pytest.mark.parametrize("dim", [2, 3, 5, 8])
def test_clustered_memory_with_merges_and_compactions(dim):
    # an agent's memory is dense where it goes: most points in a small ball, some outside;
    # replacements (eviction reuses slots) and removals leave stale entries in several trees
    rng = np.random.default_rng(dim)
    f = Forest(dim, capacity=8, min_buffer=8, buffer_factor=1.0, growth=2.0, merge_below=0)
    blob = lambda n: 0.5 + 0.02 * rng.standard_normal((n, dim))  # noqa: E731
    f.add_batch(blob(600))
    for step in range(1500):
        if step % 10 == 0:
            f.add(rng.random(dim))
        elif step % 5 == 1:
            f.replace(int(rng.integers(f.size)) if f.n == f.size else
                      int(rng.choice(np.flatnonzero(f.alive))), blob(1)[0])
        elif step % 37 == 2:
            f.remove(int(rng.choice(np.flatnonzero(f.alive))))
        else:
            f.add(blob(1)[0])
    assert f.n_rebuilds > 20 and f.n_trees >= 2
    q = np.concatenate([blob(30), rng.random((10, dim))])
    check_knn(f, q, 20, 0.3)
    check_knn(f, q, 20, 0.01)
    check_knn(f, q, 7, None)
    check_ball(f, q[0], 0.03)
    f.rebuild()
    assert f.n_trees == 1 and f.n_buffered == 0
    check_knn(f, q, 20, 0.3)


def test_far_and_overflowing_points_match_brute_force():
    # any finite point is allowed; a squared distance that overflows is inf and never
    # matches, as in brute force
    f = Forest(3, min_buffer=2, leafsize=1)
    f.add_batch([[1e200, 0, 0], [-1e200, 0, 0], [1e-300, 0, 0], [0, 0, 0], [3e153, 0, 0]])
    f.add([5e-324, 0, 0])
    q = [[0.0, 0.0, 0.0], [1e200, 1.0, 0.0], [-1e308, 0.0, 0.0]]
    with np.errstate(over="ignore"):  # the oracle's squares overflow too
        check_knn(f, q, 6, None)
        check_knn(f, q, 3, 1e154)
        check_ball(f, q[0], 1e300)


def test_state_dict_round_trip_is_bit_identical():
    rng = np.random.default_rng(2)
    f = Forest(4, capacity=8, min_buffer=8, growth=2.0, merge_below=0)
    f.add_batch(rng.random((300, 4)))
    for i in range(200):
        f.add(rng.random(4))
        if i % 3 == 0:
            f.replace(int(rng.integers(100)), rng.random(4))
    f.remove(7)
    state = f.state_dict()
    assert all(isinstance(v, (int, float, np.ndarray)) for v in state.values())
    g = Forest.from_state_dict(state)
    again = g.state_dict()
    assert state.keys() == again.keys()
    for key, value in state.items():
        np.testing.assert_array_equal(again[key], value)
        assert type(again[key]) is type(value)
    q = rng.random((20, 4))
    for a, b in zip(f.knn(q, 9, 0.4), g.knn(q, 9, 0.4), strict=True):
        np.testing.assert_array_equal(a, b)
    for h in (f, g):  # the same changes afterwards give the same forest
        h.add_batch(np.full((5, 4), 0.25))
        h.replace(3, np.zeros(4))
    for key, value in f.state_dict().items():
        np.testing.assert_array_equal(g.state_dict()[key], value)


@numba.njit(cache=True)
def _nearest_sum(fa, qs, k, r2):
    """A user kernel: the sum of every query's neighbour ids, with one output buffer."""
    ids = np.empty(k, dtype=np.int64)
    d2 = np.empty(k)
    total = 0
    for r in range(qs.shape[0]):
        n = knn_into(fa, qs[r], k, r2, ids, d2)
        for j in range(n):
            total += ids[j]
    return total


@numba.njit(cache=True)
def _ball_count(fa, q, r2):
    ids = np.empty(0, dtype=np.int64)
    return ball_into(fa, q, r2, ids, np.empty(0))


def test_kernels_are_callable_from_user_njit_code():
    rng = np.random.default_rng(3)
    f = Forest(3, min_buffer=4)
    f.add_batch(rng.random((500, 3)))
    for _ in range(30):
        f.add(rng.random(3))
    qs = rng.random((25, 3))
    ids, _ = f.knn(qs, 6, 0.2)
    assert _nearest_sum(f.kernel_args(), qs, 6, 0.04) == int(ids[ids >= 0].sum())
    assert _ball_count(f.kernel_args(), qs[0], 0.04) == f.ball(qs[0], 0.2)[0].size


def test_bad_input_raises():
    f = Forest(2)
    with pytest.raises(ValueError, match="2 columns"):
        f.add([1.0, 2.0, 3.0])
    with pytest.raises(ValueError, match="finite"):
        f.add([np.nan, 0.0])
    with pytest.raises(ValueError, match="k must be"):
        f.knn([0.0, 0.0], 0)
    with pytest.raises(ValueError, match="no live point"):
        f.remove(0)
    with pytest.raises(ValueError, match="dim"):
        Forest(0)
