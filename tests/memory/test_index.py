"""The incremental index equals brute force after any sequence of operations
(docs/design.md §3.7, §8.6)."""

from __future__ import annotations

import pickle

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from lazyrl.memory.index import NeighbourIndex, brute_force_knn, sq_distances

DIM = 3
# coordinates on a coarse grid make exact ties and duplicate points frequent
coord = st.integers(0, 4).map(lambda v: v / 4.0)
fine = st.floats(0.0, 1.0, allow_nan=False, width=32)
point = st.lists(st.one_of(coord, fine), min_size=DIM, max_size=DIM)

op = st.one_of(
    st.tuples(st.just("add"), point),
    st.tuples(st.just("add_batch"), st.lists(point, min_size=1, max_size=12)),
    st.tuples(st.just("replace"), st.integers(0, 10_000), point),
    st.tuples(st.just("remove"), st.integers(0, 10_000)),
    st.tuples(st.just("knn"), st.lists(point, min_size=1, max_size=4), st.integers(1, 6),
              st.one_of(st.none(), st.sampled_from([0.25, 0.5, 0.8]))),
    st.tuples(st.just("radius"), st.lists(point, min_size=1, max_size=3),
              st.sampled_from([0.0, 0.25, 0.5, 1.0])),
)


def _brute_radius(points, q, r):
    ids, d2 = brute_force_knn(points, q, max(len(points), 1), r)
    width = int((ids >= 0).sum(axis=1).max()) if len(q) else 0
    return ids[:, :width], d2[:, :width]


def _check_knn(index, q, k, radius):
    ids, d2 = index.query_knn(q, k, radius, squared=True)
    b_ids, b_d2 = brute_force_knn(index.points, np.asarray(q), k, radius)
    np.testing.assert_array_equal(ids, b_ids)
    np.testing.assert_array_equal(d2, b_d2)
    ids_d, dist = index.query_knn(q, k, radius)
    np.testing.assert_array_equal(ids_d, b_ids)
    np.testing.assert_array_equal(dist, np.sqrt(b_d2))


@settings(max_examples=150, deadline=None)
@given(ops=st.lists(op, min_size=1, max_size=40), min_buffer=st.sampled_from([1, 2, 5]))
def test_index_equals_brute_force(ops, min_buffer):
    index = NeighbourIndex(DIM, buffer_factor=0.5, min_buffer=min_buffer)
    _run_ops(index, ops)


@settings(max_examples=150, deadline=None)
@given(ops=st.lists(op, min_size=1, max_size=60), min_buffer=st.sampled_from([1, 2, 3]),
       growth=st.sampled_from([1.0, 2.0, 4.0]))
def test_index_with_many_trees_equals_brute_force(ops, min_buffer, growth):
    # no small-tree merging: every flush leaves a tree, merged only by the counter rule, so
    # queries combine several trees with stale entries in any of them
    index = NeighbourIndex(DIM, buffer_factor=0.5, min_buffer=min_buffer, growth=growth,
                           merge_below=0)
    _run_ops(index, ops)


def _run_ops(index, ops):
    for o in ops:
        kind = o[0]
        live = np.flatnonzero(index.alive)
        if kind == "add":
            i = index.add(o[1])
            assert i == index.size - 1
        elif kind == "add_batch":
            ids = index.add_batch(o[1])
            assert list(ids) == list(range(index.size - len(o[1]), index.size))
        elif kind in ("replace", "remove"):
            if live.size == 0:
                continue
            i = int(live[o[1] % live.size])
            if kind == "replace":
                index.replace(i, o[2])
                np.testing.assert_array_equal(index.points[i], o[2])
            else:
                index.remove(i)
                assert not index.alive[i]
        elif kind == "knn":
            _check_knn(index, o[1], o[2], o[3])
        else:
            ids, d2 = index.query_radius(o[1], o[2], squared=True)
            b_ids, b_d2 = _brute_radius(index.points, np.asarray(o[1]), o[2])
            np.testing.assert_array_equal(ids, b_ids)
            np.testing.assert_array_equal(d2, b_d2)
        assert index.n == int(index.alive.sum())
        q = np.array([0.3, 0.6, 0.5])
        ids, d2 = index.ball(q, 0.4)  # the single-query ball (used by the memory's searches)
        b_ids, b_d2 = _brute_radius(index.points, q[None], 0.4)
        order = np.lexsort((ids, d2))
        np.testing.assert_array_equal(ids[order], b_ids[0][b_ids[0] >= 0])
        np.testing.assert_array_equal(d2[order], b_d2[0][b_ids[0] >= 0])
    _check_knn(index, [[0.5] * DIM, [0.0] * DIM], 4, None)


def test_many_inserts_trigger_rebuilds_and_stay_exact():
    rng = np.random.default_rng(0)
    index = NeighbourIndex(4, min_buffer=8, buffer_factor=1.0)
    index.add_batch(rng.random((500, 4)))
    rebuilds = index.n_rebuilds
    for _ in range(300):
        index.add(rng.random(4))
    assert index.n_rebuilds > rebuilds + 3
    assert index.n_buffered <= max(8, int(np.sqrt(index.n)))
    q = rng.random((50, 4))
    _check_knn(index, q, 20, 0.3)
    _check_knn(index, q, 7, None)


def test_replace_and_remove_with_stale_tree_entries():
    rng = np.random.default_rng(1)
    index = NeighbourIndex(2, min_buffer=1000)  # no automatic rebuild: stale entries persist
    index.add_batch(rng.random((200, 2)))
    index.rebuild()
    for i in range(0, 200, 3):
        index.replace(i, rng.random(2))
    for i in range(1, 200, 7):
        index.remove(i)
    q = rng.random((30, 2))
    _check_knn(index, q, 10, None)
    _check_knn(index, q, 10, 0.2)
    with pytest.raises(ValueError, match="no live point"):
        index.remove(1)


def test_pickle_round_trip_keeps_answers():
    rng = np.random.default_rng(2)
    index = NeighbourIndex(3, min_buffer=16)
    index.add_batch(rng.random((100, 3)))
    for _ in range(10):
        index.add(rng.random(3))
    index.replace(5, rng.random(3))
    clone = pickle.loads(pickle.dumps(index))
    q = rng.random((20, 3))
    a = index.query_knn(q, 5, 0.5)
    b = clone.query_knn(q, 5, 0.5)
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[1], b[1])
    assert clone.add(rng.random(3)) == index.size


def test_candidates_are_complete_within_their_bound():
    rng = np.random.default_rng(3)
    index = NeighbourIndex(3)
    index.add_batch(rng.random((2000, 3)))
    for _ in range(20):
        index.add(rng.random(3))
    q = rng.random((40, 3))
    ids, d2, bound2 = index.candidates(q, 30, radius=0.4)
    all_d2 = sq_distances(index.points[None], q[:, None])
    for r in range(len(q)):
        inside = set(np.flatnonzero(all_d2[r] <= bound2[r]))
        assert inside <= set(ids[r][np.isfinite(d2[r])])
        # the bound sits just inside the 30th tree distance (a relative slack of 1e-9)
        assert len(inside) >= 29 or bound2[r] == pytest.approx(0.16)


def test_bad_input_raises():
    index = NeighbourIndex(2)
    with pytest.raises(ValueError, match="2 columns"):
        index.add([1.0, 2.0, 3.0])
    with pytest.raises(ValueError, match="finite"):
        index.add([np.nan, 0.0])
    with pytest.raises(ValueError, match="k must be"):
        index.query_knn([0.0, 0.0], 0)
    empty_ids, empty_d = index.query_knn([0.0, 0.0], 3)
    assert empty_ids.tolist() == [[-1, -1, -1]] and np.all(np.isinf(empty_d))


def test_log_structured_trees_stay_few_and_exact():
    rng = np.random.default_rng(4)
    index = NeighbourIndex(3, min_buffer=16, buffer_factor=1.0, growth=4.0, merge_below=0)
    index.add_batch(rng.random((4000, 3)))
    for _ in range(3000):
        index.add(rng.random(3))
        assert index.n_trees <= 8  # sizes fall geometrically: O(log n) trees
    for i in range(0, 7000, 97):  # stale entries in several trees
        index.replace(i, rng.random(3))
    q = rng.random((30, 3))
    _check_knn(index, q, 20, 0.3)
    _check_knn(index, q, 5, None)
    clone = pickle.loads(pickle.dumps(index))  # the points alone are saved: one new tree
    assert (clone.n_trees, clone.n_buffered) == (1, 0)
    np.testing.assert_array_equal(clone.points, index.points)
    _check_knn(clone, q, 20, 0.3)
