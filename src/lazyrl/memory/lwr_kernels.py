"""Compiled locally weighted regression: the smoother's coefficients and Q̂ at one ψ (paper
§2; docs/design.md §3.3, §3.5).

LWR fits ``Q ≈ b₀ + bᵀ(z − z_q)`` to a query's neighbours with their kernel weights and
predicts ``b₀ = Σ_i g_i Q_i``, with

.. math:: g = W X (X^T W X + λ D)^{-1} e_1, \\quad X_i = [1, z_i − z_q], \\quad
          D = \\mathrm{diag}(0, 1, …, 1), \\quad λ = λ_{rel} \\sum_i w_i τ^2,

falling back to kernel regression's ``g_i = w_i / Σ_j w_j`` where fewer neighbours than the
``D + 1`` columns have a positive weight or the system is singular. This is
:func:`lazyrl.memory.smoothers.lwr_coefficients` for one query, without numpy's per-call
overhead (an LWR greedy search evaluated about thirty such systems through a dozen numpy
calls each). The normal equations are solved by Gaussian elimination with partial pivoting
(LAPACK's ``gesv`` does the same in another order), so the coefficients equal the numpy
path's to rounding; the tests hold them to 1e-12.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from lazyrl.memory.forest_query import knn_into, sort_by_id
from lazyrl.types import FloatArray

__all__ = ["KERNEL_CODES", "kernel_weight", "lwr_coefficients_into", "lwr_predict"]

KERNEL_CODES = {"gaussian": 0, "exponential": 1, "epanechnikov": 2}
"""The kernels of :mod:`lazyrl.memory.kernels` by code."""


@numba.njit(cache=True, nogil=True)
def kernel_weight(d2: float, code: int, tau: float) -> float:
    """The kernel ``code`` (:data:`KERNEL_CODES`) of the squared distance ``d2``, with the
    arithmetic of :mod:`lazyrl.memory.kernels`' ``*_sq`` functions."""
    if code == 0:
        return math.exp(d2 * (-1.0 / (tau * tau)))
    if code == 1:
        return math.exp(math.sqrt(d2) * (-1.0 / tau))
    x2 = d2 * (1.0 / (tau * tau))
    return 0.75 * (1.0 - x2) if x2 < 1.0 else 0.0


@numba.njit(cache=True, nogil=True)
def _solve_e1(a: FloatArray, c: FloatArray) -> bool:
    """``a c = e₁`` by Gaussian elimination with partial pivoting (``a`` is overwritten);
    False for an exactly zero pivot (a singular system, as LAPACK reports it)."""
    p = a.shape[0]
    for j in range(p):
        c[j] = 1.0 if j == 0 else 0.0
    for col in range(p):
        piv = col
        for r in range(col + 1, p):
            if abs(a[r, col]) > abs(a[piv, col]):
                piv = r
        if a[piv, col] == 0.0:
            return False
        if piv != col:
            for j in range(p):
                a[col, j], a[piv, j] = a[piv, j], a[col, j]
            c[col], c[piv] = c[piv], c[col]
        for r in range(col + 1, p):
            f = a[r, col] / a[col, col]
            for j in range(col, p):
                a[r, j] -= f * a[col, j]
            c[r] -= f * c[col]
    for col in range(p - 1, -1, -1):
        acc = c[col]
        for j in range(col + 1, p):
            acc -= a[col, j] * c[j]
        c[col] = acc / a[col, col]
    return True


@numba.njit(cache=True, nogil=True)
def lwr_coefficients_into(points: FloatArray, ids: np.ndarray, d2: FloatArray, count: int,
                          z: FloatArray, code: int, tau: float, ridge: float,
                          g: FloatArray) -> None:
    """LWR coefficients of the query ``z (D,)`` over its ``count`` neighbours ``ids``
    (squared distances ``d2``; ``points`` by id) into ``g[:count]`` (module docstring)."""
    dim = z.size
    p = dim + 1
    total = 0.0
    positive = 0
    for a in range(count):
        g[a] = kernel_weight(d2[a], code, tau)
        total += g[a]
        if g[a] > 0.0:
            positive += 1
    if positive >= p:
        mat = np.zeros((p, p))
        x = np.empty(p)
        x[0] = 1.0
        for a in range(count):
            w = g[a]
            if w > 0.0:
                for j in range(dim):
                    x[j + 1] = points[ids[a], j] - z[j]
                for i in range(p):
                    for j in range(p):
                        mat[i, j] += x[i] * w * x[j]
        lam = ridge * total * (tau * tau)
        for j in range(1, p):
            mat[j, j] += lam
        c = np.empty(p)
        ok = _solve_e1(mat, c)
        for j in range(p):
            ok = ok and math.isfinite(c[j])
        if ok:
            for a in range(count):
                w = g[a]
                if w > 0.0:
                    acc = c[0]
                    for j in range(dim):
                        acc += (points[ids[a], j] - z[j]) * c[j + 1]
                    g[a] = w * acc
            return
    if total > 0.0:  # kernel regression where the local fit is not determined
        for a in range(count):
            g[a] = g[a] / total


@numba.njit(cache=True, nogil=True)
def lwr_predict(fa: tuple, points: FloatArray, values: FloatArray, z: FloatArray, k: int,
                r2: float, code: int, tau: float, ridge: float, q0: float, ids: np.ndarray,
                d2: np.ndarray, g: np.ndarray) -> tuple[float, int]:
    """LWR's Q̂ at the scaled ψ ``z`` over its k nearest within ``r2`` and their count;
    ``ids, d2, g[:count]`` hold the neighbours in id order and their coefficients."""
    count = knn_into(fa, z, k, r2, ids, d2)
    if count == 0:
        return q0, 0
    sort_by_id(ids, d2, count)  # id order, as the memory's neighbour sets keep them
    lwr_coefficients_into(points, ids, d2, count, z, code, tau, ridge, g)
    acc = 0.0
    for a in range(count):
        acc += g[a] * (values[ids[a]] - q0)
    return acc + q0, count
