"""CellQueue semantics: accumulate, capacity, threshold, ties (paper §4; docs/design.md §6.6).

A hypothesis test holds the queue against a reference model written differently (a dict and a
sort over the whole state after every operation).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from lazyrl.planning import CellQueue


def test_accumulates_across_calls_and_replaces_point() -> None:
    q = CellQueue(0.1)
    q.push_batch([[0.51, 0.22]], [1.5])
    q.push_batch([[0.58, 0.29], [0.9, 0.9]], [2.0, 0.25])
    assert len(q) == 2
    assert q.total_priority == pytest.approx(3.75)
    point, priority = q.pop()
    assert priority == 3.5
    np.testing.assert_array_equal(point, [0.58, 0.29])  # the newer point replaced the old
    assert q.n_merged_ == 1 and q.n_inserted_ == 2


def test_accumulates_within_a_batch_and_keeps_the_last_point() -> None:
    q = CellQueue(0.1)
    q.push_batch([[0.01, 0.01], [0.3, 0.3], [0.02, 0.05], [0.09, 0.0]], [1.0, 1.25, 0.5, 0.25])
    pts, prs = q.pop_batch(5)
    np.testing.assert_array_equal(prs, [1.75, 1.25])
    np.testing.assert_array_equal(pts[0], [0.09, 0.0])


def test_cells_are_floor_of_point_over_size() -> None:
    q = CellQueue([0.1, 0.5])
    assert q.cells([[0.099, 0.49], [0.1, 0.5], [-0.001, -0.5]]) == [(0, 0), (1, 1), (-1, -1)]
    q.push_batch([[0.099, 0.0], [0.101, 0.0], [-0.001, 0.0]], [1.0, 1.0, 1.0])
    assert len(q) == 3  # neighbours across a cell boundary (and across 0) are apart


def test_far_cells_never_collide_with_near_ones() -> None:
    # with 2 coordinates of 26 bits, (2**25, 0) and (-2**25, 1) share a naive mixed-radix code
    q = CellQueue(1.0, threshold=0.0)
    far, near = [2.0**25 + 0.5, 0.5], [-(2.0**25) + 0.5, 1.5]
    q.push_batch([far, near, [0.5, 0.5]], [1.0, 2.0, 4.0])
    q.push_batch([[2.0**25 + 0.7, 0.2], [2.0**40, -(2.0**40)]], [3.0, 0.5])
    assert len(q) == 4
    pts, prs = q.pop_batch(4)
    np.testing.assert_array_equal(prs, [4.0, 4.0, 2.0, 0.5])
    np.testing.assert_array_equal(pts[1], [2.0**25 + 0.7, 0.2])


def test_many_dimensions_use_tuple_keys() -> None:
    q = CellQueue(0.5, threshold=0.0)
    pts = np.zeros((3, 70))
    pts[1, 69] = 0.7
    q.push_batch(pts, [1.0, 1.0, 1.0])
    assert len(q) == 2 and q.pop()[1] == 2.0


def test_capacity_drops_the_lowest() -> None:
    q = CellQueue(1.0, capacity=3, threshold=0.0)
    q.push_batch([[0.5], [1.5], [2.5]], [3.0, 1.0, 2.0])
    q.push_batch([[3.5], [4.5]], [0.5, 5.0])
    assert len(q) == 3 and q.n_dropped_ == 2
    pts, prs = q.pop_batch(10)
    np.testing.assert_array_equal(prs, [5.0, 3.0, 2.0])
    np.testing.assert_array_equal(pts[:, 0], [4.5, 0.5, 2.5])


def test_capacity_drops_the_latest_among_tied_lowest() -> None:
    q = CellQueue(1.0, capacity=2, threshold=0.0)
    q.push_batch([[0.5], [1.5], [2.5]], [1.0, 1.0, 1.0])
    pts, _ = q.pop_batch(2)
    np.testing.assert_array_equal(pts[:, 0], [0.5, 1.5])  # the one popped last left


def test_accumulation_rescues_an_entry_from_the_capacity_cut() -> None:
    q = CellQueue(1.0, capacity=2, threshold=0.0)
    q.push_batch([[0.5], [1.5]], [1.0, 2.0])
    q.push_batch([[2.5], [0.6]], [1.5, 1.0])  # cell 0 reaches 2.0, cell 2 (1.5) is cut
    pts, prs = q.pop_batch(2)
    np.testing.assert_array_equal(prs, [2.0, 2.0])
    np.testing.assert_array_equal(pts[:, 0], [1.5, 0.6])


def test_threshold_refuses_small_new_cells_on_accumulated_priority() -> None:
    q = CellQueue(1.0, threshold=1.0)
    q.push_batch([[0.5], [1.5]], [0.75, 0.5])
    assert len(q) == 0 and q.n_refused_ == 2
    assert q.peek_priority() == -math.inf
    q.push_batch([[0.5], [0.7]], [0.5, 0.5])  # the batch's sum reaches the threshold
    assert len(q) == 1
    q.push_batch([[0.9]], [0.25])  # below threshold, but the cell is queued: it adds
    point, priority = q.pop()
    assert priority == 1.25
    np.testing.assert_array_equal(point, [0.9])


def test_ties_pop_in_insertion_order_and_a_readded_cell_goes_last() -> None:
    q = CellQueue(1.0, threshold=0.0)
    q.push_batch([[2.5], [0.5]], [1.0, 1.0])
    q.push_batch([[1.5]], [1.0])
    q.push_batch([[3.5], [4.5]], [0.5, 0.5])
    q.push_batch([[3.6]], [0.5])  # cell 3: 1.0, placed anew after the others
    pts, prs = q.pop_batch(5)
    np.testing.assert_array_equal(pts[:, 0], [2.5, 0.5, 1.5, 3.6, 4.5])
    np.testing.assert_array_equal(prs, [1.0, 1.0, 1.0, 1.0, 0.5])


def test_pop_batch_equals_sequential_pops() -> None:
    rng = np.random.default_rng(3)
    pts, prs = rng.uniform(0, 1, (200, 3)), rng.exponential(1.0, 200)
    a, b = CellQueue(0.2, capacity=50), CellQueue(0.2, capacity=50)
    a.push_batch(pts, prs)
    b.push_batch(pts, prs)
    got_pts, got_prs = a.pop_batch(30)
    singles = [b.pop() for _ in range(30)]
    np.testing.assert_array_equal(got_pts, np.stack([p for p, _ in singles]))
    np.testing.assert_array_equal(got_prs, [p for _, p in singles])
    assert np.all(np.diff(got_prs) <= 0)
    assert len(a) == len(b) == 20


def test_peek_len_clear_total_and_empty_pop() -> None:
    q = CellQueue(0.5)
    assert q.peek_priority() == -math.inf and q.total_priority == 0.0 and not q
    with pytest.raises(IndexError):
        q.pop()
    q.push_batch([[0.1, 0.1], [0.9, 0.9]], [2.0, 3.0])
    assert q.peek_priority() == 3.0 and len(q) == 2 and q.total_priority == 5.0
    q.pop()
    assert q.peek_priority() == 2.0 and q.total_priority == 2.0
    pts, prs = q.pop_batch(0)
    assert pts.shape == (0, 2) and prs.shape == (0,)
    q.clear()
    assert len(q) == 0 and q.n_inserted_ == 0 and q.dim == 2


def test_points_are_copied() -> None:
    q = CellQueue(0.5)
    pts = np.array([[0.1, 0.1]])
    q.push_batch(pts, [1.0])
    pts[0, 0] = 0.4
    point, _ = q.pop()
    np.testing.assert_array_equal(point, [0.1, 0.1])


def test_stale_heap_items_stay_bounded() -> None:
    q = CellQueue(1.0, capacity=5, threshold=0.0)
    rng = np.random.default_rng(0)
    for _ in range(2000):
        q.push_batch(rng.uniform(0, 8, (10, 1)), rng.uniform(0, 1, 10))
        if rng.random() < 0.3:
            q.pop()
    assert len(q) <= 5
    assert len(q._heap) <= 2 * len(q) + 256 + 10
    assert len(q._low) <= 2 * len(q) + 256 + 10


@pytest.mark.parametrize(
    ("kwargs", "exc"),
    [({"cell_size": 0.0}, ValueError), ({"cell_size": [0.1, -1.0]}, ValueError),
     ({"cell_size": float("nan")}, ValueError), ({"cell_size": 0.1, "capacity": 0}, ValueError),
     ({"cell_size": 0.1, "capacity": 2.5}, TypeError),
     ({"cell_size": 0.1, "threshold": -1.0}, ValueError),
     ({"cell_size": 0.1, "threshold": "x"}, TypeError)],
)
def test_bad_constructor_arguments(kwargs: dict, exc: type) -> None:
    with pytest.raises(exc):
        CellQueue(**kwargs)


def test_bad_pushes() -> None:
    q = CellQueue([0.1, 0.1])
    with pytest.raises(ValueError, match="priorities"):
        q.push_batch([[0.1, 0.2]], [-1.0])
    with pytest.raises(ValueError, match="priorities"):
        q.push_batch([[0.1, 0.2]], [float("nan")])
    with pytest.raises(ValueError, match="one value per point"):
        q.push_batch([[0.1, 0.2]], [1.0, 2.0])
    with pytest.raises(ValueError, match="columns"):
        q.push_batch([[0.1, 0.2, 0.3]], [1.0])
    with pytest.raises(ValueError, match="finite"):
        q.push_batch([[0.1, float("nan")]], [1.0])
    with pytest.raises(ValueError, match=r"\(m, d\)"):
        q.push_batch([0.1, 0.2], [1.0])
    assert len(q) == 0


# ---------------------------------------------------------------- reference model
class _Reference:
    """Queue semantics stated directly: group the batch, add, threshold, sort, cut."""

    def __init__(self, cell: float, capacity: int, threshold: float) -> None:
        self.cell, self.capacity, self.threshold = cell, capacity, threshold
        self.state: dict[tuple, tuple[float, int, tuple]] = {}
        self.counter = 0

    def order(self) -> list[tuple[tuple, tuple[float, int, tuple]]]:
        return sorted(self.state.items(), key=lambda kv: (-kv[1][0], kv[1][1]))

    def push(self, points: list[tuple], priorities: list[float]) -> None:
        groups: dict[tuple, tuple[float, int]] = {}
        for i, (pt, p) in enumerate(zip(points, priorities, strict=True)):
            key = tuple(math.floor(v / self.cell) for v in pt)
            total, _ = groups.get(key, (0.0, -1))
            groups[key] = (total + p, i)
        for key, (total, i) in groups.items():
            if key in self.state:
                self.state[key] = (self.state[key][0] + total, self.counter + i, points[i])
            elif total >= self.threshold:
                self.state[key] = (total, self.counter + i, points[i])
        self.counter += len(points)
        self.state = dict(self.order()[: self.capacity])

    def pop(self) -> tuple[tuple, float]:
        key, (p, _, pt) = self.order()[0]
        del self.state[key]
        return pt, p


grid = st.integers(-4, 8).map(lambda v: v / 8.0)  # cell 0.25: many shared cells
prio = st.sampled_from([0.0, 0.25, 0.5, 1.0, 1.0, 2.0, 3.0])  # dyadic: sums are exact
batch = st.lists(st.tuples(st.tuples(grid, grid), prio), min_size=1, max_size=12)
ops = st.lists(st.one_of(st.tuples(st.just("push"), batch),
                         st.tuples(st.just("pop"), st.integers(1, 4))), max_size=30)


@settings(max_examples=200, deadline=None)
@given(ops=ops, capacity=st.sampled_from([1, 2, 3, 5, 100]),
       threshold=st.sampled_from([0.0, 0.5, 1.0]))
def test_matches_reference_model(ops: list, capacity: int, threshold: float) -> None:
    q = CellQueue(0.25, capacity=capacity, threshold=threshold)
    ref = _Reference(0.25, capacity, threshold)
    for op, arg in ops:
        if op == "push":
            pts, prs = [pt for pt, _ in arg], [p for _, p in arg]
            q.push_batch(np.array(pts), prs)
            ref.push(pts, prs)
        else:
            got_pts, got_prs = q.pop_batch(arg)
            want = [ref.pop() for _ in range(min(arg, len(ref.state)))]
            assert got_prs.tolist() == [p for _, p in want]
            assert [tuple(r) for r in got_pts.tolist()] == [pt for pt, _ in want]
        assert len(q) == len(ref.state)
        pts_now, prs_now = q.snapshot()
        order = ref.order()
        assert prs_now.tolist() == [v[0] for _, v in order]
        assert [tuple(r) for r in pts_now.tolist()] == [v[2] for _, v in order]
        assert q.total_priority == pytest.approx(sum(v[0] for v in ref.state.values()))
        assert q.peek_priority() == (order[0][1][0] if order else -math.inf)
