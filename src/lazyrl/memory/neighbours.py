"""The memory's smoother and neighbour queries: pure functions of an instance store.

:class:`Smoother` is a memory's smoothing settings (paper §2; docs/design.md §3.2–§3.6)
with the constants derived from them once; its methods read an
:class:`~lazyrl.memory.store.InstanceStore` and change nothing:

* :meth:`Smoother.neighbours`: the set of one scaled ψ (:class:`Neighbours`), one compiled
  k-nearest query of the ψ index (:func:`lazyrl.memory.forest_query.knn_into`, a few µs);
  what predictions, smoother coefficients and TD updates at one pair use. Its coefficients
  are computed over the neighbours in id order, so the same set gives the same numbers bit
  for bit whichever caller asked;
* :meth:`Smoother.exact`: the dense exact smoother of a batch of points;
* :meth:`Smoother.coefficients`: the smoother's coefficients over given neighbours.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from lazyrl.memory.forest_query import knn_into
from lazyrl.memory.index import IntArray
from lazyrl.memory.kernels import get_kernel
from lazyrl.memory.kr_kernels import KR
from lazyrl.memory.lwr_kernels import KERNEL_CODES, lwr_coefficients_into
from lazyrl.memory.smoothers import predict_linear, smoother_coefficients
from lazyrl.memory.store import InstanceStore
from lazyrl.types import FloatArray

__all__ = ["Neighbours", "Smoother"]


class Smoother:
    """A memory's smoother: KR or LWR over the ``k`` nearest within ``radius · τ``.

    Parameters
    ----------
    config : MemoryConfig
        The memory's settings (:class:`~lazyrl.memory.config.MemoryConfig`); only the
        smoothing ones are read.

    Attributes
    ----------
    r2 : float
        The squared kernel radius ``(radius · τ)²``.
    kfn : callable
        The kernel of squared distances.
    kr_gaussian : bool
        KR with the Gaussian kernel and no prior weight: the compiled paths apply.
    lwr : tuple or None
        ``(kernel code, τ, ridge)`` for LWR without a prior weight, whose single-ψ
        coefficients and greedy search are compiled (:mod:`lazyrl.memory.lwr_kernels`);
        None otherwise.
    compiled_search : tuple or None
        The ``lwr`` argument of :func:`lazyrl.memory.kr_kernels.greedy_scalar` when the
        greedy search of a scalar action is compiled (``KR`` or :attr:`lwr`), else None.
    positive_weights : bool
        Every neighbour's KR coefficient is positive (no underflow within the radius).

    Notes
    -----
    paper §2; docs/design.md §3.2–§3.6.
    """

    def __init__(self, config: Any) -> None:
        c = config
        self.smoother, self.kernel, self.tau, self.k = c.smoother, c.kernel, c.tau, c.k
        self.radius, self.q0, self.ridge = c.radius, c.q0, c.ridge
        self.prior_weight = c.prior_weight
        self.r2 = (self.radius * self.tau) ** 2
        self.kfn = get_kernel(self.kernel, squared=True)
        self.neg_inv_tau2 = -1.0 / self.tau**2
        self.kr_gaussian = (self.smoother == "kr" and self.kernel == "gaussian"
                            and self.prior_weight == 0)
        self.lwr = ((KERNEL_CODES[self.kernel], float(self.tau), float(self.ridge))
                    if self.smoother == "lwr" and self.prior_weight == 0 else None)
        self.compiled_search = KR if self.kr_gaussian else self.lwr
        # KR coefficients of every neighbour (within the radius) are positive: no underflow
        self.positive_weights = self.smoother == "kr" and (
            (self.kernel == "gaussian" and self.radius**2 < 700)
            or (self.kernel == "exponential" and self.radius < 700))

    def coefficients(self, store: InstanceStore, zq: FloatArray, ids: IntArray,
                     d2: FloatArray) -> FloatArray:
        """The coefficients ``g (m, K)`` at ``zq (m, dim)`` over neighbours ``ids`` with
        squared distances ``d2`` (``inf`` off the neighbours: weight 0)."""
        if self.smoother == "kr" and self.prior_weight == 0:
            if self.kernel == "gaussian":
                w = np.exp(d2 * self.neg_inv_tau2)
            else:
                w = self.kfn(d2, self.tau)
            return w / np.maximum(w.sum(axis=-1, keepdims=True), 1e-300)  # 0 rows stay 0
        return smoother_coefficients(self.smoother, zq, store.psi_rows[ids], d2,
                                     kernel=self.kernel, tau=self.tau, ridge=self.ridge,
                                     prior_weight=self.prior_weight)

    def exact(self, store: InstanceStore, z: FloatArray
              ) -> tuple[IntArray, FloatArray, FloatArray]:
        """ψ-index k-nearest smoother at scaled points ``z (m, dim)``: ids, d2, g ``(m, k)``,
        the k nearest within the kernel radius by (d2, id) from one compiled query per row
        (−1, ``inf`` and ``g = 0`` where fewer qualify)."""
        ids, d2 = store.psi.knn(z, self.k, self.radius * self.tau)
        return ids, d2, self.coefficients(store, z, ids, d2)

    def exact_values(self, store: InstanceStore, z: FloatArray) -> FloatArray:
        """Q̂ at scaled points ``z (m, dim)`` by the ψ query."""
        ids, _, g = self.exact(store, z)
        return predict_linear(g, store.values[ids], self.q0)

    def neighbours(self, store: InstanceStore, z: FloatArray) -> Neighbours:
        """The neighbour set of one scaled ψ ``z (dim,)``: the ``k`` nearest within the
        kernel radius, by one compiled query of the ψ index."""
        ids, d2 = np.empty(self.k, dtype=np.int64), np.empty(self.k)
        c = knn_into(store.psi_args(), z, self.k, self.r2, ids, d2)
        return Neighbours(z, ids[:c], d2[:c], self, store)

    def value(self, store: InstanceStore, z: FloatArray) -> float:
        """Q̂ at one scaled ψ ``z (dim,)`` (what :meth:`InstanceQ.predict` returns there)."""
        ent = self.neighbours(store, z)
        return float(ent.g @ (store.values[ent.ids] - self.q0)) + self.q0


class Neighbours:
    """The exact neighbours of one scaled ψ ``z``: ids, squared distances and coefficients.

    ``nearest2`` is the nearest neighbour's squared distance (``inf`` with none);
    ``all_nonzero`` says that no coefficient is 0 (so none need be filtered out).
    """

    __slots__ = ("all_nonzero", "d2", "g", "ids", "nearest2", "z")

    def __init__(self, z: FloatArray, ids: IntArray, d2: FloatArray, sm: Smoother,
                 store: InstanceStore) -> None:
        """Store the neighbours sorted by id and compute their coefficients in that order,
        so that a set gives the same numbers bit for bit whichever caller asked."""
        self.z = z
        if ids.size > 1:
            by_id = np.argsort(ids)
            ids, d2 = ids[by_id], d2[by_id]
        if sm.kr_gaussian:
            w = np.exp(d2 * sm.neg_inv_tau2)
            g = w / max(float(w.sum()), 1e-300)
        elif sm.lwr is not None:  # one compiled solve, not a dozen numpy calls
            g = np.empty(ids.size)
            lwr_coefficients_into(store.psi_rows, ids, d2, ids.size, z, *sm.lwr, g)
        else:
            g = sm.coefficients(store, self.z[None, :], ids[None, :], d2[None, :])[0]
        self.ids, self.d2, self.g = ids, d2, g
        self.nearest2 = float(d2.min()) if d2.size else math.inf
        self.all_nonzero = sm.positive_weights or bool(np.all(g != 0))
