"""A round of simulated backups in one compiled call: next actions, Bellman targets and the
batch's TD updates (paper §3–§4; docs/design.md §3.11, §3.16, §6).

A planning round backs up ``b`` model outcomes at once: ``â′`` at each predicted next state
(the paper's neighbour-weighted action, or the best of it and a small action grid by Q̂),
``y = r̂ + γ (1 − p̂) Q̂(ŝ′, â′)``, and the simultaneous TD update of every row's neighbours
(all TD errors from the memory as it was before the round; the rows' changes combined by
the memory's ``batch_update``). In numpy that is a dozen calls (the state query, the ψ
queries, the smoother coefficients, ``unique``, ``bincount``, ``add.at``) whose overhead is
most of a 10-backup round; here it is one call, with the arithmetic of
:func:`lazyrl.planning.backup.model_backup` over the Gaussian kernel's KR, and the tests
hold it to 1e-12 of that numpy path. The insertions that follow stay in Python
(:func:`lazyrl.memory.learning.insert_rows`): they change the index.

Semantics the kernel shares with the numpy path: the k nearest live instances within the
kernel radius by (squared distance, id); ``g_i = w_i / max(Σ_j w_j, 1e-300)`` with
``w_i = exp(−d_i²/τ²)``; ``Q̂ = Σ_i g_i (Q_i − Q₀) + Q₀``; a row's changed neighbours are
those with ``g_i ≠ 0``; ``"sum"`` adds every row's ``α δ_r g_ri`` in row order,
``"mean"`` and ``"averager"`` divide an instance's summed change by ``max(1, Σ_r |g_ri|)``
(``"averager"`` with the changes ``α g_ri (y_r − Q_i)``).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numba
import numpy as np
from numpy.typing import ArrayLike

from lazyrl.memory.forest_query import knn_into
from lazyrl.memory.kr_kernels import _kr_coefficients, cheap_actions
from lazyrl.memory.learning import BatchUpdateResult, insert_rows
from lazyrl.memory.persistence import check_rows
from lazyrl.types import FloatArray

if TYPE_CHECKING:
    from lazyrl.memory.qfunction import InstanceQ

__all__ = ["MODES", "NEXT_RULES", "backup_round", "fusable", "kr_backup_round"]

NEXT_RULES = {"cheap": 0, "best-of": 1, "given-actions": 2, "given-values": 3}
"""How the kernel gets ``Q̂(ŝ′, â′)``: â alone, the best of â and ``grid``, at the actions
passed in, or the values passed in."""
MODES = {"sum": 0, "mean": 1, "averager": 2}
"""The memory's ``batch_update`` rules by code."""


@numba.njit(cache=True, nogil=True)
def _kr_value(fa: tuple, values: FloatArray, z: FloatArray, k: int, r2: float,
              neg_inv_tau2: float, q0: float, ids: np.ndarray, d2: np.ndarray,
              g: np.ndarray) -> float:
    """Q̂ at the scaled ψ ``z``; ``ids, d2, g[:k]`` hold its neighbours in (d², id) order and
    their coefficients, padded with (−1, inf, 0)."""
    count = knn_into(fa, z, k, r2, ids, d2)
    _kr_coefficients(d2, count, neg_inv_tau2, g)  # kr_predict's, without its sort by id
    acc = 0.0
    for a in range(count):
        acc += g[a] * (values[ids[a]] - q0)
    for a in range(count, k):
        g[a] = 0.0
    return acc + q0


@numba.njit(cache=True, nogil=True)
def _next_values(fa: tuple, fa_state: tuple, points: FloatArray, values: FloatArray,
                 zn: FloatArray, next_u: FloatArray, grid_u: FloatArray, rule: int, k: int,
                 r2: float, neg_inv_tau2: float, q0: float, centre_u: FloatArray,
                 act_low: FloatArray, act_scale: FloatArray, q_next: FloatArray) -> None:
    """``Q̂(ŝ′, â′)`` of every row into ``q_next`` (``rule``: :data:`NEXT_RULES`); ``zn``
    holds the scaled next states and ``next_u`` the scaled next actions (filled here for
    rules 0 and 1, given for rule 2)."""
    b, obs_dim = zn.shape
    act_dim = next_u.shape[1]
    if rule <= 1:
        found = cheap_actions(fa_state, points, values, zn, k, r2, neg_inv_tau2, next_u)
        for r in range(b):
            if not found[r]:
                next_u[r, :] = centre_u
                continue
            for j in range(act_dim):  # â in action units and back, as the numpy path does
                a = next_u[r, j] / act_scale[j] + act_low[j]
                next_u[r, j] = (a - act_low[j]) * act_scale[j]
    z = np.empty(obs_dim + act_dim)
    ids, d2, g = np.empty(k, np.int64), np.empty(k), np.empty(k)
    for r in range(b):
        z[:obs_dim] = zn[r]
        z[obs_dim:] = next_u[r]
        best = _kr_value(fa, values, z, k, r2, neg_inv_tau2, q0, ids, d2, g)
        if rule == 1:
            for c in range(grid_u.shape[0]):
                z[obs_dim:] = grid_u[c]
                v = _kr_value(fa, values, z, k, r2, neg_inv_tau2, q0, ids, d2, g)
                if v > best:  # the first maximum wins, â before the grid
                    best = v
                    next_u[r, :] = grid_u[c]
        q_next[r] = best


@numba.njit(cache=True, nogil=True)
def _combine(values: FloatArray, ids: np.ndarray, g: FloatArray, dq: FloatArray, mode: int,
             uniq: np.ndarray, dq_sum: FloatArray) -> int:
    """Apply the rows' changes ``dq (b, k)`` to ``values`` by ``mode``; the changed ids in
    ascending order and their combined changes go into ``uniq`` / ``dq_sum``; returns their
    count."""
    b, k = ids.shape
    n = 0
    flat_ids = np.empty(b * k, np.int64)
    flat_dq, flat_g = np.empty(b * k), np.empty(b * k)
    for r in range(b):
        for a in range(k):
            if ids[r, a] >= 0 and g[r, a] != 0.0:
                flat_ids[n], flat_dq[n], flat_g[n] = ids[r, a], dq[r, a], abs(g[r, a])
                n += 1
                if mode == 0:  # added as they come, row by row
                    values[ids[r, a]] += dq[r, a]
    order = np.argsort(flat_ids[:n], kind="mergesort")  # stable: each id's rows in order
    m = 0
    reach = np.zeros(n)
    for j in range(n):
        i = order[j]
        if m == 0 or uniq[m - 1] != flat_ids[i]:
            uniq[m], dq_sum[m] = flat_ids[i], 0.0
            m += 1
        dq_sum[m - 1] += flat_dq[i]
        reach[m - 1] += flat_g[i]
    if mode != 0:  # an instance reached past weight 1 moves by the weighted mean change
        for j in range(m):
            dq_sum[j] = dq_sum[j] / max(reach[j], 1.0)
            values[uniq[j]] += dq_sum[j]
    return m


@numba.njit(cache=True, nogil=True)
def kr_backup_round(fa: tuple, fa_state: tuple, points: FloatArray, values: FloatArray,
                    z: FloatArray, zn: FloatArray, next_u: FloatArray, grid_u: FloatArray,
                    reward: FloatArray, p_term: FloatArray, q_next: FloatArray, rule: int,
                    given_nb: bool, gamma: float, alpha: float, k: int, r2: float,
                    neg_inv_tau2: float, q0: float, mode: int, centre_u: FloatArray,
                    act_low: FloatArray, act_scale: FloatArray, ids: np.ndarray,
                    d2: FloatArray, g: FloatArray, targets: FloatArray, preds: FloatArray,
                    td: FloatArray, uniq: np.ndarray, dq_sum: FloatArray) -> int:
    """One round of ``b`` model backups of the scaled ψ ``z (b, dim)``, in place.

    Parameters
    ----------
    fa, fa_state : tuple
        The ψ and state indexes' ``kernel_args()``.
    points, values : arrays
        The ψ points and stored values by id (``values`` is updated).
    zn : (b, obs_dim) array
        The model's mean next states, scaled.
    next_u : (b, act_dim) array
        The scaled next actions: written for rules 0–1, read for rule 2.
    grid_u : (c, act_dim) array
        The best-of grid, scaled (rule 1).
    reward, p_term : (b,) arrays
        The model's mean reward and termination probability.
    q_next : (b,) array
        ``Q̂(ŝ′, â′)``: written, or read for rule 3.
    rule : int
        :data:`NEXT_RULES`.
    given_nb : bool
        ``ids, d2, g (b, k)`` already hold the rows' neighbours on the memory as it is
        (the prioritized planner has them); else they are found and written here.
    mode : int
        :data:`MODES`.
    centre_u : (act_dim,) array
        The scaled centre of the action box (â where a state has no neighbour).
    act_low, act_scale : (act_dim,) arrays
        The action scaler's ``low`` and ``scale``.
    targets, preds, td : (b,) arrays
        Written: the Bellman targets, Q̂ before the round, and their differences.
    uniq, dq_sum : (b·k,) arrays
        Written: the changed ids (ascending) and their combined changes.

    Returns
    -------
    int
        How many ids changed.
    """
    b = z.shape[0]
    k_nb = ids.shape[1]
    if rule <= 2:
        _next_values(fa, fa_state, points, values, zn, next_u, grid_u, rule, k, r2,
                     neg_inv_tau2, q0, centre_u, act_low, act_scale, q_next)
    dq = np.empty((b, k_nb))
    for r in range(b):
        targets[r] = reward[r] + gamma * (1.0 - p_term[r]) * q_next[r]
        if given_nb:
            acc = 0.0
            for a in range(k_nb):
                acc += g[r, a] * (values[ids[r, a]] - q0)
            preds[r] = acc + q0
        else:
            preds[r] = _kr_value(fa, values, z[r], k, r2, neg_inv_tau2, q0, ids[r], d2[r],
                                 g[r])
        td[r] = targets[r] - preds[r]
        for a in range(k_nb):
            if mode == 2:
                dq[r, a] = (alpha * g[r, a]) * (targets[r] - values[ids[r, a]])
            else:
                dq[r, a] = (alpha * td[r]) * g[r, a]
    return _combine(values, ids, g, dq, mode, uniq, dq_sum)


def fusable(memory: Any, next_action: str, next_acts: Any, q_next: Any) -> bool:
    """Whether :func:`backup_round` can do this round: a memory with the Gaussian kernel's
    KR and no prior weight, and the next actions ``"cheap"`` or ``"best-of"`` (or given, or
    their values given)."""
    sm = getattr(memory, "smoothing", None)
    if not (sm is not None and sm.kr_gaussian):
        return False
    return q_next is not None or next_acts is not None or next_action in ("cheap", "best-of")


def backup_round(mem: InstanceQ, obs: ArrayLike, actions: ArrayLike, outcome: Any,
                 gamma: float, *, next_action: str, grid: FloatArray | None,
                 next_acts: ArrayLike | None, q_next: ArrayLike | None,
                 neighbours: tuple[Any, Any, Any] | None, alpha: float | None, insert: str,
                 max_inserts: int | None) -> tuple[FloatArray, BatchUpdateResult]:
    """:func:`lazyrl.planning.backup.model_backup`'s work after the model call, by
    :func:`kr_backup_round` and then the insertion rule
    (:func:`lazyrl.memory.learning.insert_rows`): returns the targets and what changed.

    ``outcome`` is the model's ``(ŝ′, r̂, p̂)``; ``grid`` the best-of action set in action
    units. Inputs are checked before anything changes: a non-finite outcome or target is a
    ValueError and leaves the memory as it was.
    """
    z = np.ascontiguousarray(mem.scaled_pairs(obs, actions))
    b = z.shape[0]
    nxt = check_rows(outcome[0], mem.obs_dim, "the model's next states")
    r = np.ascontiguousarray(np.asarray(outcome[1], dtype=np.float64).reshape(-1))
    p = np.ascontiguousarray(np.asarray(outcome[2], dtype=np.float64).reshape(-1))
    if not (nxt.shape[0] == r.size == p.size == b and np.isfinite(r).all()
            and np.isfinite(p).all()):
        raise ValueError(f"need {b} finite model outcomes, got next states {nxt.shape}, "
                         f"rewards {r.shape}, termination probabilities {p.shape}")
    act = mem.act_scaler
    zn = np.ascontiguousarray(mem.obs_scaler.transform(nxt))
    next_u = np.empty((b, mem.act_dim))
    qn = np.empty(b)
    if q_next is not None:
        rule = NEXT_RULES["given-values"]
        qn[:] = np.asarray(q_next, dtype=np.float64).reshape(-1)
        if not np.isfinite(qn).all():
            raise ValueError("need finite next values")
    elif next_acts is not None:
        rule = NEXT_RULES["given-actions"]
        next_u[:] = act.transform(check_rows(next_acts, mem.act_dim, "next actions"))
    else:
        rule = NEXT_RULES[next_action]
    grid_u = np.ascontiguousarray(act.transform(grid) if rule == 1 and grid is not None
                                  else np.empty((0, mem.act_dim)))
    centre_u = act.transform(0.5 * (act.low + act.high))
    k = mem.k
    if neighbours is not None:
        ids = np.ascontiguousarray(neighbours[0], dtype=np.int64)
        d2 = np.ascontiguousarray(neighbours[1], dtype=np.float64)
        g = np.ascontiguousarray(neighbours[2], dtype=np.float64)
        if not (ids.shape == d2.shape == g.shape and ids.ndim == 2 and ids.shape[0] == b):
            raise ValueError(f"neighbours must be three (rows, K) arrays for {b} rows, "
                             f"got shapes {ids.shape}, {d2.shape}, {g.shape}")
    else:
        ids, d2, g = np.empty((b, k), np.int64), np.empty((b, k)), np.empty((b, k))
    y, preds, td = np.empty(b), np.empty(b), np.empty(b)
    uniq, dq_sum = np.empty(ids.size, np.int64), np.empty(ids.size)
    st, sm = mem.store, mem.smoothing
    m = kr_backup_round(
        st.psi_args(), st.state_args(), st.psi_rows, st.values, z, zn,
        next_u, grid_u, r, p, qn, rule, neighbours is not None, float(gamma),
        mem.alpha if alpha is None else float(alpha), k, sm.r2, sm.neg_inv_tau2,
        mem.q0, MODES[mem.batch_update], centre_u, act.low, act.scale, ids, d2, g, y, preds,
        td, uniq, dq_sum)
    nearest2 = np.min(d2, axis=1, initial=np.inf)
    return y, insert_rows(mem, z, y, preds, td, ids, g, nearest2, uniq[:m], dq_sum[:m],
                          insert, max_inserts)
