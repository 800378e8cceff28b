"""A log-structured set of static kd-trees (docs/design.md §3.7).

:class:`~lazyrl.memory.index.NeighbourIndex` keeps the bulk of its points in static
``cKDTree``\\ s (scipy builds one in O(n log n) and cannot insert into it). Rebuilding one tree
over everything each time the insert buffer fills costs O(n log n) per √n inserts, about
0.5 s every 2000 inserts at a million points. Here the buffer becomes a new small tree instead,
and trees are merged like the digits of a counter: after a push, the youngest two merge while
the younger holds at least ``1/growth`` of the older's points, or while both together hold at
most ``merge_below`` points (small trees are cheap to rebuild and each costs a query call).
Tree sizes then fall geometrically, so there are O(log n) trees (two or three in practice)
and each point is rebuilt O(log n) times over its life: amortised O(log² n) per insert,
about ten points rebuilt per insert at a million points.

Points leave a tree without a rebuild (replacement, removal): ``home[id]`` names the tree that
holds the id's current point (``-1``: buffered or removed), so a tree's answer for an id whose
home moved is stale and is masked; a tree with more stale entries than the index's threshold
is rebuilt from its live ids alone.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from lazyrl.types import FloatArray

IntArray = NDArray[np.int64]
_EMPTY = np.zeros(0, dtype=np.int64)


class StaticTree:
    """One static tree: ``tree`` over the points of ``ids`` (as they were at build time).

    ``map`` is ``ids`` with a trailing −1, so the tree's "no neighbour" position (``n``)
    maps to the sentinel id; ``dead`` counts the ids whose point has left this tree.
    """

    __slots__ = ("dead", "map", "n", "serial", "tree")

    def __init__(self, tree: Any, ids: IntArray, serial: int) -> None:
        self.tree = tree
        self.map = np.append(ids, -1)
        self.n = int(ids.size)
        self.dead = 0
        self.serial = serial


class TreeSet:
    """The trees of one index, oldest (largest) first.

    Parameters
    ----------
    growth : float
        Merge the youngest two trees while ``growth · n_younger ≥ n_older``.
    merge_below : int
        ... or while together they hold at most this many points.
    leafsize : int
        ``cKDTree`` leaf size.
    """

    def __init__(self, growth: float, merge_below: int, leafsize: int) -> None:
        self.growth = float(growth)
        self.merge_below = int(merge_below)
        self.leafsize = int(leafsize)
        self.trees: list[StaticTree] = []
        self.home = np.full(65, -1, dtype=np.int64)  # by id; the last slot is the −1 sentinel
        self.n_builds = 0
        self._serial = 0
        self._pending: list[tuple[IntArray, int, int]] = []  # trees to rebuild after loading

    @property
    def n_points(self) -> int:
        """Entries over all trees, stale ones included."""
        return sum(t.n for t in self.trees)

    @property
    def n_dead(self) -> int:
        """Stale entries over all trees."""
        return sum(t.dead for t in self.trees)

    def grow(self, cap: int) -> None:
        """Make room for ids ``< cap``."""
        if cap + 1 > self.home.size:
            home = np.full(max(cap + 1, 2 * self.home.size), -1, dtype=np.int64)
            home[: self.home.size - 1] = self.home[:-1]
            self.home = home

    def _build(self, ids: IntArray, pts: FloatArray) -> StaticTree:
        self._serial += 1
        tree = cKDTree(pts[ids], leafsize=self.leafsize, balanced_tree=False,
                       compact_nodes=False)
        self.home[ids] = self._serial
        self.n_builds += 1
        return StaticTree(tree, ids, self._serial)

    def live_ids(self, t: StaticTree) -> IntArray:
        """The ids whose current point ``t`` holds."""
        ids = t.map[:-1]
        return ids[self.home[ids] == t.serial] if t.dead else ids

    def push(self, ids: IntArray, pts: FloatArray) -> None:
        """Add a tree over ``ids`` (rows of ``pts``), then merge by the counter rule."""
        if ids.size == 0:
            return
        trees = self.trees
        trees.append(self._build(ids, pts))
        while len(trees) >= 2:
            old, young = trees[-2], trees[-1]
            n_old, n_young = old.n - old.dead, young.n - young.dead
            if self.growth * n_young < n_old and n_old + n_young > self.merge_below:
                break
            merged = np.concatenate([self.live_ids(old), self.live_ids(young)])
            del trees[-2:]
            trees.append(self._build(merged, pts))

    def reset(self, ids: IntArray, pts: FloatArray) -> None:
        """Replace every tree by one over ``ids``."""
        self.home[:] = -1
        self.trees = []
        if ids.size:
            self.trees.append(self._build(ids, pts))

    def detach(self, i: int) -> StaticTree | None:
        """Mark id ``i``'s tree entry stale; return its tree (None when ``i`` was in none)."""
        s = int(self.home[i])
        if s < 0:
            return None
        self.home[i] = -1
        for t in self.trees:
            if t.serial == s:
                t.dead += 1
                return t
        raise RuntimeError(f"id {i} names a tree that does not exist")  # pragma: no cover

    def compact(self, t: StaticTree, pts: FloatArray) -> None:
        """Rebuild tree ``t`` from its live ids (drops its stale entries)."""
        pos = self.trees.index(t)
        live = self.live_ids(t)
        if live.size:
            self.trees[pos] = self._build(live, pts)
        else:
            del self.trees[pos]

    def valid(self, t: StaticTree, ids: IntArray) -> IntArray:
        """``ids`` from tree ``t`` with its stale entries set to −1."""
        if not t.dead:
            return ids
        return np.where(self.home[ids] == t.serial, ids, -1)

    def ball(self, q: FloatArray, r: float) -> IntArray:
        """Ids of all live tree points within ``r`` of one query ``q (dim,)`` by the trees'
        own arithmetic (callers recompute distances and pass a slightly larger ``r``)."""
        parts = []
        for t in self.trees:
            hit = t.tree.query_ball_point(q, r, return_sorted=False)
            if hit:
                ids = t.map[np.fromiter(hit, dtype=np.int64, count=len(hit))]
                if t.dead:
                    ids = ids[self.home[ids] == t.serial]
                parts.append(ids)
        if not parts:
            return _EMPTY
        return parts[0] if len(parts) == 1 else np.concatenate(parts)

    def __getstate__(self) -> dict[str, Any]:
        # a cKDTree is a cache of its points: keep what rebuilds each tree exactly as it was
        # (its ids, stale entries included, its serial and stale count), not the tree
        state = self.__dict__.copy()
        state["trees"] = [(t.map[:-1].copy(), t.serial, t.dead) for t in self.trees]
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        self._pending = state["trees"]  # the owner rebuilds them with its points
        self.trees = []

    def restore(self, pts: FloatArray) -> None:
        """Rebuild the trees after loading (their ids were saved, not the trees).

        Each tree gets back its ids in their order, its serial and its stale count, so the
        index behaves afterwards as it would have without the round trip. A stale entry's
        point has moved or gone since its tree was built; it is built at the id's current
        point (the origin for a removed id): :meth:`valid` masks stale entries, and a query
        asks each tree for ``k + dead`` points, so where they sit does not change an answer.
        """
        trees = []
        for ids, serial, dead in self._pending:
            at = pts[ids]
            if dead:
                at = np.where(np.isfinite(at), at, 0.0)
            tree = cKDTree(at, leafsize=self.leafsize, balanced_tree=False, compact_nodes=False)
            t = StaticTree(tree, ids, int(serial))
            t.dead = int(dead)
            trees.append(t)
        self.trees = trees
        self._pending = []
