"""Exact incremental nearest-neighbour index over scaled points (docs/design.md §3.7).

:class:`NeighbourIndex` is the compiled kd-tree forest of :mod:`lazyrl.memory.forest`
(static numba trees merged like a counter's digits, a small brute-force buffer, one compiled
call per query) with the queries the memory's older paths ask for on top: the candidate
rows with a completeness bound, a ball that may hold a few points past its radius, and
padded radius queries.

Exactness. Distances are :func:`sq_distances`' sums bit for bit, results are sorted by
(distance, id) with ties to the smaller id, so every answer equals a brute-force search
(:func:`brute_force_knn`) across any sequence of inserts, replacements, removals, merges and
rebuilds (tested with hypothesis).

Saving. Only the points and the live mask are state; the trees are derived from them and
are built again when an index is loaded (:meth:`NeighbourIndex.__setstate__`), so a
checkpoint never hands the compiled queries an array they would index blindly.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from lazyrl.memory.distances import IntArray, brute_force_knn, sq_distances
from lazyrl.memory.forest import Forest
from lazyrl.types import FloatArray

__all__ = ["IntArray", "LegacyTreeSet", "NeighbourIndex", "brute_force_knn", "sq_distances"]
_REL = 1e-9  # a ball's slack past its radius (callers square a square root)
_SETTINGS = ("dim", "leafsize", "buffer_factor", "min_buffer", "growth", "merge_below")


class LegacyTreeSet:
    """What a checkpoint of lazyrl ≤ 0.2 held as its index's scipy trees: read and dropped
    (the trees are rebuilt from the points, :meth:`NeighbourIndex.__setstate__`)."""

    def __setstate__(self, state: dict[str, Any]) -> None:
        del state  # nothing of it is kept


class NeighbourIndex(Forest):
    """Exact k-nearest and radius queries with single inserts between queries.

    Parameters
    ----------
    dim : int
        Dimension of the points.
    buffer_factor, min_buffer, leafsize, growth, merge_below
        As :class:`~lazyrl.memory.forest.Forest`.

    Notes
    -----
    ``docs/design.md §3.7``. Row −1 of ``_pts`` is always an unused slot (``inf``), so
    gathering ``_pts[ids]`` with −1 padding gives ``inf`` distances.
    """

    def __init__(self, dim: int, *, buffer_factor: float = 2.0, min_buffer: int = 64,
                 leafsize: int = 12, growth: float = 8.0, merge_below: int = 16384) -> None:
        super().__init__(dim, 65, leafsize=leafsize, buffer_factor=buffer_factor,
                         min_buffer=min_buffer, growth=growth, merge_below=merge_below)

    def _grow(self, need: int) -> None:
        super()._grow(need + 1)  # keep the sentinel row past the last slot

    @property
    def rows(self) -> FloatArray:
        """The points by id with the ``inf`` sentinel as row −1 (a view, valid until the
        index next grows): gathering ``rows[ids]`` with −1 padding gives ``inf`` distances,
        which is how the compiled kernels and the smoothers read neighbours' points."""
        return self._pts

    @property
    def batch_threshold(self) -> int:
        """A batch larger than this becomes one tree of its own (smaller ones are buffered)."""
        return self._threshold()

    def push(self, p: FloatArray) -> int:
        """Insert one validated point ``p (dim,)`` (finite, float64; the store checks) and
        return its id: :meth:`add` without the checks an agent's step would pay for."""
        return self._add_one(p)

    # -- the memory's queries --------------------------------------------------------------

    def candidates(self, q: ArrayLike, k: int, radius: float | None = None
                   ) -> tuple[IntArray, FloatArray, FloatArray]:
        """The ``k`` nearest of each query (within ``radius``) and a completeness bound.

        Returns
        -------
        ids, d2 : (m, k) arrays
            Sorted by (d2, id), padded with (−1, inf).
        bound2 : (m,) array
            Every live point with squared distance ≤ ``bound2`` is among them.
        """
        return self._candidates(self._check_points(q, "q"), k, radius)

    def _candidates(self, qb: FloatArray, k: int, radius: float | None
                    ) -> tuple[IntArray, FloatArray, FloatArray]:
        """:meth:`candidates` for validated queries."""
        ids, d2 = self.knn(qb, k, radius)
        r2 = np.inf if radius is None else float(radius) ** 2
        full = np.isfinite(d2[:, -1])
        # a full row holds every point nearer than its k-th; one at the k-th distance with a
        # larger id may be left out, so the bound lies just below that distance
        bound2 = np.where(full, np.nextafter(d2[:, -1], -np.inf), r2)
        return ids, d2, bound2

    def ball_superset(self, q: FloatArray, r: float) -> IntArray:
        """Ids of all live points within ``r`` of one validated query ``q (dim,)``, and
        possibly a few more up to ``r · (1 + 1e-9)`` (so that ``r = √r2`` loses none at
        ``r2``); sorted by (distance, id)."""
        return self.ball(q, float(r) * (1 + _REL))[0]

    def query_knn(self, q: ArrayLike, k: int, radius: float | None = None, *,
                  squared: bool = False) -> tuple[IntArray, FloatArray]:
        """The ``k`` nearest live points of each query within ``radius`` (inclusive):
        ids ``(m, k)`` sorted by (distance, id), −1 padded; distances (squared when
        ``squared``), ``inf`` padded."""
        ids, d2 = self.knn(q, k, radius)
        return ids, (d2 if squared else np.sqrt(d2))

    def query_radius(self, q: ArrayLike, r: float, *, squared: bool = False
                     ) -> tuple[IntArray, FloatArray]:
        """All live points within ``r`` (inclusive) of each query, padded to the largest
        count: ids ``(m, c)`` sorted by (distance, id) with −1 padding, and distances."""
        qb = self._check_points(q, "q")
        rows = [self.ball(row, r) for row in qb]
        width = max((ids.size for ids, _ in rows), default=0)
        ids_out = np.full((qb.shape[0], width), -1, dtype=np.int64)
        d2_out = np.full((qb.shape[0], width), np.inf)
        for i, (ids, d2) in enumerate(rows):
            ids_out[i, : ids.size], d2_out[i, : ids.size] = ids, d2
        return ids_out, (d2_out if squared else np.sqrt(d2_out))

    # -- saving --------------------------------------------------------------------------

    def __getstate__(self) -> dict[str, Any]:
        """The settings, the points by slot and the live mask (the trees are derived)."""
        size = self._size
        return {"dim": self.dim, "leafsize": self.leafsize, "buffer_factor": self.buffer_factor,
                "min_buffer": self.min_buffer, "growth": self._trees.growth,
                "merge_below": self._trees.merge_below,
                "points": self._pts[:size].copy(), "alive": self._alive[:size].copy()}

    def __setstate__(self, state: dict[str, Any]) -> None:
        """Rebuild from :meth:`__getstate__`'s dict, or from the attributes of an index
        saved by lazyrl ≤ 0.2 (``_pts`` with a sentinel row, ``_alive``, ``_size``)."""
        if "_pts" in state:  # the scipy-tree layout of earlier checkpoints
            size = int(state["_size"])
            state = {"dim": int(state["dim"]), "leafsize": 12,
                     "buffer_factor": float(state["buffer_factor"]),
                     "min_buffer": int(state["min_buffer"]), "growth": 8.0,
                     "merge_below": 16384, "points": np.asarray(state["_pts"])[:size],
                     "alive": np.asarray(state["_alive"])[:size]}
        _check_state(state)
        points, alive = state["points"], state["alive"]
        self.__init__(  # type: ignore[misc]
            state["dim"], buffer_factor=state["buffer_factor"], min_buffer=state["min_buffer"],
            leafsize=state["leafsize"], growth=state["growth"], merge_below=state["merge_below"])
        size = points.shape[0]
        self._grow(size)
        self._pts[:size] = np.where(alive[:, None], points, np.inf)
        self._alive[:size] = alive
        self._size, self._n_alive = size, int(alive.sum())
        self.rebuild()


def _check_state(state: dict[str, Any]) -> None:
    """A saved index's settings and arrays are what :meth:`NeighbourIndex.__setstate__`
    can rebuild from; ``ValueError`` naming the first problem."""
    keys = {*_SETTINGS, "points", "alive"}
    if set(state) != keys:
        raise ValueError(f"index state must hold {sorted(keys)}; it lacks "
                         f"{sorted(keys - set(state))} and has {sorted(set(state) - keys)}")
    points, alive = state["points"], state["alive"]
    dim = state["dim"]
    if not (isinstance(points, np.ndarray) and points.dtype == np.float64
            and points.ndim == 2 and isinstance(dim, int) and points.shape[1] == dim >= 1):
        raise ValueError("index points must be a float64 (n, dim) array")
    if not (isinstance(alive, np.ndarray) and alive.dtype == np.bool_
            and alive.shape == (points.shape[0],)):
        raise ValueError("index live mask must be a bool array with one entry per slot")
    if not np.isfinite(points[alive]).all():
        raise ValueError("index live points must be finite")
    Forest(dim, 1, leafsize=state["leafsize"], buffer_factor=state["buffer_factor"],
           min_buffer=state["min_buffer"], growth=state["growth"],
           merge_below=state["merge_below"])  # its own checks of the settings
