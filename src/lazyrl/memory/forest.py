"""Exact incremental k-nearest index as a forest of numba kd-trees (docs/design.md §3.7).

The structure of :class:`lazyrl.memory.index.NeighbourIndex`, compiled: static kd-trees
hold the bulk, recent inserts wait in a brute-force buffer which becomes a tree when it
passes ``max(min_buffer, buffer_factor · √n)`` points, and trees merge like a counter's
digits (amortised O(log² n) per insert). All trees live in one set of flat arrays
(:mod:`lazyrl.memory.forest_build` builds them), so a query is one compiled kernel over a
fixed tuple of arrays, :meth:`Forest.kernel_args`, which other numba code can call in a
loop without Python in between (:mod:`lazyrl.memory.forest_query`: :func:`knn_into`,
:func:`ball_into`; the tuple's layout is documented there).

Ids are slot numbers: :meth:`Forest.add` returns the next slot, :meth:`Forest.replace` moves
a slot's point (its old tree entry goes stale and the new point waits in the buffer), and
:meth:`Forest.remove` empties a slot for good.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from lazyrl.memory.forest_build import DEAD, ForestTrees
from lazyrl.memory.forest_query import ball_into, knn_batch, knn_into
from lazyrl.types import FloatArray

IntArray = NDArray[np.int64]

__all__ = ["Forest", "ball_into", "knn_batch", "knn_into"]


class Forest:
    """Exact k-nearest and ball queries over points addressed by slot id, compiled.

    Parameters
    ----------
    dim : int
        Dimension of the points.
    capacity : int
        Initial room for slots (grows by doubling).
    leafsize : int
        Largest number of points in a tree leaf.
    buffer_factor, min_buffer : float, int
        The buffer becomes a tree when it holds more than
        ``max(min_buffer, buffer_factor · √n)`` points; a tree with more stale entries than
        that is rebuilt from its live points.
    growth, merge_below : float, int
        The trees' merge rule (:class:`lazyrl.memory.forest_build.ForestTrees`).

    Notes
    -----
    ``docs/design.md §3.7``: the semantics of :class:`lazyrl.memory.index.NeighbourIndex`
    (slot ids, inclusive radius, (d2, id) order, (−1, inf) padding, bit-equal distances),
    with the trees and the queries compiled (module docstring).
    """

    def __init__(self, dim: int, capacity: int = 1024, *, leafsize: int = 12,
                 buffer_factor: float = 2.0, min_buffer: int = 64, growth: float = 8.0,
                 merge_below: int = 16384) -> None:
        if int(dim) < 1 or int(capacity) < 1 or int(leafsize) < 1 or int(min_buffer) < 1:
            raise ValueError("dim, capacity, leafsize and min_buffer must be >= 1, got "
                             f"{dim!r}, {capacity!r}, {leafsize!r}, {min_buffer!r}")
        if not float(buffer_factor) > 0 or not float(growth) >= 1 or int(merge_below) < 0:
            raise ValueError(f"need buffer_factor > 0, growth >= 1 and merge_below >= 0, got "
                             f"{buffer_factor!r}, {growth!r}, {merge_below!r}")
        self.dim, self.leafsize = int(dim), int(leafsize)
        self.buffer_factor, self.min_buffer = float(buffer_factor), int(min_buffer)
        self._trees = ForestTrees(self.dim, self.leafsize, growth, merge_below)
        cap = int(capacity)
        self._pts = np.full((cap, self.dim), np.inf)  # removed slots hold inf rows
        self._alive = np.zeros(cap, dtype=bool)
        self._trees.grow_ids(cap)
        self._buf_pts = np.zeros((self.min_buffer + 1, self.dim))
        self._buf_ids = np.zeros(self.min_buffer + 1, dtype=np.int64)
        self._size = self._n_alive = self._nb = 0
        self._limit = self.min_buffer  # the buffer threshold, refreshed on each flush
        self._fa: tuple[Any, ...] | None = None

    # -- views -------------------------------------------------------------------------------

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
        """Number of tree rows (a compacted-away middle tree stays as an empty row)."""
        return self._trees.n_trees

    @property
    def n_rebuilds(self) -> int:
        """Trees built so far (flushes, merges, compactions, full rebuilds)."""
        return self._trees.n_builds

    def kernel_args(self) -> tuple[Any, ...]:
        """The tuple of arrays :func:`knn_into` and :func:`ball_into` take (module
        docstring): views of the forest's arrays, valid until the forest next changes."""
        if self._fa is None:
            self._fa = (*self._trees.views(), self._buf_pts[: self._nb],
                        self._buf_ids[: self._nb], (0,) * self.dim)
        return self._fa

    # -- storage -----------------------------------------------------------------------------

    def _grow(self, need: int) -> None:
        cap = self._pts.shape[0]
        if need <= cap:
            return
        new_cap = max(need, 2 * cap)
        # np.empty, not np.full: the fresh pages of a large array cost no memory until
        # written, and only the sentinel row −1 is ever read past the live slots (filling a
        # 1M-point memory's doubled arrays with inf wrote 112 MB on its next insertion)
        pts = np.empty((new_cap, self.dim))
        pts[: self._size] = self._pts[: self._size]
        pts[-1] = np.inf
        alive = np.zeros(new_cap, dtype=bool)
        alive[: self._size] = self._alive[: self._size]
        self._pts, self._alive = pts, alive
        self._trees.grow_ids(new_cap)

    def _buffer_push(self, ids: IntArray) -> None:
        need = self._nb + ids.size
        if need > self._buf_ids.size:
            size = max(need, 2 * self._buf_ids.size)
            grown_ids = np.zeros(size, dtype=np.int64)
            grown_ids[: self._nb] = self._buf_ids[: self._nb]
            grown_pts = np.zeros((size, self.dim))
            grown_pts[: self._nb] = self._buf_pts[: self._nb]
            self._buf_ids, self._buf_pts = grown_ids, grown_pts
        self._buf_ids[self._nb : need] = ids
        self._buf_pts[self._nb : need] = self._pts[ids]
        self._trees.home[ids] = -2 - np.arange(self._nb, need)  # buffer positions
        self._nb = need

    def _buffer_drop(self, i: int) -> None:
        home = self._trees.home
        pos, last = -2 - int(home[i]), self._nb - 1
        moved = int(self._buf_ids[last])  # the last buffered point fills the hole
        self._buf_ids[pos] = moved
        self._buf_pts[pos] = self._buf_pts[last]
        home[moved] = -2 - pos
        home[i] = -1
        self._nb = last

    def _threshold(self) -> int:
        return max(self.min_buffer, int(self.buffer_factor * math.sqrt(max(self._n_alive, 1))))

    def _flush(self) -> None:
        """Turn the buffer into a tree (merging trees by the counter rule)."""
        ids = self._buf_ids[: self._nb].copy()
        self._nb = 0
        self._trees.push(ids, self._pts)
        self._limit = self._threshold()

    def _after_detach(self, t: int) -> None:
        if t >= 0 and self._trees.trees[t, DEAD] > self._threshold():
            self._trees.compact(t, self._pts)

    def rebuild(self) -> None:
        """Rebuild one tree over all live points and empty the buffer."""
        self._fa = None
        live = np.flatnonzero(self._alive[: self._size]).astype(np.int64)
        self._nb = 0
        self._trees.reset(live, self._pts)
        self._limit = self._threshold()

    # -- changes -----------------------------------------------------------------------------

    def _check_points(self, points: ArrayLike, name: str) -> FloatArray:
        p = np.asarray(points, dtype=np.float64)
        if p.ndim == 1:
            p = p[None, :]
        if p.ndim != 2 or p.shape[1] != self.dim:
            raise ValueError(f"{name} must have {self.dim} columns, got shape {p.shape}")
        if not np.isfinite(p).all():
            raise ValueError(f"{name} must be finite")
        return np.ascontiguousarray(p)

    def _check_id(self, i: int) -> int:
        j = int(i)
        if not (0 <= j < self._size and self._alive[j]):
            raise ValueError(f"no live point with id {i!r}")
        return j

    def add(self, point: ArrayLike) -> int:
        """Insert one point ``(dim,)``; return its id (the next slot)."""
        p = self._check_points(point, "point")
        if p.shape[0] != 1:
            raise ValueError(f"add takes one point, got {p.shape[0]}; use add_batch")
        return self._add_one(p[0])

    def _add_one(self, p: FloatArray) -> int:
        """:meth:`add` for a validated point, without the batch's array work (an agent
        inserts one point per step)."""
        self._fa = None
        i, nb = self._size, self._nb
        self._grow(i + 1)
        if nb == self._buf_ids.size:
            self._pts[i] = p
            self._size, self._n_alive = i + 1, self._n_alive + 1
            self._alive[i] = True
            self._buffer_push(np.array([i], dtype=np.int64))
        else:
            self._pts[i] = self._buf_pts[nb] = p
            self._size, self._n_alive = i + 1, self._n_alive + 1
            self._alive[i] = True
            self._buf_ids[nb] = i
            self._trees.home[i] = -2 - nb
            self._nb = nb + 1
        if self._nb > self._limit:
            self._flush()
        return i

    def add_batch(self, points: ArrayLike) -> IntArray:
        """Insert ``(n, dim)`` points; return their ids. A large batch becomes one tree."""
        p = self._check_points(points, "points")
        self._fa = None
        start, m = self._size, p.shape[0]
        ids = np.arange(start, start + m, dtype=np.int64)
        self._grow(start + m)
        self._pts[start : start + m] = p
        self._alive[start : start + m] = True
        self._size += m
        self._n_alive += m
        if m > self._threshold():  # straight into a tree
            self._trees.push(ids, self._pts)
            self._limit = self._threshold()
        else:
            self._buffer_push(ids)
            if self._nb > self._limit:
                self._flush()
        return ids

    def replace(self, i: int, point: ArrayLike) -> None:
        """Move the live point ``i`` to ``point (dim,)`` (its id stays)."""
        i = self._check_id(i)
        p = self._check_points(point, "point")
        if p.shape[0] != 1:
            raise ValueError(f"replace takes one point, got {p.shape[0]}")
        self._fa = None
        self._pts[i] = p[0]
        home = int(self._trees.home[i])
        if home <= -2:  # buffered: move it there
            self._buf_pts[-2 - home] = p[0]
            return
        t = self._trees.detach(i)
        self._buffer_push(np.array([i], dtype=np.int64))
        self._after_detach(t)
        if self._nb > self._limit:
            self._flush()

    def remove(self, i: int) -> None:
        """Remove the live point ``i``; its slot stays empty for good."""
        i = self._check_id(i)
        self._fa = None
        t = -1
        if self._trees.home[i] <= -2:
            self._buffer_drop(i)
        else:
            t = self._trees.detach(i)
        self._alive[i] = False
        self._pts[i] = np.inf
        self._n_alive -= 1
        self._after_detach(t)

    # -- queries -----------------------------------------------------------------------------

    def knn(self, q: ArrayLike, k: int, radius: float | None = None
            ) -> tuple[IntArray, FloatArray]:
        """The ``k`` nearest live points of each query within ``radius`` (inclusive).

        Parameters
        ----------
        q : (m, dim) or (dim,) array
        k : int, >= 1
        radius : float, optional
            Only points with ``d2 <= radius * radius`` count.

        Returns
        -------
        ids : (m, k) int array
            Sorted by (squared distance, id); −1 where fewer than ``k`` points qualify.
        d2 : (m, k) array
            Squared distances (:func:`lazyrl.memory.distances.sq_distances`, bit-equal);
            ``inf`` for padding.
        """
        if int(k) < 1:
            raise ValueError(f"k must be >= 1, got {k!r}")
        qb = self._check_points(q, "q")
        r2 = np.inf if radius is None else float(radius) * float(radius)
        out_ids = np.empty((qb.shape[0], int(k)), dtype=np.int64)
        out_d2 = np.empty((qb.shape[0], int(k)))
        knn_batch(self.kernel_args(), qb, int(k), r2, out_ids, out_d2)
        return out_ids, out_d2

    def ball(self, q: ArrayLike, r: float) -> tuple[IntArray, FloatArray]:
        """All live points with ``d2 <= r * r`` from one query ``q (dim,)``.

        Returns ids and squared distances sorted by (squared distance, id).
        """
        qb = self._check_points(q, "q")
        if qb.shape[0] != 1:
            raise ValueError(f"ball takes one query, got {qb.shape[0]}")
        r2, fa = float(r) * float(r), self.kernel_args()
        size = min(self._n_alive, 64)
        while True:
            ids = np.empty(size, dtype=np.int64)
            d2 = np.empty(size)
            c = int(ball_into(fa, qb[0], r2, ids, d2))
            if c <= size:
                break
            size = c  # the first pass counted them all
        order = np.lexsort((ids[:c], d2[:c]))
        return ids[:c][order], d2[:c][order]

    # -- state -------------------------------------------------------------------------------

    _ARRAYS = ("tree_points", "tree_ids", "node_lo", "node_hi", "node_int", "trees")

    def state_dict(self) -> dict[str, Any]:
        """Everything the forest holds, as copies of numpy arrays, ints and floats.

        The trees are saved as built (not rebuilt on load), so a forest from
        :meth:`from_state_dict` answers and changes exactly as this one would.
        """
        nb, size = self._nb, self._size
        state: dict[str, Any] = {
            "dim": self.dim, "leafsize": self.leafsize, "buffer_factor": self.buffer_factor,
            "min_buffer": self.min_buffer, "growth": self._trees.growth,
            "merge_below": self._trees.merge_below, "size": size, "n_alive": self._n_alive,
            "limit": self._limit, "n_builds": self._trees.n_builds,
            "points": self._pts[:size].copy(), "alive": self._alive[:size].copy(),
            "home": self._trees.home[:size].copy(), "buf_points": self._buf_pts[:nb].copy(),
            "buf_ids": self._buf_ids[:nb].copy(),
        }
        for name, view in zip(self._ARRAYS, self._trees.views(), strict=True):
            state[name] = view.copy()
        return state

    @classmethod
    def from_state_dict(cls, state: dict[str, Any]) -> Forest:
        """The forest :meth:`state_dict` saved."""
        size = int(state["size"])
        f = cls(int(state["dim"]), max(size, 1), leafsize=int(state["leafsize"]),
                buffer_factor=float(state["buffer_factor"]),
                min_buffer=int(state["min_buffer"]), growth=float(state["growth"]),
                merge_below=int(state["merge_below"]))
        f._pts[:size] = np.asarray(state["points"], dtype=np.float64)
        f._alive[:size] = np.asarray(state["alive"], dtype=bool)
        f._trees.home[:size] = np.asarray(state["home"], dtype=np.int64)
        f._size, f._n_alive, f._limit = size, int(state["n_alive"]), int(state["limit"])
        f._nb = 0
        f._buffer_push(np.asarray(state["buf_ids"], dtype=np.int64))  # also sets home
        f._buf_pts[: f._nb] = np.asarray(state["buf_points"], dtype=np.float64)
        trees = f._trees
        for name in cls._ARRAYS:
            a = np.array(state[name], dtype=getattr(trees, name).dtype, copy=True)
            setattr(trees, name, a if a.shape[0] else getattr(trees, name))
        trees.n_trees, trees.n_builds = len(state["trees"]), int(state["n_builds"])
        return f
