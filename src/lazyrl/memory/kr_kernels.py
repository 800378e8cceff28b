"""Compiled kernel-regression kernels: Q̂ at one ψ, the greedy scalar-action search, the TD
update and the paper's cheap action â (paper §2; docs/design.md §3.1–§3.2, §3.9, §3.14,
§3.16).

Each kernel does a whole query in one call, with no Python in its loops, so the cost of a
real SARSA step is arithmetic, not interpreter overhead (a greedy search of 32 evaluated
actions was about 300 Python-level calls). Neighbours come from the compiled index
(:func:`lazyrl.memory.forest_query.knn_into` over ``Forest.kernel_args()``, ``fa``).

Semantics, equal to :class:`~lazyrl.memory.InstanceQ`'s (tested to 1e-12 against it and
against looped numpy oracles): the k nearest live instances within ``r2`` (inclusive) by
(squared distance, id); squared distances summed over the coordinates left to right; KR
with the Gaussian ``w_i = exp(−d_i²/τ²)``, ``g_i = w_i / max(Σ_j w_j, 1e-300)`` over the
neighbours in id order, ``Q̂ = Σ_i g_i (Q_i − Q₀) + Q₀`` (Q₀ alone with no neighbour).
"""

from __future__ import annotations

import math

import numba
import numpy as np

from lazyrl.memory.forest_query import knn_into, sort_by_id
from lazyrl.memory.lwr_kernels import lwr_predict
from lazyrl.types import FloatArray

__all__ = ["KR", "cheap_actions", "greedy_scalar", "kr_predict", "kr_td_update"]

KR = (-1, 0.0, 0.0)
"""``greedy_scalar``'s ``lwr`` argument for kernel regression (the Gaussian kernel)."""

# Every kernel: cache=True (compiled once per machine), nogil; fastmath stays off, so the
# results are the oracles' to the last bits that summation order allows.


@numba.njit(cache=True, nogil=True)
def _kr_coefficients(d2: np.ndarray, count: int, neg_inv_tau2: float, g: np.ndarray) -> None:
    total = 0.0
    for a in range(count):
        g[a] = math.exp(d2[a] * neg_inv_tau2)
        total += g[a]
    total = max(total, 1e-300)
    for a in range(count):
        g[a] = g[a] / total


@numba.njit(cache=True, nogil=True)
def kr_predict(fa: tuple, values: FloatArray, z: FloatArray, k: int, r2: float,
               neg_inv_tau2: float, q0: float, ids: np.ndarray, d2: np.ndarray,
               g: np.ndarray) -> tuple[float, int]:
    """Q̂ at the scaled ψ ``z`` (``fa``: the ψ index's kernel arguments) and the neighbour
    count; ``ids, d2, g[:count]`` hold the neighbours in id order and their coefficients."""
    count = knn_into(fa, z, k, r2, ids, d2)
    if count == 0:
        return q0, 0
    sort_by_id(ids, d2, count)
    _kr_coefficients(d2, count, neg_inv_tau2, g)
    acc = 0.0
    for a in range(count):
        acc += g[a] * (values[ids[a]] - q0)
    return acc + q0, count


@numba.njit(cache=True, nogil=True)
def _q_at(fa: tuple, points: FloatArray, values: FloatArray, z: FloatArray, u: float, k: int,
          r2: float, neg_inv_tau2: float, q0: float, ids: np.ndarray, d2: np.ndarray,
          g: np.ndarray, lwr: tuple) -> float:
    """Q̂ at ``z`` with its action set to ``u``: KR with the Gaussian kernel, or LWR when
    ``lwr = (kernel code, τ, ridge)`` has a code ≥ 0 (:mod:`lazyrl.memory.lwr_kernels`)."""
    z[z.size - 1] = u
    if lwr[0] < 0:
        return kr_predict(fa, values, z, k, r2, neg_inv_tau2, q0, ids, d2, g)[0]
    return lwr_predict(fa, points, values, z, k, r2, lwr[0], lwr[1], lwr[2], q0, ids, d2,
                       g)[0]


@numba.njit(cache=True, nogil=True)
def greedy_scalar(fa: tuple, fa_state: tuple, points: FloatArray, values: FloatArray,
                  zs: FloatArray, grid_u: FloatArray, extra_u: FloatArray, n_extra: int,
                  steps: int, k: int, r2: float, neg_inv_tau2: float,
                  q0: float, lwr: tuple = KR) -> tuple[float, float]:
    """``argmax_u Q̂(zs, u)`` over a scalar action in unit-box units: the best of the grid,
    the actions of the ``n_extra`` nearest states within ``r2`` (clipped onto [0, 1]) and
    ``extra_u`` (NaN entries skipped), first maximum winning, then ``steps`` probe steps
    ``u ± h`` from ``h = 0.5/(len(grid_u) − 1)``, kept when better, else h halved
    (docs/design.md §3.14). ``fa``, ``fa_state``: the ψ and state indexes' kernel
    arguments; ``points``: the ψ points by id; ``lwr``: :data:`KR` for kernel regression
    with the Gaussian kernel, or ``(kernel code, τ, ridge)`` for LWR. Returns (u, Q̂)."""
    obs_dim = zs.size
    z = np.empty(obs_dim + 1)
    z[:obs_dim] = zs
    m = max(k, n_extra, 1)
    ids, d2, g = np.empty(m, np.int64), np.empty(m), np.empty(m)
    best_u, best_v = 0.0, -np.inf
    for u in grid_u:
        v = _q_at(fa, points, values, z, u, k, r2, neg_inv_tau2, q0, ids, d2, g, lwr)
        if v > best_v:
            best_u, best_v = u, v
    near = knn_into(fa_state, zs, n_extra, r2, ids, d2) if n_extra > 0 else 0
    acts = np.empty(near + extra_u.size)
    for a in range(near):
        acts[a] = min(max(points[ids[a], obs_dim], 0.0), 1.0)
    for a in range(extra_u.size):
        acts[near + a] = extra_u[a]
    for u in acts:
        if u == u:  # NaN padding is skipped
            v = _q_at(fa, points, values, z, u, k, r2, neg_inv_tau2, q0, ids, d2, g, lwr)
            if v > best_v:
                best_u, best_v = u, v
    h = 0.5 / max(grid_u.size - 1, 1)
    for _ in range(steps):
        up, um = min(max(best_u + h, 0.0), 1.0), min(max(best_u - h, 0.0), 1.0)
        vp = _q_at(fa, points, values, z, up, k, r2, neg_inv_tau2, q0, ids, d2, g, lwr)
        vm = _q_at(fa, points, values, z, um, k, r2, neg_inv_tau2, q0, ids, d2, g, lwr)
        ub, vb = (up, vp) if vp >= vm else (um, vm)
        if vb > best_v:
            best_u, best_v = ub, vb
        else:
            h *= 0.5
    return best_u, best_v


@numba.njit(cache=True, nogil=True)
def kr_td_update(fa: tuple, values: FloatArray, z: FloatArray, target: float,
                 alpha: float, k: int, r2: float,
                 neg_inv_tau2: float, q0: float, ids: np.ndarray, d2: np.ndarray,
                 g: np.ndarray, dq: np.ndarray) -> tuple[float, int, float]:
    """The TD update at the scaled ψ ``z`` (docs/design.md §3.9): ``δ = target − Q̂(z)``,
    ``values[i] += α δ g_i`` for every neighbour. Returns (Q̂ before, neighbour count,
    nearest neighbour's d²; inf with none); ``ids, g, dq[:count]`` hold what changed."""
    pred, count = kr_predict(fa, values, z, k, r2, neg_inv_tau2, q0, ids, d2, g)
    step = alpha * (target - pred)
    nearest2 = np.inf
    for a in range(count):
        dq[a] = step * g[a]
        values[ids[a]] = values[ids[a]] + dq[a]
        nearest2 = min(nearest2, d2[a])
    return pred, count, nearest2


@numba.njit(cache=True, nogil=True)
def cheap_actions(fa_state: tuple, points: FloatArray, values: FloatArray, zs: FloatArray,
                  k: int, r2: float, neg_inv_tau2: float, out_u: FloatArray) -> np.ndarray:
    """The paper's neighbour-weighted action â at each scaled state of ``zs (n, obs_dim)``
    (docs/design.md §3.16), Gaussian kernel: over the ``k`` nearest states within ``r2``,
    ``â = Σ w_i g_i a_i / Σ w_i g_i`` with ``w_i = exp(−d_i²/τ²)`` and
    ``g_i = exp((Q_i − max Q)/T)``, T the values' standard deviation (1 if 0). Writes the
    scaled actions into ``out_u (n, act_dim)``; returns which rows had a neighbour."""
    n, obs_dim = zs.shape
    act_dim = out_u.shape[1]
    ids, d2 = np.empty(k, np.int64), np.empty(k)
    found = np.zeros(n, np.bool_)
    for r in range(n):
        c = knn_into(fa_state, zs[r], k, r2, ids, d2)
        if c == 0:
            continue
        qmax, mean = -np.inf, 0.0
        for a in range(c):
            v = values[ids[a]]
            qmax = max(qmax, v)
            mean += v
        mean /= c
        var = 0.0
        for a in range(c):
            x = values[ids[a]] - mean
            var += x * x
        std = math.sqrt(var / c)
        temp = std if std > 0 else 1.0
        den = 0.0
        for j in range(act_dim):
            out_u[r, j] = 0.0
        for a in range(c):
            wg = math.exp(d2[a] * neg_inv_tau2) * math.exp((values[ids[a]] - qmax) / temp)
            den += wg
            for j in range(act_dim):
                out_u[r, j] += wg * points[ids[a], obs_dim + j]
        if den > 0:
            found[r] = True
            for j in range(act_dim):
                out_u[r, j] /= den
    return found
