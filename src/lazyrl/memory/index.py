"""Exact incremental nearest-neighbour index over scaled points (docs/design.md §3.7).

Static kd-trees (scipy's C++ ``cKDTree``, a log-structured set of them,
:mod:`lazyrl.memory.trees`) hold the bulk of the points; recent inserts wait in a small
brute-force buffer; when the buffer passes a threshold growing as √n it becomes a new tree,
which merges with the younger trees like a counter's digits. A query costs one call per tree
(two or three) plus a vectorised pass over ≤ √n buffered points; an insert costs amortised
O(log² n) (about ten points rebuilt per insert at a million points, where rebuilding one tree
over everything every √n inserts cost ~250 µs per insert).

Exactness. Every candidate's squared distance is recomputed in numpy by one formula
(:func:`sq_distances`), so the trees' own rounding never decides an order; results are sorted
by (distance, id), ties broken by the smaller id; a row whose k-th neighbour might tie with a
point the trees did not return is redone with a ball query. The answers therefore equal a
brute-force search (:func:`brute_force_knn`) exactly, across any sequence of inserts,
replacements, removals, merges and rebuilds (tested with hypothesis).

Ids are slot numbers: :meth:`NeighbourIndex.add` returns the next slot, :meth:`replace` moves
a slot's point (the memory's eviction reuses the slot of the evicted instance), and
:meth:`remove` empties a slot for good.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from lazyrl.memory.distances import IntArray, brute_force_knn, select_sorted, sq_distances
from lazyrl.memory.trees import StaticTree, TreeSet
from lazyrl.types import FloatArray

__all__ = ["IntArray", "NeighbourIndex", "brute_force_knn", "sq_distances"]
_REL = 1e-9  # slack between the trees' distances and numpy's (both exact to ~1e-16)


class NeighbourIndex:
    """Exact k-nearest and radius queries with single inserts between queries.

    Parameters
    ----------
    dim : int
        Dimension of the points.
    buffer_factor : float
        The buffer becomes a tree when it holds more than
        ``max(min_buffer, buffer_factor · √n)`` points; a tree with more stale entries than
        that is rebuilt.
    min_buffer : int
        Smallest buffer threshold.
    leafsize : int
        ``cKDTree`` leaf size.
    growth, merge_below : float, int
        The trees' merge rule (:class:`lazyrl.memory.trees.TreeSet`): the youngest two merge
        while the younger holds at least ``1/growth`` of the older's points or both together
        at most ``merge_below``. Large values mean fewer trees (cheaper queries) and more
        rebuilding (dearer inserts).

    Notes
    -----
    ``docs/design.md §3.7`` (static trees plus a buffer, merged like the digits of a counter);
    ``docs/design.md §8.5`` (no Python loop over points: queries are one call per tree plus
    vectorised numpy for the whole batch).
    """

    def __init__(
        self, dim: int, *, buffer_factor: float = 2.0, min_buffer: int = 64, leafsize: int = 16,
        growth: float = 8.0, merge_below: int = 16384,
    ) -> None:
        if int(dim) < 1:
            raise ValueError(f"dim must be >= 1, got {dim!r}")
        if not float(buffer_factor) > 0:
            raise ValueError(f"buffer_factor must be > 0, got {buffer_factor!r}")
        if int(min_buffer) < 1:
            raise ValueError(f"min_buffer must be >= 1, got {min_buffer!r}")
        if not float(growth) >= 1 or int(merge_below) < 0:
            raise ValueError(f"need growth >= 1 and merge_below >= 0, got {growth!r}, "
                             f"{merge_below!r}")
        self.dim = int(dim)
        self.buffer_factor = float(buffer_factor)
        self.min_buffer = int(min_buffer)
        self.leafsize = int(leafsize)
        self._trees = TreeSet(growth, merge_below, leafsize)
        self._init_storage(64)

    # -- storage -------------------------------------------------------------------------

    def _init_storage(self, cap: int) -> None:
        self._pts = np.full((cap + 1, self.dim), np.inf)  # row −1: the "no point" sentinel
        self._alive = np.zeros(cap + 1, dtype=bool)
        self._trees.grow(cap)
        self._size = 0
        self._n_alive = 0
        self._buf_ids = np.zeros(0, dtype=np.int64)
        self._buf_pts = np.zeros((0, self.dim))  # contiguous copy of the buffered points
        self._nb = 0
        self._limit = self.min_buffer  # the buffer threshold, refreshed on each flush

    def _grow(self, need: int) -> None:
        cap = self._pts.shape[0] - 1
        if need <= cap:
            return
        new_cap = max(need, 2 * cap)
        pts = np.full((new_cap + 1, self.dim), np.inf)
        pts[: self._size] = self._pts[: self._size]
        alive = np.zeros(new_cap + 1, dtype=bool)
        alive[: self._size] = self._alive[: self._size]
        self._pts, self._alive = pts, alive
        self._trees.grow(new_cap)

    def _buffer_push(self, ids: IntArray) -> None:
        need = self._nb + ids.size
        if need > self._buf_ids.size:
            size = max(need, 2 * self._buf_ids.size, 64)
            grown = np.zeros(size, dtype=np.int64)
            grown[: self._nb] = self._buf_ids[: self._nb]
            grown_pts = np.zeros((size, self.dim))
            grown_pts[: self._nb] = self._buf_pts[: self._nb]
            self._buf_ids, self._buf_pts = grown, grown_pts
        self._buf_ids[self._nb : need] = ids
        self._buf_pts[self._nb : need] = self._pts[ids]
        self._nb = need

    def _buffer_drop(self, i: int) -> None:
        pos = np.flatnonzero(self._buf_ids[: self._nb] == i)
        if pos.size:
            p, last = int(pos[0]), self._nb - 1
            self._buf_ids[p] = self._buf_ids[last]
            self._buf_pts[p] = self._buf_pts[last]
            self._nb -= 1

    def _threshold(self) -> int:
        return max(self.min_buffer, int(self.buffer_factor * math.sqrt(max(self._n_alive, 1))))

    def _flush(self) -> None:
        """Turn the buffer into a tree (merging trees by the counter rule)."""
        self._trees.push(self._buf_ids[: self._nb].copy(), self._pts)
        self._nb = 0
        self._limit = self._threshold()

    def _after_detach(self, t: StaticTree | None) -> None:
        if t is not None and t.dead > self._threshold():
            self._trees.compact(t, self._pts)

    # -- public state ----------------------------------------------------------------------

    @property
    def n(self) -> int:
        """Number of live points."""
        return self._n_alive

    @property
    def size(self) -> int:
        """Number of slots (live or removed); ids lie in ``range(size)``."""
        return self._size

    @property
    def points(self) -> FloatArray:
        """``(size, dim)`` view of the points by id (``inf`` rows for removed slots)."""
        return self._pts[: self._size]

    @property
    def alive(self) -> NDArray[np.bool_]:
        """``(size,)`` view: which slots hold a point."""
        return self._alive[: self._size]

    @property
    def n_buffered(self) -> int:
        """Points waiting in the brute-force buffer."""
        return self._nb

    @property
    def n_trees(self) -> int:
        """Number of static trees."""
        return len(self._trees.trees)

    @property
    def n_rebuilds(self) -> int:
        """Trees built so far (buffer flushes, merges, compactions, full rebuilds)."""
        return self._trees.n_builds

    def rebuild(self) -> None:
        """Rebuild one tree over all live points and empty the buffer."""
        live = np.flatnonzero(self._alive[: self._size]).astype(np.int64)
        self._trees.reset(live, self._pts)
        self._nb = 0
        self._limit = self._threshold()

    def _check_points(self, points: ArrayLike, name: str) -> FloatArray:
        p = np.asarray(points, dtype=np.float64)
        if p.ndim == 1:
            p = p[None, :]
        if p.ndim != 2 or p.shape[1] != self.dim:
            raise ValueError(f"{name} must have {self.dim} columns, got shape {p.shape}")
        if not np.all(np.isfinite(p)):
            raise ValueError(f"{name} must be finite")
        return p

    def add(self, point: ArrayLike) -> int:
        """Insert one point; return its id."""
        p = self._check_points(point, "point")
        if p.shape[0] != 1:
            raise ValueError(f"add takes one point, got {p.shape[0]}; use add_batch")
        return self._add_one(p[0])

    def add_batch(self, points: ArrayLike) -> IntArray:
        """Insert ``(n, dim)`` points; return their ids. A large batch becomes one tree."""
        p = self._check_points(points, "points")
        start = self._size
        ids = np.arange(start, start + p.shape[0], dtype=np.int64)
        self._grow(start + p.shape[0])
        self._pts[start : start + p.shape[0]] = p
        self._alive[ids] = True
        self._size += p.shape[0]
        self._n_alive += p.shape[0]
        if p.shape[0] > self._threshold():  # straight into a tree
            self._trees.push(ids, self._pts)
            self._limit = self._threshold()
        else:
            self._buffer_push(ids)
            if self._nb > self._limit:
                self._flush()
        return ids

    def _add_one(self, p: FloatArray) -> int:
        """:meth:`add` for a validated ``(dim,)`` point, without the batch machinery."""
        i = self._size
        if i + 1 > self._pts.shape[0] - 1:
            self._grow(i + 1)
        self._pts[i] = p
        self._alive[i] = True
        self._size = i + 1
        self._n_alive += 1
        nb = self._nb
        if nb == self._buf_ids.size:
            self._buffer_push(np.array([i], dtype=np.int64))
        else:
            self._buf_ids[nb] = i
            self._buf_pts[nb] = p
            self._nb = nb + 1
        if self._nb > self._limit:
            self._flush()
        return i

    def replace(self, i: int, point: ArrayLike) -> None:
        """Move the live point ``i`` to ``point`` (its id stays)."""
        i = self._check_id(i)
        p = self._check_points(point, "point")[0]
        self._pts[i] = p
        t = self._trees.detach(i)
        if t is not None:
            self._buffer_push(np.array([i], dtype=np.int64))
            self._after_detach(t)
            if self._nb > self._limit:
                self._flush()
        else:
            self._buf_pts[np.flatnonzero(self._buf_ids[: self._nb] == i)] = p

    def remove(self, i: int) -> None:
        """Remove the live point ``i``; its slot stays empty."""
        i = self._check_id(i)
        t = self._trees.detach(i)
        if t is None:
            self._buffer_drop(i)
        self._alive[i] = False
        self._pts[i] = np.inf
        self._n_alive -= 1
        self._after_detach(t)

    def _check_id(self, i: int) -> int:
        j = int(i)
        if not (0 <= j < self._size and self._alive[j]):
            raise ValueError(f"no live point with id {i!r}")
        return j

    # -- queries ---------------------------------------------------------------------------

    def candidates(
        self, q: ArrayLike, k: int, radius: float | None = None
    ) -> tuple[IntArray, FloatArray, FloatArray]:
        """Unsorted candidate neighbours of each query, with a completeness bound.

        Returns
        -------
        ids : (m, K) int array
            Each tree's ``k`` nearest (within ``radius``) plus the buffered points that can
            matter; −1 pads.
        d2 : (m, K) array
            Their squared distances (``inf`` for padding, stale entries and points beyond
            ``radius``).
        bound2 : (m,) array
            Every live point with squared distance ≤ ``bound2`` is among the candidates.
        """
        return self._candidates(self._check_points(q, "q"), k, radius)

    def _candidates(
        self, qb: FloatArray, k: int, radius: float | None, mask_radius: bool = True
    ) -> tuple[IntArray, FloatArray, FloatArray]:
        m = qb.shape[0]
        r2 = np.inf if radius is None else float(radius) ** 2
        bound2 = np.full(m, r2)
        lim2 = bound2
        parts = []
        ub = np.inf if radius is None else float(radius) * (1 + _REL)
        for t in self._trees.trees:
            kt = min(int(k) + t.dead, t.n)
            dist, ii = t.tree.query(qb, k=kt, distance_upper_bound=ub)
            dist = dist.reshape(m, kt)
            parts.append(self._trees.valid(t, t.map[ii.reshape(m, kt)]))
            if kt < t.n:  # the tree may hold more points past its last answer
                last = dist[:, -1]
                lim2 = np.minimum(last * last * (1 + _REL), lim2)
                last = last * (1 - _REL)
                bound2 = np.minimum(last * last, bound2)
        if parts:
            ids = parts[0] if len(parts) == 1 else np.concatenate(parts, axis=1)
            d2 = sq_distances(self._pts[ids], qb[:, None, :])
        else:
            ids, d2 = np.full((m, 0), -1, dtype=np.int64), np.zeros((m, 0))
        if self._nb:
            # only buffered points inside some row's reach can matter (bound2 is unchanged)
            bd2 = sq_distances(self._buf_pts[None, : self._nb], qb[:, None, :])
            keep = np.flatnonzero((bd2 <= lim2[:, None]).any(axis=0))
            if keep.size:
                ids = np.concatenate([ids, np.broadcast_to(self._buf_ids[keep], (m, keep.size))],
                                     axis=1)
                d2 = np.concatenate([d2, bd2[:, keep]], axis=1)
        if radius is not None and mask_radius:
            d2[d2 > r2] = np.inf
        return ids, d2, bound2

    def ball(self, q: FloatArray, r: float) -> tuple[IntArray, FloatArray]:
        """All live points within ``r`` (inclusive) of one validated query ``q (dim,)``:
        unsorted ids and their squared distances (:func:`sq_distances`)."""
        ids = self.ball_superset(q, r)
        d2 = sq_distances(self._pts[ids], q)
        keep = d2 <= float(r) * float(r)
        if not keep.all():
            ids, d2 = ids[keep], d2[keep]
        return ids, d2

    def ball_superset(self, q: FloatArray, r: float) -> IntArray:
        """Unsorted ids of all live points within ``r`` of one validated query ``q (dim,)``,
        and possibly a few more up to ``r · (1 + 1e-9)``: one ball query per tree and one
        vectorised pass over the buffer. The memory's state candidate sets
        (:mod:`lazyrl.memory.candidates`) are gathered this way."""
        ids = self._trees.ball(q, float(r) * (1 + _REL))
        if self._nb:
            bd2 = sq_distances(self._buf_pts[: self._nb], q)
            r2 = float(r) * float(r) * (1 + 4 * _REL)
            ids = np.concatenate((ids, self._buf_ids[: self._nb][bd2 <= r2]))
        return ids

    def query_knn(
        self, q: ArrayLike, k: int, radius: float | None = None, *, squared: bool = False
    ) -> tuple[IntArray, FloatArray]:
        """The ``k`` nearest live points of each query within ``radius`` (inclusive).

        Parameters
        ----------
        q : (m, dim) or (dim,) array
        k : int
        radius : float, optional
        squared : bool
            Return squared distances.

        Returns
        -------
        ids : (m, k) int array
            Sorted by (distance, id); −1 where fewer than ``k`` points qualify.
        dist : (m, k) array
            Distances (squared when ``squared``); ``inf`` for padding.
        """
        if int(k) < 1:
            raise ValueError(f"k must be >= 1, got {k!r}")
        k = int(k)
        qb = self._check_points(q, "q")
        ids, d2, bound2 = self.candidates(qb, k + 1, radius)
        ids_s, d2_s = select_sorted(ids, d2, k)
        # a row is exact when its k-th distance lies inside the completeness bound
        last = d2_s[:, -1]
        redo = np.flatnonzero(np.isfinite(last) & (last > bound2))
        for r in redo:
            ids_s[r], d2_s[r] = self._knn_ball(qb[r], k, float(np.sqrt(d2_s[r, -1])), radius)
        ids_s = np.where(np.isfinite(d2_s), ids_s, -1)
        return ids_s, (d2_s if squared else np.sqrt(d2_s))

    def _knn_ball(
        self, q: FloatArray, k: int, r: float, radius: float | None
    ) -> tuple[IntArray, FloatArray]:
        """Exact k-nearest of one query from every point within ``r`` (the tie fallback)."""
        ids_t = self._trees.ball(q, r * (1 + _REL))
        ids = np.concatenate([ids_t, self._buf_ids[: self._nb]])[None, :]
        d2 = sq_distances(self._pts[ids], q[None, None, :])
        if radius is not None:
            d2[d2 > float(radius) ** 2] = np.inf
        out_ids, out_d2 = select_sorted(ids, d2, k)
        return out_ids[0], out_d2[0]

    def query_radius(
        self, q: ArrayLike, r: float, *, squared: bool = False
    ) -> tuple[IntArray, FloatArray]:
        """All live points within ``r`` (inclusive) of each query, padded to the largest count.

        Returns ids ``(m, c)`` sorted by (distance, id) with −1 padding, and distances.
        """
        qb = self._check_points(q, "q")
        m = qb.shape[0]
        parts = []
        for t in self._trees.trees:
            lists = t.tree.query_ball_point(qb, float(r) * (1 + _REL), return_sorted=False)
            lens = np.fromiter((len(x) for x in lists), dtype=np.int64, count=m)
            width = int(lens.max()) if m else 0
            flat = np.fromiter((i for x in lists for i in x), dtype=np.int64, count=lens.sum())
            cols = np.arange(width)[None, :]
            mask = cols < lens[:, None]
            tree_pos = np.full((m, width), t.n, dtype=np.int64)
            tree_pos[mask] = flat
            parts.append(self._trees.valid(t, t.map[tree_pos]))
        if self._nb:
            parts.append(np.broadcast_to(self._buf_ids[: self._nb], (m, self._nb)))
        if not parts:
            return np.full((m, 0), -1, dtype=np.int64), np.zeros((m, 0))
        ids = np.concatenate(parts, axis=1)
        d2 = sq_distances(self._pts[ids], qb[:, None, :])
        d2[d2 > float(r) ** 2] = np.inf
        ids_s, d2_s = select_sorted(ids, d2, ids.shape[1])
        width = int(np.isfinite(d2_s).sum(axis=1).max()) if m else 0
        ids_s, d2_s = ids_s[:, :width], d2_s[:, :width]
        ids_s = np.where(np.isfinite(d2_s), ids_s, -1)
        return ids_s, (d2_s if squared else np.sqrt(d2_s))

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        self._trees.restore(self._pts)  # trees are caches of the points: rebuilt on load
