"""Acting on an :class:`~lazyrl.memory.InstanceQ`: greedy and cheap actions, the fused SARSA step.

The greedy search at one state s (paper §2; docs/design.md §3.14–§3.15): with the default
smoother (KR, Gaussian kernel, no prior weight) and a scalar action it is one compiled call
(:func:`lazyrl.memory.kr_kernels.greedy_scalar`, an exact ψ query per evaluated action).
Otherwise it runs over the candidate set of s (:mod:`lazyrl.memory.candidates`, one
state-index ball query, cached): the grid, the ``n_extra`` nearest states' actions and the
user's extra candidates in one batch, then the refinement probes in one more
(:mod:`~lazyrl.memory.local_search`); scalar actions with other kernels take a windowed path,
LWR and vector actions evaluate the smoother densely over the same set. Batches of states use
one state-index k-nearest query for all rows (:class:`~lazyrl.memory.local_search.Cylinder`).

A candidate set's radius is the largest reach (k-th ψ-distance, at most the kernel radius)
the last search needed, plus 10 %: consecutive states of a trajectory lie close, so the next
search usually finds its neighbours inside; when not, the set is gathered again at the radius
the rows showed they need, and whatever a set still cannot prove (ties) is redone by the ψ
query.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike

from lazyrl.action_search import greedy_actions
from lazyrl.memory.candidates import (
    PAD,
    StateCandidates,
    gather,
    kr_rows,
    load_values,
    nearest_states,
)
from lazyrl.memory.kr_kernels import cheap_actions, greedy_scalar
from lazyrl.memory.learning import td_update
from lazyrl.memory.local_search import Cylinder, dense_eval, neighbour_actions, search_scalar
from lazyrl.types import FloatArray

if TYPE_CHECKING:
    from lazyrl.memory.learning import UpdateResult
    from lazyrl.memory.qfunction import InstanceQ

_NO_EXTRA = np.zeros(0)
_MARGIN2 = 1.21  # (1.1)²: the candidate radius over the last search's largest reach
_KC_MAX = 1024  # most state candidates per row of a batched search


def _fast(mem: InstanceQ) -> bool:
    return mem.smoother == "kr" and mem.act_dim == 1 and mem.k < PAD


def _kr_kernel(mem: InstanceQ) -> Any:
    # None: the Gaussian with non-neighbours at exponent −700 (needs every neighbour's
    # exponent well above it, see kr_rows)
    return None if mem.kernel == "gaussian" and mem.radius**2 <= 600 else mem._kfn


# -- candidate sets of single states --------------------------------------------------------


def candidates_at(mem: InstanceQ, zs: FloatArray, key: bytes) -> StateCandidates:
    """The candidate set a search at the scaled state ``zs`` uses.

    A cached set is reused only when a gather now would give the same set (no insertion
    since, the same radius): a search's values sum over whole windows, so they then do not
    depend on what was searched before (a pickled or fresh memory searches alike).
    """
    if mem._reach2 is None:  # first search: size the set from the k-th ψ-distance here
        z = np.concatenate([zs, np.full(mem.act_dim, 0.5)])
        _, d2 = mem._psi.query_knn(z, mem.k, mem.radius * mem.tau, squared=True)
        mem._reach2 = min(mem._r2, 2.25 * float(d2[0, -1]))
    r2 = min(mem._r2, mem._reach2 * _MARGIN2)
    for ck, cand in mem._cands:
        if ck == key and cand.stamp == mem._psi.size and cand.r2 == r2:
            return cand
    cand = gather(mem._state, mem._psi._pts, zs, r2, mem.obs_dim)
    others = [c for c in mem._cands if c[0] != key]
    mem._cands = [*others[-1:], (key, cand)]
    return cand


def _regather(mem: InstanceQ, cand: StateCandidates, reach2: float) -> StateCandidates:
    new = gather(mem._state, mem._psi._pts, cand.zs, min(mem._r2, reach2 * _MARGIN2),
                 mem.obs_dim)
    key = cand.zs.tobytes()
    mem._cands = [(k, new if k == key else c) for k, c in mem._cands]
    return new


def _kr_values(mem: InstanceQ, cand: StateCandidates,
               u: FloatArray) -> tuple[FloatArray, StateCandidates, FloatArray]:
    """Exact Q̂ at the set's state × scaled scalar actions ``u``; the set (gathered again,
    farther, when it was too small) and each row's reach². What a set still cannot prove
    (ties at the k-th place) is redone by the ψ query."""
    opts = {"k": mem.k, "r2": mem._r2, "tau": mem.tau, "kernel": _kr_kernel(mem),
            "prior_weight": mem.prior_weight, "q0": mem.q0}
    mem.n_local_ += u.size
    pred, bad, reach = kr_rows(cand, u, **opts)
    if bad is not None and cand.r2 < mem._r2 and float(reach.max()) > cand.r2:
        # the reach a partial set shows bounds the true one: gather again that far
        cand = _regather(mem, cand, float(reach.max()))
        load_values(cand, mem._q, mem.q0)
        pred, bad, reach = kr_rows(cand, u, **opts)
    if bad is not None:
        rows = np.flatnonzero(bad)
        z = np.column_stack([np.broadcast_to(cand.zs, (rows.size, mem.obs_dim)), u[rows]])
        pred[rows] = mem._exact_values(z)
    return pred, cand, reach


def _dense_values(
    mem: InstanceQ, cand: StateCandidates, za: FloatArray, want_coef: bool = False
) -> tuple[FloatArray, StateCandidates, float, Any, Any]:
    """Any smoother, densely over one candidate set, at scaled actions ``za (p, act_dim)``:
    the values, the set (regathered when too small), the largest reach², and with
    ``want_coef`` the dense d2 and coefficients (None unless every row was exact)."""
    while True:
        cyl = Cylinder(cand.zs[None], cand.ids[None], cand.ds2[None], cand.act[None],
                       np.array([cand.r2]))
        pred, exact, d2, g = dense_eval(cyl, za[None], mem._q, k=mem.k, r2=mem._r2, q0=mem.q0,
                                        coefficients=mem._coefficients, want_coef=want_coef)
        mem.n_local_ += za.shape[0]
        fin = np.isfinite(d2[0])
        kth = np.where(fin, d2[0], 0.0).max(axis=1, initial=0.0)
        reach = float(np.where(fin.sum(axis=1) >= mem.k, kth, mem._r2).max(initial=0.0))
        if exact.all() or cand.r2 >= mem._r2 or reach <= cand.r2:
            break
        cand = _regather(mem, cand, reach)
    vals = pred[0]
    if not exact.all():
        rows = np.flatnonzero(~exact[0])
        vals[rows] = mem._exact_values(np.column_stack(
            [np.broadcast_to(cand.zs, (rows.size, mem.obs_dim)), za[rows]]))
        return vals, cand, reach, None, None
    return vals, cand, reach, d2[0], (None if g is None else g[0])


# -- greedy -----------------------------------------------------------------------------------


def _user_candidates(mem: InstanceQ, extra: ArrayLike | None, n: int) -> FloatArray | None:
    if extra is None:
        return None
    ec = np.asarray(extra, dtype=np.float64)
    return np.broadcast_to(ec, (n, *ec.shape)) if ec.ndim == 2 else ec


def greedy_action(mem: InstanceQ, obs: ArrayLike,
                  extra_candidates: ArrayLike | None = None) -> tuple[FloatArray, Any]:
    """:meth:`InstanceQ.greedy_action`: one state by its candidate set, a batch by the
    batched search; the value is exactly :meth:`InstanceQ.predict` at the returned action."""
    s = mem._rows(obs, mem.obs_dim, "obs")
    single = np.asarray(obs).ndim <= 1
    if s.shape[0] == 1:
        extra = _user_candidates(mem, extra_candidates, 1)
        a, v = greedy_one(mem, mem._obs_scaler.transform(s[0]), extra)
        return (a, v) if single else (a[None, :], np.array([v]))
    return _greedy_batch(mem, s, _user_candidates(mem, extra_candidates, s.shape[0]))


def greedy_one(mem: InstanceQ, zs: FloatArray,
               extra: FloatArray | None = None) -> tuple[FloatArray, float]:
    """Greedy action (original units) and its value at one scaled state ``zs``."""
    if mem._kr_gaussian and mem.act_dim == 1:
        return _greedy_compiled(mem, zs, extra)
    cand = candidates_at(mem, zs, zs.tobytes())
    lo, span = mem._act_scaler.low, mem._act_scaler.high - mem._act_scaler.low
    m = min(mem.n_extra, cand.size)
    near = cand.act[nearest_states(cand.ds2, cand.ids, m)] if m else None
    if not _fast(mem):
        ex = None if near is None else mem._act_scaler.inverse_transform(near)[None]
        if extra is not None:
            ex = extra if ex is None else np.concatenate([ex, extra], axis=1)
        box: dict[str, Any] = {"cand": cand, "first": True}

        def q_fn(_obs: FloatArray, act: FloatArray) -> FloatArray:
            vals, box["cand"], reach, _, _ = _dense_values(mem, box["cand"],
                                                           mem._act_scaler.transform(act))
            if box["first"]:  # the grid spans the action range: its reach sizes the next set
                mem._reach2, box["first"] = reach, False
            return vals

        acts, vals = greedy_actions(q_fn, zs[None], lo, mem._act_scaler.high, n_grid=mem.n_grid,
                                    extra_candidates=ex, grad_steps=mem.grad_steps,
                                    grid=mem._grid)
        return acts[0], float(vals[0])
    parts = [mem._grid_u[:, 0]]
    if near is not None:
        parts.append(np.minimum(np.maximum(near[:, 0], 0.0), 1.0))  # onto the box
    if extra is not None:
        ue = mem._act_scaler.transform(np.clip(extra[0], lo, mem._act_scaler.high))[:, 0]
        parts.append(ue[~np.isnan(ue)])
    u = np.concatenate(parts)
    load_values(cand, mem._q, mem.q0)
    state: dict[str, Any] = {"cand": cand, "first": True}

    def evaluate(uu: FloatArray) -> FloatArray:
        vals, state["cand"], reach = _kr_values(mem, state["cand"], uu)
        if state["first"]:  # the grid spans the action range: its reach sizes the next set
            mem._reach2, state["first"] = float(reach.max()), False
        return vals

    ub, vb = search_scalar(evaluate, u, mem.n_grid, mem.grad_steps)
    return lo + ub * span, vb


def _greedy_compiled(mem: InstanceQ, zs: FloatArray,
                     extra: FloatArray | None) -> tuple[FloatArray, float]:
    """:func:`greedy_one` for the default smoother (KR, Gaussian kernel, no prior weight)
    and a scalar action: one compiled call (:func:`lazyrl.memory.kr_kernels.greedy_scalar`)
    over the ψ and state indexes, with the same candidates and refinement."""
    lo, hi = mem._act_scaler.low, mem._act_scaler.high
    eu = _NO_EXTRA if extra is None else mem._act_scaler.transform(np.clip(extra[0], lo, hi))[:, 0]
    u, v = greedy_scalar(mem._psi.kernel_args(), mem._state.kernel_args(), mem._psi._pts, mem._q,
                         np.ascontiguousarray(zs), mem._grid_u[:, 0], np.ascontiguousarray(eu),
                         mem.n_extra, mem.grad_steps, mem.k, mem._r2, mem._neg_inv_tau2, mem.q0)
    mem.n_local_ += 1  # a search answered without the ψ fallback
    return lo + u * (hi - lo), float(v)


def _greedy_batch(mem: InstanceQ, s: FloatArray,
                  extra_candidates: FloatArray | None) -> tuple[FloatArray, FloatArray]:
    """The batched search: one state-index k-nearest query for all rows, dense evaluation,
    :func:`lazyrl.action_search.greedy_actions`."""
    n = s.shape[0]
    zs = mem._obs_scaler.transform(s)
    ids, ds2, bound2 = mem._state._candidates(zs, mem._kc, mem.radius * mem.tau)
    keep = np.isfinite(ds2).any(axis=0)
    if not keep.all():
        ids, ds2 = ids[:, keep], ds2[:, keep]
    cyl = Cylinder(zs, ids, ds2, mem._psi._pts[ids, mem.obs_dim :], bound2)

    def q_fn(_obs_rows: FloatArray, act: FloatArray) -> FloatArray:
        za = mem._act_scaler.transform(act).reshape(n, -1, mem.act_dim)
        pred, exact, _, _ = dense_eval(cyl, za, mem._q, k=mem.k, r2=mem._r2, q0=mem.q0,
                                       coefficients=mem._coefficients)
        mem.n_local_ += pred.size
        if exact.all():
            mem._calm += 1
            if mem._calm >= 64 and mem._kc > 4 * mem.k:  # shrink back while sets suffice
                mem._kc, mem._calm = max(4 * mem.k, int(0.9 * mem._kc)), 0
            return pred.reshape(-1)
        bad = np.flatnonzero(~exact.reshape(-1))
        zb = np.concatenate([np.repeat(zs, za.shape[1], axis=0),
                             za.reshape(-1, mem.act_dim)], axis=1)[bad]
        pred = pred.reshape(-1).copy()
        pred[bad] = mem._exact_values(zb)
        mem._kc, mem._calm = min(int(1.25 * mem._kc) + 1, _KC_MAX), 0
        return pred

    near = neighbour_actions(cyl, mem.n_extra)
    extra = None if near is None else mem._act_scaler.inverse_transform(near)
    if extra_candidates is not None:
        extra = extra_candidates if extra is None else np.concatenate(
            [extra, extra_candidates], axis=1)
    return greedy_actions(q_fn, s, mem._act_scaler.low, mem._act_scaler.high,
                          n_grid=mem.n_grid, extra_candidates=extra,
                          grad_steps=mem.grad_steps, grid=mem._grid)


# -- the paper's cheap action, and the fused SARSA step ----------------------------------------


def cheap_action(mem: InstanceQ, obs: ArrayLike) -> FloatArray:
    """The paper's neighbour-weighted action â at states ``obs`` (docs/design.md §3.16).

    .. math:: \\hat a = \\frac{\\sum_i w_i g_i a_i}{\\sum_i w_i g_i}, \\quad
              g_i = \\exp((Q_i - \\max_j Q_j)/T)

    over the ``k`` nearest *state*-space neighbours within ``radius · τ`` (kernel weights
    ``w_i`` of the state distance), T the standard deviation of their Q (1 if zero).
    A state with no neighbour gets the centre of the action box. Cost: one state-index
    query for the whole batch, no Q evaluation. Returns ``(n, act_dim)``, or ``(act_dim,)``
    for one observation.
    """
    s = mem._rows(obs, mem.obs_dim, "obs")
    single = np.asarray(obs).ndim <= 1
    out = _cheap_compiled(mem, s) if mem.kernel == "gaussian" else cheap_numpy(mem, s)
    return out[0] if single else out


def cheap_numpy(mem: InstanceQ, s: FloatArray) -> FloatArray:
    """:func:`cheap_action` in numpy, any kernel, for observations ``s (n, obs_dim)``."""
    ids, d2 = mem._state.query_knn(mem._obs_scaler.transform(s), mem.k,
                                   mem.radius * mem.tau, squared=True)
    ok = ids >= 0
    w = mem._kfn(d2, mem.tau)
    q = np.where(ok, mem._q[ids], np.nan)
    cnt = ok.sum(axis=1)
    qmax = np.where(cnt > 0, np.nanmax(np.where(ok, q, -np.inf), axis=1), 0.0)
    mean = np.where(ok, q, 0.0).sum(axis=1) / np.maximum(cnt, 1)
    std = np.sqrt(np.where(ok, (q - mean[:, None]) ** 2, 0.0).sum(axis=1) / np.maximum(cnt, 1))
    temp = np.where(std > 0, std, 1.0)
    wg = np.where(ok, w * np.exp((np.where(ok, q, qmax[:, None]) - qmax[:, None])
                                 / temp[:, None]), 0.0)
    a = mem._act_scaler.inverse_transform(mem._psi._pts[ids, mem.obs_dim :])
    num = np.einsum("nk,nkj->nj", wg, np.where(ok[..., None], a, 0.0))
    den = wg.sum(axis=1)
    centre = 0.5 * (mem._act_scaler.low + mem._act_scaler.high)
    out: FloatArray = np.where((den > 0)[:, None], num / np.where(den > 0, den, 1.0)[:, None],
                               centre)
    return out


def _cheap_compiled(mem: InstanceQ, s: FloatArray) -> FloatArray:
    """:func:`cheap_action` for the Gaussian kernel in one compiled call
    (:func:`lazyrl.memory.kr_kernels.cheap_actions`); ``(n, act_dim)``."""
    u = np.empty((s.shape[0], mem.act_dim))
    found = cheap_actions(mem._state.kernel_args(), mem._psi._pts, mem._q,
                          np.ascontiguousarray(mem._obs_scaler.transform(s)), mem.k, mem._r2,
                          mem._neg_inv_tau2, u)
    centre = 0.5 * (mem._act_scaler.low + mem._act_scaler.high)
    return np.where(found[:, None], mem._act_scaler.inverse_transform(u), centre)


def sarsa_step(
    mem: InstanceQ, obs: ArrayLike, action: ArrayLike, reward: float, next_obs: ArrayLike,
    terminated: bool, gamma: float,
    explore_fn: Callable[[FloatArray], ArrayLike] | None = None,
) -> tuple[FloatArray | None, UpdateResult]:
    """One SARSA step of paper §2 in one call (what an agent does per real step).

    ``a′ = explore_fn(greedy(s′))`` (the greedy action itself when ``explore_fn`` is None),
    ``target = r + γ (1 − terminated) Q̂(s′, a′)``, then :meth:`InstanceQ.update` at (s, a)
    with novelty insertion. Equal to those three public calls in that order; it saves
    their repeated validation. A terminal step does not search and returns ``a′ = None``.

    Returns
    -------
    next_action : (act_dim,) array or None
        Clipped into the action box.
    result : UpdateResult
        The update at (s, a).
    """
    t_r, g = float(reward), float(gamma)
    if not (np.isfinite(t_r) and 0.0 <= g <= 1.0):
        raise ValueError(f"need a finite reward and 0 <= gamma <= 1, got {reward!r}, {gamma!r}")
    z = mem._scale_one(obs, action)
    if z is None:
        raise ValueError("sarsa_step takes one (obs, action)")
    if terminated:
        return None, td_update(mem, z, t_r, "novelty")
    s2 = mem._rows(next_obs, mem.obs_dim, "next_obs")[0]
    a_greedy, _ = greedy_one(mem, mem._obs_scaler.transform(s2))
    a2 = a_greedy if explore_fn is None else np.asarray(explore_fn(a_greedy), dtype=np.float64)
    a2 = np.clip(a2.reshape(mem.act_dim), mem._act_scaler.low, mem._act_scaler.high)
    z2 = mem._scale_one(s2, a2)
    assert z2 is not None  # one row each by construction
    ent = mem._neighbours(z2)
    q_next = float(ent.g @ (mem._q[ent.ids] - mem.q0)) + mem.q0
    return a2, td_update(mem, z, t_r + g * q_next, "novelty")
