"""Squared distances and the brute-force k-nearest reference (pure numpy).

:func:`sq_distances` is the one formula of every query path of the instance memory (its
index, candidate sets and caches), so that equal inputs give bit-equal distances and every
path orders neighbours the same way (ties broken by the smaller id, :func:`select_sorted`).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from lazyrl.types import FloatArray

IntArray = NDArray[np.int64]


def sq_distances(points: FloatArray, q: FloatArray) -> FloatArray:
    """Squared Euclidean distances ``Σ_j (points[..., j] − q[..., j])²`` (broadcasting).

    The one formula every query path uses, so that equal inputs give bit-equal distances:
    the squared differences are summed coordinate by coordinate, left to right (faster here
    than a reduction over a short last axis, and the order is fixed).
    """
    x = np.subtract(points, q)
    x *= x
    if x.shape[-1] == 1:
        return x[..., 0].copy()
    acc = np.add(x[..., 0], x[..., 1])
    for j in range(2, x.shape[-1]):
        acc += x[..., j]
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


def select_sorted(ids: IntArray, d2: FloatArray, k: int) -> tuple[IntArray, FloatArray]:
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
