"""Exact incremental nearest-neighbour index over scaled points (DESIGN.md "The instance memory").

A static kd-tree (scipy's C++ ``cKDTree``) holds the bulk of the points; recent inserts wait in
a small brute-force buffer; the tree is rebuilt over everything when the buffer passes a
threshold growing as √n. With that threshold a rebuild (O(n log n)) happens every ~√n
inserts, and a query costs one tree query plus a brute-force pass over ≤ √n buffered points.

Exactness. Every candidate's squared distance is recomputed in numpy by one formula
(:func:`sq_distances`), so the tree's own rounding never decides an order; results are sorted
by (distance, id), ties broken by the smaller id; a row whose k-th neighbour might tie with a
point the tree did not return is redone with a ball query. The answers therefore equal a
brute-force search (:func:`brute_force_knn`) exactly, across any sequence of inserts,
replacements, removals and rebuilds (tested with hypothesis).

Ids are slot numbers: :meth:`NeighbourIndex.add` returns the next slot, :meth:`replace` moves
a slot's point (the memory's eviction reuses the slot of the evicted instance), and
:meth:`remove` empties a slot for good.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial import cKDTree

from lazyrl.types import FloatArray

IntArray = NDArray[np.int64]
_REL = 1e-9  # slack between the tree's distances and numpy's (both exact to ~1e-16)


def sq_distances(points: FloatArray, q: FloatArray) -> FloatArray:
    """Squared Euclidean distances ``Σ_j (points[..., j] − q[..., j])²`` (broadcasting).

    The one formula every query path uses, so that equal inputs give bit-equal distances.
    Accumulated coordinate by coordinate (faster here than a reduction over a short last
    axis).
    """
    acc = np.subtract(points[..., 0], q[..., 0])
    acc *= acc
    for j in range(1, points.shape[-1]):
        x = np.subtract(points[..., j], q[..., j])
        x *= x
        acc += x
    return acc


def brute_force_knn(
    points: FloatArray, q: FloatArray, k: int, radius: float | None = None
) -> tuple[IntArray, FloatArray]:
    """Reference k-nearest search: ids ``(m, k)`` (−1 padded) and squared distances.

    Sorted by (distance, id); only points with distance ≤ ``radius`` count. Rows of
    ``points`` holding ``inf`` (removed slots) never match.
    """
    qb = np.atleast_2d(np.asarray(q, dtype=np.float64))
    d2 = sq_distances(points[None, :, :], qb[:, None, :]) if len(points) else np.zeros((len(qb), 0))
    if radius is not None:
        d2 = np.where(d2 <= radius * radius, d2, np.inf)
    ids = np.broadcast_to(np.arange(d2.shape[1]), d2.shape)
    order = np.lexsort((ids, d2), axis=-1)[:, :k]
    d2s = np.take_along_axis(d2, order, axis=1)
    out = np.where(np.isfinite(d2s), order, -1)
    pad = k - out.shape[1]
    if pad > 0:
        out = np.pad(out, ((0, 0), (0, pad)), constant_values=-1)
        d2s = np.pad(d2s, ((0, 0), (0, pad)), constant_values=np.inf)
    return out.astype(np.int64), d2s


class NeighbourIndex:
    """Exact k-nearest and radius queries with single inserts between queries.

    Parameters
    ----------
    dim : int
        Dimension of the points.
    buffer_factor : float
        The buffer is merged into the tree when it holds more than
        ``max(min_buffer, buffer_factor · √n)`` points.
    min_buffer : int
        Smallest rebuild threshold.
    leafsize : int
        ``cKDTree`` leaf size.

    Notes
    -----
    DESIGN.md "The instance memory"; STYLE.md 16 (no Python loop over points: queries are one
    tree call plus vectorised numpy for the whole batch).
    """

    def __init__(
        self, dim: int, *, buffer_factor: float = 2.0, min_buffer: int = 64, leafsize: int = 16
    ) -> None:
        if int(dim) < 1:
            raise ValueError(f"dim must be >= 1, got {dim!r}")
        if not float(buffer_factor) > 0:
            raise ValueError(f"buffer_factor must be > 0, got {buffer_factor!r}")
        if int(min_buffer) < 1:
            raise ValueError(f"min_buffer must be >= 1, got {min_buffer!r}")
        self.dim = int(dim)
        self.buffer_factor = float(buffer_factor)
        self.min_buffer = int(min_buffer)
        self.leafsize = int(leafsize)
        self._init_storage(64)
        self.n_rebuilds = 0

    # -- storage -------------------------------------------------------------------------

    def _init_storage(self, cap: int) -> None:
        self._pts = np.full((cap + 1, self.dim), np.inf)  # row −1: the "no point" sentinel
        self._alive = np.zeros(cap + 1, dtype=bool)
        self._in_tree = np.zeros(cap + 1, dtype=bool)
        self._in_tree[-1] = True  # so that the sentinel id −1 is never masked as stale
        self._size = 0
        self._n_alive = 0
        self._tree: Any = None
        self._tree_map = np.full(1, -1, dtype=np.int64)
        self._n_tree = 0
        self._tree_dead = 0
        self._buf_ids = np.zeros(0, dtype=np.int64)
        self._buf_pts = np.zeros((0, self.dim))  # contiguous copy of the buffered points
        self._nb = 0

    def _grow(self, need: int) -> None:
        cap = self._pts.shape[0] - 1
        if need <= cap:
            return
        new_cap = max(need, 2 * cap)
        pts = np.full((new_cap + 1, self.dim), np.inf)
        pts[: self._size] = self._pts[: self._size]
        alive = np.zeros(new_cap + 1, dtype=bool)
        alive[: self._size] = self._alive[: self._size]
        in_tree = np.zeros(new_cap + 1, dtype=bool)
        in_tree[: self._size] = self._in_tree[: self._size]
        in_tree[-1] = True
        self._pts, self._alive, self._in_tree = pts, alive, in_tree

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

    def _maybe_rebuild(self) -> None:
        if self._nb > self._threshold() or self._tree_dead > self._threshold():
            self.rebuild()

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

    def rebuild(self) -> None:
        """Rebuild the tree over all live points and empty the buffer."""
        live = np.flatnonzero(self._alive[: self._size]).astype(np.int64)
        self._in_tree[: self._size] = False
        self._in_tree[live] = True
        if live.size:
            self._tree = cKDTree(
                self._pts[live], leafsize=self.leafsize, balanced_tree=False, compact_nodes=False
            )
        else:
            self._tree = None
        self._tree_map = np.append(live, -1)
        self._n_tree = int(live.size)
        self._tree_dead = 0
        self._nb = 0
        self.n_rebuilds += 1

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
        return int(self.add_batch(p)[0])

    def add_batch(self, points: ArrayLike) -> IntArray:
        """Insert ``(n, dim)`` points; return their ids. A large batch triggers one rebuild."""
        p = self._check_points(points, "points")
        start = self._size
        ids = np.arange(start, start + p.shape[0], dtype=np.int64)
        self._grow(start + p.shape[0])
        self._pts[start : start + p.shape[0]] = p
        self._alive[ids] = True
        self._in_tree[ids] = False
        self._size += p.shape[0]
        self._n_alive += p.shape[0]
        self._buffer_push(ids)
        self._maybe_rebuild()
        return ids

    def _add_one(self, p: FloatArray) -> int:
        """:meth:`add` for a validated ``(dim,)`` point, without the batch machinery."""
        i = self._size
        if i + 1 > self._pts.shape[0] - 1:
            self._grow(i + 1)
        self._pts[i] = p
        self._alive[i] = True
        self._in_tree[i] = False
        self._size = i + 1
        self._n_alive += 1
        nb = self._nb
        if nb == self._buf_ids.size:
            self._buffer_push(np.array([i], dtype=np.int64))
        else:
            self._buf_ids[nb] = i
            self._buf_pts[nb] = p
            self._nb = nb + 1
        if self._nb > self.min_buffer and self._nb > self._threshold():
            self.rebuild()
        return i

    def replace(self, i: int, point: ArrayLike) -> None:
        """Move the live point ``i`` to ``point`` (its id stays)."""
        i = self._check_id(i)
        p = self._check_points(point, "point")[0]
        self._pts[i] = p
        if self._in_tree[i]:
            self._in_tree[i] = False
            self._tree_dead += 1
            self._buffer_push(np.array([i], dtype=np.int64))
        else:
            self._buf_pts[np.flatnonzero(self._buf_ids[: self._nb] == i)] = p
        self._maybe_rebuild()

    def remove(self, i: int) -> None:
        """Remove the live point ``i``; its slot stays empty."""
        i = self._check_id(i)
        if self._in_tree[i]:
            self._in_tree[i] = False
            self._tree_dead += 1
        else:
            self._buffer_drop(i)
        self._alive[i] = False
        self._pts[i] = np.inf
        self._n_alive -= 1
        self._maybe_rebuild()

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
            The tree's ``k`` nearest (within ``radius``) plus every buffered point; −1 pads.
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
        ids = np.full((m, 0), -1, dtype=np.int64)
        d2 = np.zeros((m, 0))
        if self._n_tree:
            kt = min(int(k) + self._tree_dead, self._n_tree)
            ub = np.inf if radius is None else float(radius) * (1 + _REL)
            dist, ii = self._tree.query(qb, k=kt, distance_upper_bound=ub)
            dist = dist.reshape(m, kt)
            ids = self._tree_map[ii.reshape(m, kt)]
            if self._tree_dead:
                ids = np.where(self._in_tree[ids], ids, -1)
            if kt < self._n_tree:  # the tree may hold more points past its last answer
                last = dist[:, -1]
                lim2 = np.minimum(last * last * (1 + _REL), r2)
                last = last * (1 - _REL)
                bound2 = np.minimum(last * last, bound2)
            d2 = sq_distances(self._pts[ids], qb[:, None, :])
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
        ids_s, d2_s = _select(ids, d2, k)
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
        ii = np.asarray(self._tree.query_ball_point(q, r * (1 + _REL)), dtype=np.int64)
        ids_t = self._tree_map[ii]
        ids_t = ids_t[self._in_tree[ids_t]]
        ids = np.concatenate([ids_t, self._buf_ids[: self._nb]])[None, :]
        d2 = sq_distances(self._pts[ids], q[None, None, :])
        if radius is not None:
            d2[d2 > float(radius) ** 2] = np.inf
        out_ids, out_d2 = _select(ids, d2, k)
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
        if self._n_tree:
            lists = self._tree.query_ball_point(qb, float(r) * (1 + _REL), return_sorted=False)
            lens = np.fromiter((len(x) for x in lists), dtype=np.int64, count=m)
            width = int(lens.max()) if m else 0
            flat = np.fromiter((i for x in lists for i in x), dtype=np.int64, count=lens.sum())
            cols = np.arange(width)[None, :]
            mask = cols < lens[:, None]
            tree_pos = np.full((m, width), self._n_tree, dtype=np.int64)
            tree_pos[mask] = flat
            ids_t = self._tree_map[tree_pos]
            if self._tree_dead:
                ids_t = np.where(self._in_tree[ids_t], ids_t, -1)
            parts.append(ids_t)
        if self._nb:
            parts.append(np.broadcast_to(self._buf_ids[: self._nb], (m, self._nb)))
        if not parts:
            return np.full((m, 0), -1, dtype=np.int64), np.zeros((m, 0))
        ids = np.concatenate(parts, axis=1)
        d2 = sq_distances(self._pts[ids], qb[:, None, :])
        d2[d2 > float(r) ** 2] = np.inf
        ids_s, d2_s = _select(ids, d2, ids.shape[1])
        width = int(np.isfinite(d2_s).sum(axis=1).max()) if m else 0
        ids_s, d2_s = ids_s[:, :width], d2_s[:, :width]
        ids_s = np.where(np.isfinite(d2_s), ids_s, -1)
        return ids_s, (d2_s if squared else np.sqrt(d2_s))

    def __getstate__(self) -> dict[str, Any]:
        state = self.__dict__.copy()
        state["_tree"] = None  # a tree is a cache of the points: rebuilt on load
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        n_rebuilds = self.n_rebuilds
        self.rebuild()
        self.n_rebuilds = n_rebuilds


def _select(ids: IntArray, d2: FloatArray, k: int) -> tuple[IntArray, FloatArray]:
    """The ``k`` smallest of each row by (d2, id), padded with (−1, inf)."""
    width = ids.shape[1]
    key_ids = np.where(np.isfinite(d2), ids, np.iinfo(np.int64).max)
    order = np.lexsort((key_ids, d2), axis=-1)[:, :k]
    out_ids = np.take_along_axis(ids, order, axis=1)
    out_d2 = np.take_along_axis(d2, order, axis=1)
    if width < k:
        out_ids = np.pad(out_ids, ((0, 0), (0, k - width)), constant_values=-1)
        out_d2 = np.pad(out_d2, ((0, 0), (0, k - width)), constant_values=np.inf)
    return np.where(np.isfinite(out_d2), out_ids, -1), out_d2
