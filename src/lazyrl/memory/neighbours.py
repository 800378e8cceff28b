"""The memory's neighbour sets: one compiled k-nearest query of the ψ index per single ψ,
and the dense exact smoother for batches.

A single ψ's set (:class:`Neighbours`) is what predictions, smoother coefficients and TD
updates at one pair use; its coefficients are computed over the neighbours in id order, so
the same set gives the same numbers bit for bit whichever caller asked. The query is one
numba call (:func:`lazyrl.memory.forest_query.knn_into`, a few µs), cheaper than keeping
earlier sets exact across insertions, which this module did before the compiled index.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from lazyrl.memory.forest_query import knn_into
from lazyrl.memory.index import IntArray
from lazyrl.memory.smoothers import smoother_coefficients
from lazyrl.types import FloatArray

if TYPE_CHECKING:
    from lazyrl.memory.qfunction import InstanceQ


class Neighbours:
    """The exact neighbours of one scaled ψ ``z``: ids, squared distances and coefficients.

    ``nearest2`` is the nearest neighbour's squared distance (``inf`` with none).
    """

    __slots__ = ("all_nonzero", "d2", "g", "ids", "nearest2", "z")

    def __init__(self, z: FloatArray, ids: IntArray, d2: FloatArray, mem: InstanceQ) -> None:
        """Store the neighbours sorted by id and compute their coefficients in that order,
        so that a set gives the same numbers bit for bit whichever caller asked."""
        self.z = z
        if ids.size > 1:
            by_id = np.argsort(ids)
            ids, d2 = ids[by_id], d2[by_id]
        if mem._kr_gaussian:
            w = np.exp(d2 * mem._neg_inv_tau2)
            g = w / max(float(w.sum()), 1e-300)
        else:
            g = mem._coefficients(self.z[None, :], ids[None, :], d2[None, :])[0]
        self.ids, self.d2, self.g = ids, d2, g
        self.nearest2 = float(d2.min()) if d2.size else math.inf
        self.all_nonzero = mem._positive_weights or bool(np.all(g != 0))


def coefficients(mem: InstanceQ, zq: FloatArray, ids: IntArray, d2: FloatArray) -> FloatArray:
    """The memory's smoother coefficients ``g (m, K)`` at ``zq (m, dim)`` over neighbours
    ``ids`` with squared distances ``d2`` (``inf`` off the neighbours: weight 0)."""
    if mem.smoother == "kr" and mem.prior_weight == 0:
        if mem.kernel == "gaussian":
            w = np.exp(d2 * mem._neg_inv_tau2)
        else:
            w = mem._kfn(d2, mem.tau)
        return w / np.maximum(w.sum(axis=-1, keepdims=True), 1e-300)  # 0 rows stay 0
    return smoother_coefficients(mem.smoother, zq, mem._psi._pts[ids], d2, kernel=mem.kernel,
                                 tau=mem.tau, ridge=mem.ridge, prior_weight=mem.prior_weight)


def exact_smoother(mem: InstanceQ, z: FloatArray) -> tuple[IntArray, FloatArray, FloatArray]:
    """ψ-index k-nearest smoother at scaled points ``z (m, dim)``: ids, d2, g ``(m, k)``,
    the k nearest within the kernel radius by (d2, id) from one compiled query per row
    (−1, ``inf`` and ``g = 0`` where fewer qualify)."""
    ids, d2 = mem._psi.knn(z, mem.k, mem.radius * mem.tau)
    return ids, d2, mem._coefficients(z, ids, d2)


def neighbours_of(mem: InstanceQ, z: FloatArray) -> Neighbours:
    """The neighbour set of one scaled ψ ``z (dim,)``: the ``k`` nearest within the kernel
    radius, by one compiled query of the ψ index."""
    ids, d2 = np.empty(mem.k, dtype=np.int64), np.empty(mem.k)
    c = knn_into(mem._psi.kernel_args(), z, mem.k, mem._r2, ids, d2)
    return Neighbours(z, ids[:c], d2[:c], mem)
