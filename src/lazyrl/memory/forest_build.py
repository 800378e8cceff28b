"""Building the static kd-trees of :class:`lazyrl.memory.forest.Forest` in numba.

A tree over ``n`` ids is written into a region of the forest's flat arrays
(docs/design.md §3.7 describes the log-structured set of trees these regions hold):

* entries ``ent_off .. ent_off + n``: ``tree_points`` rows (a copy of each id's point, in
  tree order, so that a leaf scan reads contiguous memory) and ``tree_ids``;
* nodes ``node_off .. node_off + n_nodes``: the bounding box of each node's points
  (``node_lo``, ``node_hi``) and ``node_int[node] = (start, end, left, right)``, the node's
  entry range and its children (``-1`` in a leaf), all as absolute positions in the arrays.

The build is iterative (an explicit stack, no recursion over nodes): each node's box is the
exact box of its points; a node with more than ``leafsize`` points is split at the median of
its widest box side by an in-place selection that moves ``tree_points`` rows and
``tree_ids`` together. Boxes (rather than split planes) keep pruning exact whatever the
ties at a median: a point always lies inside its node's box.
"""

from __future__ import annotations

from typing import Any

import numba
import numpy as np
from numpy.typing import NDArray

from lazyrl.types import FloatArray

IntArray = NDArray[np.int64]
_STACK = 128  # deeper than any median-split tree over fewer than 2**100 points

__all__ = ["TREE_COLUMNS", "ForestTrees", "build_tree", "max_nodes"]

TREE_COLUMNS = ("root", "n_nodes", "node_room", "ent_off", "n_ent", "ent_room", "dead")
"""The columns of :attr:`ForestTrees.trees`: a tree's nodes are ``root .. root + n_nodes``
inside a region of ``node_room`` nodes, its entries ``ent_off .. ent_off + n_ent`` inside
``ent_room``, ``dead`` of them stale."""
ROOT, N_NODES, NODE_ROOM, ENT_OFF, N_ENT, ENT_ROOM, DEAD = range(7)


def max_nodes(n: int, leafsize: int) -> int:
    """An upper bound on the nodes of a tree over ``n`` points.

    A split node has more than ``leafsize`` points and halves them, so every leaf of a tree
    with more than ``leafsize`` points holds at least ``(leafsize + 1) // 2``; a binary tree
    with ``L`` leaves has ``2L − 1`` nodes.
    """
    if n <= leafsize:
        return 1
    return 2 * (n // ((leafsize + 1) // 2)) - 1


@numba.njit(cache=True, nogil=True)
def _swap_rows(pts: FloatArray, ids: IntArray, a: int, b: int) -> None:
    for j in range(pts.shape[1]):
        t = pts[a, j]
        pts[a, j] = pts[b, j]
        pts[b, j] = t
    i = ids[a]
    ids[a] = ids[b]
    ids[b] = i


@numba.njit(cache=True, nogil=True)
def _median3(a: float, b: float, c: float) -> float:
    if a < b:
        if b < c:
            return b
        return c if a < c else a
    if a < c:
        return a
    return c if b < c else b


@numba.njit(cache=True, nogil=True)
def select_rows(pts: FloatArray, ids: IntArray, lo: int, hi: int, kth: int, d: int) -> None:
    """Reorder rows ``lo .. hi`` (inclusive) so that row ``kth`` holds the value of its rank in
    column ``d``, rows before it no larger and rows after it no smaller.

    Wirth's selection with a median-of-three pivot: the two-sided scan swaps equal keys and
    moves both ends, so runs of duplicate coordinates (a lattice, repeated points) still
    halve the range instead of degrading to quadratic time.
    """
    while lo < hi:
        pivot = _median3(pts[lo, d], pts[(lo + hi) >> 1, d], pts[hi, d])
        i, j = lo, hi
        while i <= j:
            while pts[i, d] < pivot:
                i += 1
            while pivot < pts[j, d]:
                j -= 1
            if i <= j:
                _swap_rows(pts, ids, i, j)
                i += 1
                j -= 1
        if j < kth:
            lo = i
        if kth < i:
            hi = j


@numba.njit(cache=True, nogil=True)
def _node_box(pts: FloatArray, s: int, e: int, lo: FloatArray, hi: FloatArray,
              node: int) -> int:
    """Write the box of rows ``s .. e`` into ``lo[node]``, ``hi[node]``; return its widest
    dimension (the first of equal widths)."""
    dim = pts.shape[1]
    for j in range(dim):
        lo[node, j] = pts[s, j]
        hi[node, j] = pts[s, j]
    for p in range(s + 1, e):
        for j in range(dim):
            v = pts[p, j]
            if v < lo[node, j]:
                lo[node, j] = v
            elif v > hi[node, j]:
                hi[node, j] = v
    best, width = 0, -1.0
    for j in range(dim):
        w = hi[node, j] - lo[node, j]
        if w > width:
            best, width = j, w
    return best


@numba.njit(cache=True, nogil=True)
def build_tree(points: FloatArray, ids: IntArray, tree_points: FloatArray, tree_ids: IntArray,
               node_lo: FloatArray, node_hi: FloatArray, node_int: IntArray, ent_off: int,
               node_off: int, leafsize: int) -> int:
    """Build a tree over ``points[ids]`` into the regions at ``ent_off`` and ``node_off``.

    Parameters
    ----------
    points : (size, dim) array
        The points by id.
    ids : (n,) int array, n >= 1
        The ids the tree holds.
    tree_points, tree_ids, node_lo, node_hi, node_int
        The forest's flat arrays (module docstring), written in place; the caller makes
        room for ``n`` entries and :func:`max_nodes` nodes.
    ent_off, node_off : int
        Where the tree's entries and nodes start; its root is ``node_off``.
    leafsize : int
        Largest number of points in a leaf.

    Returns
    -------
    int
        The number of nodes written.
    """
    n = ids.shape[0]
    for p in range(n):
        tree_ids[ent_off + p] = ids[p]
        for j in range(points.shape[1]):
            tree_points[ent_off + p, j] = points[ids[p], j]
    stack = np.empty((_STACK, 3), dtype=np.int64)
    stack[0, 0], stack[0, 1], stack[0, 2] = node_off, ent_off, ent_off + n
    sp, nxt = 1, node_off + 1
    while sp > 0:
        sp -= 1
        node, s, e = stack[sp, 0], stack[sp, 1], stack[sp, 2]
        d = _node_box(tree_points, s, e, node_lo, node_hi, node)
        node_int[node, 0], node_int[node, 1] = s, e
        if e - s <= leafsize:
            node_int[node, 2], node_int[node, 3] = -1, -1
            continue
        mid = s + (e - s) // 2
        select_rows(tree_points, tree_ids, s, e - 1, mid, d)
        node_int[node, 2], node_int[node, 3] = nxt, nxt + 1
        stack[sp, 0], stack[sp, 1], stack[sp, 2] = nxt, s, mid
        stack[sp + 1, 0], stack[sp + 1, 1], stack[sp + 1, 2] = nxt + 1, mid, e
        sp += 2
        nxt += 2
    return nxt - node_off


def _grown(a: np.ndarray, need: int) -> np.ndarray:
    """``a`` with at least ``need`` rows (doubling), the old rows kept."""
    if need <= a.shape[0]:
        return a
    out = np.zeros((max(need, 2 * a.shape[0]), *a.shape[1:]), dtype=a.dtype)
    out[: a.shape[0]] = a
    return out


class ForestTrees:
    """The static trees of a forest in one set of flat arrays, oldest (largest) first.

    Trees follow one another in the arrays in age order, each in a region of entries and
    nodes of its own (its ``*_room``). A merge of the youngest two rebuilds the tail in
    place; a compaction rebuilds a tree inside its own region (fewer points never need more
    nodes: the node count of a median-split tree grows with its points), leaving a gap that
    the next merge over that region reclaims.

    Parameters
    ----------
    dim : int
    leafsize : int
        Largest number of points in a leaf.
    growth, merge_below : float, int
        The merge rule (docs/design.md §3.7): after a push the youngest
        two merge while ``growth · n_younger >= n_older`` or both together hold at most
        ``merge_below`` live points.

    Attributes
    ----------
    home : (cap,) int array
        By id: the entry position holding the id's current point, ``-1`` for none; the
        forest keeps its buffer positions here as ``-2 - position``.
    """

    def __init__(self, dim: int, leafsize: int, growth: float, merge_below: int) -> None:
        self.dim, self.leafsize = int(dim), int(leafsize)
        self.growth, self.merge_below = float(growth), int(merge_below)
        self.tree_points = np.zeros((64, self.dim))
        self.tree_ids = np.zeros(64, dtype=np.int64)
        self.node_lo = np.zeros((16, self.dim))
        self.node_hi = np.zeros((16, self.dim))
        self.node_int = np.zeros((16, 4), dtype=np.int64)
        self.trees = np.zeros((8, len(TREE_COLUMNS)), dtype=np.int64)
        self.n_trees = 0
        self.home = np.full(64, -1, dtype=np.int64)
        self.n_builds = 0

    def grow_ids(self, cap: int) -> None:
        """Make room in :attr:`home` for ids ``< cap``."""
        if cap > self.home.size:
            home = np.full(max(cap, 2 * self.home.size), -1, dtype=np.int64)
            home[: self.home.size] = self.home
            self.home = home

    def ends(self) -> tuple[int, int]:
        """The first entry and node position after the youngest tree's region."""
        if self.n_trees == 0:
            return 0, 0
        row = self.trees[self.n_trees - 1]
        return int(row[ENT_OFF] + row[ENT_ROOM]), int(row[ROOT] + row[NODE_ROOM])

    def views(self) -> tuple[Any, ...]:
        """The used part of the arrays, in the order of the forest's kernel arguments."""
        ent_end, node_end = self.ends()
        return (self.tree_points[:ent_end], self.tree_ids[:ent_end], self.node_lo[:node_end],
                self.node_hi[:node_end], self.node_int[:node_end], self.trees[: self.n_trees])

    def live_ids(self, t: int) -> IntArray:
        """A copy of the ids whose current point tree ``t`` holds."""
        o, n = int(self.trees[t, ENT_OFF]), int(self.trees[t, N_ENT])
        ids = self.tree_ids[o : o + n]
        return ids[ids >= 0] if self.trees[t, DEAD] else ids.copy()

    def live_counts(self) -> IntArray:
        """Live entries per tree."""
        rows = self.trees[: self.n_trees]
        return rows[:, N_ENT] - rows[:, DEAD]

    def _build_at(self, t: int, ids: IntArray, points: FloatArray, ent_off: int,
                  node_off: int, room: tuple[int, int] | None) -> None:
        """Build row ``t`` over ``ids`` at the given offsets (``room``: keep the region's
        size; None: a new region at the end, just large enough)."""
        n = int(ids.size)
        if room is None:
            room = (n, max_nodes(n, self.leafsize))
            self.tree_points = _grown(self.tree_points, ent_off + room[0])
            self.tree_ids = _grown(self.tree_ids, ent_off + room[0])
            self.node_lo = _grown(self.node_lo, node_off + room[1])
            self.node_hi = _grown(self.node_hi, node_off + room[1])
            self.node_int = _grown(self.node_int, node_off + room[1])
        n_nodes = build_tree(points, ids, self.tree_points, self.tree_ids, self.node_lo,
                             self.node_hi, self.node_int, ent_off, node_off, self.leafsize)
        self.home[self.tree_ids[ent_off : ent_off + n]] = np.arange(ent_off, ent_off + n)
        self.trees[t] = (node_off, n_nodes, room[1], ent_off, n, room[0], 0)
        self.n_builds += 1

    def _append(self, ids: IntArray, points: FloatArray) -> None:
        ent_end, node_end = self.ends()
        self.trees = _grown(self.trees, self.n_trees + 1)
        self._build_at(self.n_trees, ids, points, ent_end, node_end, None)
        self.n_trees += 1

    def push(self, ids: IntArray, points: FloatArray) -> None:
        """Add a tree over ``ids`` (rows of ``points``), then merge by the counter rule."""
        if ids.size == 0:
            return
        self._append(ids, points)
        while self.n_trees >= 2:
            n_old, n_young = (int(v) for v in self.live_counts()[-2:])
            if self.growth * n_young < n_old and n_old + n_young > self.merge_below:
                break
            merged = np.concatenate([self.live_ids(self.n_trees - 2),
                                     self.live_ids(self.n_trees - 1)])
            self.n_trees -= 2  # the tail's regions are rebuilt from the older one's start
            if merged.size:
                self._append(merged, points)

    def reset(self, ids: IntArray, points: FloatArray) -> None:
        """Replace every tree by one over ``ids``."""
        self.home[:] = -1
        self.n_trees = 0
        if ids.size:
            self._append(ids, points)

    def detach(self, i: int) -> int:
        """Mark id ``i``'s entry stale; return its tree's row (``-1``: ``i`` was in none)."""
        p = int(self.home[i])
        if p < 0:
            return -1
        t = int(np.searchsorted(self.trees[: self.n_trees, ENT_OFF], p, side="right")) - 1
        self.tree_ids[p] = -1
        self.trees[t, DEAD] += 1
        self.home[i] = -1
        return t

    def compact(self, t: int, points: FloatArray) -> None:
        """Rebuild tree ``t`` from its live ids inside its region (drop it when none)."""
        live = self.live_ids(t)
        row = self.trees[t].copy()
        if live.size:
            self._build_at(t, live, points, int(row[ENT_OFF]), int(row[ROOT]),
                           (int(row[ENT_ROOM]), int(row[NODE_ROOM])))
            return
        if t == self.n_trees - 1:
            self.n_trees -= 1
            return
        # an empty middle tree keeps its region as a zero-entry row (queries skip it), so the
        # regions still follow one another and the next merge over it reclaims the space
        self.trees[t, N_ENT] = 0
        self.trees[t, DEAD] = 0
