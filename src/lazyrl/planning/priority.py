"""The priority terms of continuous prioritized sweeping (paper §4; Andre et al. 1997).

The priority of a candidate ψᵏ is the first-order change of its backup target
``y = r̂ + γ (1 − p) V̂(ŝ′)`` under the parameter changes since it was last backed up, the
paper's ``|∇E[update] · ΔΘ|``:

* reward: ``Δr̂(ψᵏ)`` — ``φ_r(ψᵏ)·Δθ_r``, plus the change carried in through the reward
  node's next-step parents (``terminated``) when it has them;
* Q change: ``γ (1 − p) Σ_j g_j(ŝ′, â) ΔQ_j`` — the smoother coefficients of the changed
  instances at the candidate's mean outcome, â the paper's cheap neighbour-weighted action;
* model, state nodes: pathwise ``γ (1 − p) ∇_{s′}V̂(ŝ′)·Δμ`` (default) or the paper's sampled
  score-function form ``γ (1 − p) E[V̂(s′) Σ_i (s′_i − μ_i) Δμ_i / σ_i²]`` (equal in
  expectation by Stein's lemma; equal to the pathwise form when ∇V̂ is affine);
* model, termination node: ``−γ V̂(ŝ′) Δp``;
* optionally (beyond the paper) minus the change of the candidate's own prediction
  ``Σ_j g_j(ψ) ΔQ_j``, which makes the sum the first-order change of its TD error.

The priority is the absolute value of the sum. ∇V̂ is the slope of the local weighted linear
fit of the smoother's neighbours (:func:`local_slope`). Every function here is pure and
batched over the ``m`` candidates except :func:`candidate_priorities`, the
glue that feeds them from one batched call each of the model and the memory
(:mod:`lazyrl.planning.sweeping` shares those calls with its backups instead).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from lazyrl.memory.kernels import get_kernel
from lazyrl.types import FloatArray

MODEL_TERMS = ("pathwise", "score")
"""The two forms of the state-node model term (module docstring)."""


class PriorityTerms(NamedTuple):
    """The terms of each candidate's priority, each ``(m,)``.

    ``total`` is the first-order change of the candidate's TD error ``y − Q̂(ψ)``: the change
    of its backup target (reward, Q-change and model terms, the paper's priority) minus the
    change of its own prediction (``own_change``, which the paper leaves out: zeros unless
    asked for). ``priority`` is ``|total|``.
    """

    reward: FloatArray
    q_change: FloatArray
    model_state: FloatArray
    termination: FloatArray
    own_change: FloatArray | float = 0.0

    @property
    def total(self) -> FloatArray:
        """The summed first-order change of the TD error, ``(m,)``."""
        out: FloatArray = (self.reward + self.q_change + self.model_state + self.termination
                           - self.own_change)
        return out

    @property
    def priority(self) -> FloatArray:
        """``|total|`` ``(m,)``."""
        out: FloatArray = np.abs(self.total)
        return out


def sparse_lookup(ids: ArrayLike, changed_ids: ArrayLike, values: ArrayLike) -> FloatArray:
    """``values`` of the instances ``ids (m, k)`` among ``changed_ids``, 0 elsewhere.

    A sorted search over the ``c`` changed ids: the cost does not depend on the memory size.
    Repeated ids in ``changed_ids`` are summed; ``ids`` may hold −1 (empty slots).
    """
    ids_a = np.asarray(ids, dtype=np.int64)
    ch = np.asarray(changed_ids, dtype=np.int64).reshape(-1)
    val = np.asarray(values, dtype=np.float64).reshape(-1)
    if ch.size != val.size:
        raise ValueError(f"changed_ids and values must match, got {ch.size} and {val.size}")
    if ch.size == 0:
        return np.zeros(ids_a.shape)
    uniq, inv = np.unique(ch, return_inverse=True)
    summed = np.bincount(inv, weights=val, minlength=uniq.size)
    pos = np.minimum(np.searchsorted(uniq, ids_a), uniq.size - 1)
    hit = (uniq[pos] == ids_a) & (ids_a >= 0)
    out: FloatArray = np.where(hit, summed[pos], 0.0)
    return out


def q_change_term(g: ArrayLike, ids: ArrayLike, changed_ids: ArrayLike, delta_q: ArrayLike,
                  discount: ArrayLike) -> FloatArray:
    """The Q-change term ``γ (1 − p) Σ_j g_j(ŝ′, â) ΔQ_j`` (paper §4, first sum).

    Parameters
    ----------
    g : (m, k) array
        Smoother coefficients at each candidate's outcome ``(ŝ′, â)``
        (:meth:`InstanceQ.smooth`; 0 in empty slots).
    ids : (m, k) int array
        Their instance ids (−1 in empty slots).
    changed_ids, delta_q : (c,) arrays
        The changed instances and their changes ΔQ_j.
    discount : float or (m,) array
        ``γ (1 − p_term)`` of each candidate.

    Returns
    -------
    (m,) array
        Exactly the change of ``γ (1 − p) Q̂(ŝ′, â)`` when the ΔQ are applied (Q̂ is linear in
        the stored values).
    """
    gg = np.asarray(g, dtype=np.float64)
    dq = sparse_lookup(ids, changed_ids, delta_q)
    out: FloatArray = np.asarray(discount, dtype=np.float64) * np.einsum("mk,mk->m", gg, dq)
    return out


def pathwise_model_term(grad_v: ArrayLike, delta_mu: ArrayLike,
                        discount: ArrayLike) -> FloatArray:
    """State-node model term ``γ (1 − p) ∇_{s′}V̂(ŝ′) · Δμ`` (paper §4).

    Parameters
    ----------
    grad_v : (m, n) array
        ∇V̂ at each candidate's mean outcome ŝ′.
    delta_mu : (m, n) array
        The change of the mean outcome, ``Δμ_i = φ_i(ψ)·Δθ_i`` carried down the DAG
        (:meth:`DPN.mean_change`).
    discount : float or (m,) array
        ``γ (1 − p_term)``.
    """
    out: FloatArray = np.asarray(discount, dtype=np.float64) * np.einsum(
        "mn,mn->m", np.asarray(grad_v, dtype=np.float64), np.asarray(delta_mu, dtype=np.float64))
    return out


def termination_term(v_next: ArrayLike, delta_p: ArrayLike, gamma: float) -> FloatArray:
    """Termination-node model term ``−γ V̂(ŝ′) Δp_term`` (paper §4)."""
    out: FloatArray = -gamma * np.asarray(v_next, dtype=np.float64) * np.asarray(
        delta_p, dtype=np.float64)
    return out


def score_model_term(v_samples: ArrayLike, samples: ArrayLike, mean: ArrayLike, var: ArrayLike,
                     delta_mu: ArrayLike, discount: ArrayLike,
                     baseline: ArrayLike | None = None) -> tuple[FloatArray, FloatArray]:
    """The paper's sampled score-function model term and its standard error (paper §4).

    .. math:: \\gamma (1 - p)\\, \\frac1K \\sum_k \\big(\\hat V(s'_k) - b\\big)
              \\sum_i \\frac{s'_{k,i} - \\mu_i}{\\sigma_i^2}\\, \\Delta\\mu_i,
              \\qquad s'_k \\sim N(\\mu, \\operatorname{diag}\\sigma^2)

    The paper's form (with the Gaussian score's 1/σ² that its printed equation lacks;
    ``docs/design.md §6.4``). A baseline ``b`` (e.g.
    V̂(ŝ′)) leaves the expectation unchanged, since the score has mean zero, and removes most
    of the variance.

    Parameters
    ----------
    v_samples : (m, K) array
        V̂ at each sampled outcome.
    samples : (m, K, n) array
        Sampled next states.
    mean : (m, n) array
        Their means μ.
    var : (n,) or (m, n) array
        Node variances σ².
    delta_mu : (m, n) array
        Change of the mean (as for :func:`pathwise_model_term`).
    discount : float or (m,) array
    baseline : (m,) array, optional

    Returns
    -------
    estimate, stderr : (m,) arrays
    """
    v = np.asarray(v_samples, dtype=np.float64)
    x = np.asarray(samples, dtype=np.float64)
    mu = np.asarray(mean, dtype=np.float64)
    sig2 = np.broadcast_to(np.asarray(var, dtype=np.float64), mu.shape)
    score = np.einsum("mkn,mn->mk", (x - mu[:, None, :]) / sig2[:, None, :],
                      np.asarray(delta_mu, dtype=np.float64))
    if baseline is not None:
        v = v - np.asarray(baseline, dtype=np.float64)[:, None]
    per = np.asarray(discount, dtype=np.float64).reshape(-1, 1) * v * score
    k = per.shape[1]
    est: FloatArray = per.mean(axis=1)
    se: FloatArray = per.std(axis=1, ddof=1) / np.sqrt(k) if k > 1 else np.full(est.shape, np.inf)
    return est, se


def local_slope(query: ArrayLike, points: ArrayLike, values: ArrayLike,
                valid: NDArray[np.bool_], kernel: str, tau: float,
                ridge: float = 1e-3) -> FloatArray:
    """∇V̂ as the slope of the kernel-weighted linear fit of the neighbours' values.

    .. math:: \\min_{b_0, b} \\sum_i K_i\\,(Q_i - b_0 - b^T (z_i - q))^2
              + λ \\sum_i K_i\\, τ^2 \\lVert b\\rVert^2

    over the smoother's own neighbours (LWR's local model, ``docs/design.md
    §3.5, §6.4``), solved for all ``m`` queries as one batch of ``(d+1) × (d+1)`` systems. The
    pathwise model term needs the slope of V̂ at the memory's resolution: a k-nearest kernel
    smoother is piecewise smooth with jumps where its neighbour set changes, and its
    derivative inside a piece misses the slope those jumps carry, while the local linear fit
    sees the trend across the neighbourhood (for LWR it is the smoother's own slope).

    Parameters
    ----------
    query : (m, d) array
        Query points (scaled coordinates).
    points : (m, k, d) array
        Their neighbours' scaled points.
    values : (m, k) array
        The neighbours' stored values.
    valid : (m, k) bool array
        Which slots hold a neighbour.
    kernel : str
    tau : float
    ridge : float
        Relative ridge λ on the slope (as the memory's LWR).

    Returns
    -------
    (m, d) array
        The slope in scaled coordinates (0 for a query with fewer than ``d + 1`` neighbours).
    """
    q = np.asarray(query, dtype=np.float64)
    d = q.shape[1]
    diff = np.where(valid[..., None], np.asarray(points, dtype=np.float64) - q[:, None, :], 0.0)
    d2 = np.einsum("mkd,mkd->mk", diff, diff)
    w = np.where(valid, get_kernel(kernel, squared=True)(d2, tau), 0.0)
    x = np.concatenate([np.ones((*w.shape, 1)), diff], axis=2)  # (m, k, d + 1)
    xw = x * w[..., None]
    a = np.einsum("mki,mkj->mij", xw, x)
    a[:, 1:, 1:] += (ridge * tau * tau * w.sum(axis=1))[:, None, None] * np.eye(d)
    y = np.where(valid, np.asarray(values, dtype=np.float64), 0.0)
    rhs = np.einsum("mki,mk->mi", xw, y)
    ok = (np.count_nonzero(w > 0, axis=1) > d)
    a[~ok] = np.eye(d + 1)
    rhs[~ok] = 0.0
    out: FloatArray = np.linalg.solve(a, rhs[..., None])[:, 1:, 0]
    return out


def _has_change(delta_theta: Mapping[str, ArrayLike] | None) -> bool:
    return delta_theta is not None and any(np.any(np.asarray(v) != 0)
                                           for v in delta_theta.values())


def smoothed_values(memory: Any, ids: NDArray[np.int64], g: FloatArray) -> FloatArray:
    """``Q̂ = Σ g Q[ids] + (1 − Σ g) Q₀`` from a smoother's output (``ids`` −1 in empty slots)."""
    vals = np.where(ids >= 0, memory.values_[ids], 0.0)
    out: FloatArray = (g * vals).sum(axis=1) + (1.0 - g.sum(axis=1)) * memory.q0
    return out


def priority_terms(
    memory: Any, model: Any, obs: FloatArray, actions: FloatArray, next_obs: FloatArray,
    p_terminated: FloatArray, a_hat: FloatArray, ids: NDArray[np.int64], g: FloatArray, *,
    gamma: float, changed_ids: ArrayLike, delta_q: ArrayLike,
    delta_theta: Mapping[str, ArrayLike] | None = None, model_term: str = "pathwise",
    rng: np.random.Generator | None = None, n_samples: int = 16,
    own: tuple[NDArray[np.int64], FloatArray] | None = None, change: Any = None,
) -> PriorityTerms:
    """The priority terms of candidates whose outcome and smoother are already known (paper §4).

    ``next_obs, p_terminated`` are the model's mean outcome of ``(obs, actions)``, ``a_hat``
    the next action there and ``ids, g = memory.smooth(next_obs, a_hat)``; ``own``, if given,
    is ``memory.smooth(obs, actions)`` (the candidates' own neighbours) for the
    ``own_change`` term ``Σ_j g_j(ψ) ΔQ_j``; ``change``, if given, is
    ``model.mean_change(delta_theta, obs, actions)`` already computed. The other parameters
    as in :func:`candidate_priorities`, which computes those inputs itself. The prioritized
    planner shares them with the backups of the same round.
    """
    if model_term not in MODEL_TERMS:
        raise ValueError(f"model_term must be one of {MODEL_TERMS}, got {model_term!r}")
    m = obs.shape[0]
    disc = gamma * (1.0 - p_terminated)
    q_term = q_change_term(g, ids, changed_ids, delta_q, disc)
    own_term = 0.0 if own is None else q_change_term(own[1], own[0], changed_ids, delta_q, 1.0)
    zeros = np.zeros(m)
    if not _has_change(delta_theta):
        return PriorityTerms(zeros, q_term, zeros, zeros.copy(), own_term)
    assert delta_theta is not None  # for mypy: _has_change said so
    if change is None:
        change = model.mean_change(delta_theta, obs, actions)
    v_next = smoothed_values(memory, ids, g)
    term = termination_term(v_next, change.p_terminated, gamma)
    sc = memory.scaler
    od = obs.shape[1]
    if model_term == "pathwise":
        zq = sc.transform(np.concatenate([next_obs, a_hat], axis=1))
        grad = local_slope(zq, memory.points_[ids], memory.values_[ids], ids >= 0,
                           memory.kernel, memory.tau, memory.ridge)[:, :od] * sc.scale[:od]
        state = pathwise_model_term(grad, change.next_obs, disc)
    else:
        if rng is None:
            raise ValueError("model_term='score' needs an rng")
        var = np.array([model.noise_var_[n] for n in model.structure.next_state_nodes])
        samples = next_obs[:, None, :] + np.sqrt(var) * rng.standard_normal((m, n_samples, od))
        v_s = np.asarray(memory.predict(samples.reshape(-1, od),
                                        np.repeat(a_hat, n_samples, axis=0)))
        state, _ = score_model_term(v_s.reshape(m, n_samples), samples, next_obs, var,
                                    change.next_obs, disc, baseline=v_next)
    return PriorityTerms(np.asarray(change.reward, dtype=np.float64), q_term, state, term,
                         own_term)


def candidate_priorities(
    memory: Any, model: Any, obs: ArrayLike, actions: ArrayLike, *, gamma: float,
    changed_ids: ArrayLike, delta_q: ArrayLike,
    delta_theta: Mapping[str, ArrayLike] | None = None, next_action: str = "cheap",
    model_term: str = "pathwise", rng: np.random.Generator | None = None,
    n_samples: int = 16, own_change: bool = False,
) -> PriorityTerms:
    """All priority terms of the candidates ``(obs, actions)`` at once (paper §4).

    Parameters
    ----------
    memory : InstanceQ
    model : DPN
        ``mean_next`` and ``mean_change``; ``noise_var_`` and ``structure`` for the score form.
    obs : (m, obs_dim) array
    actions : (m, act_dim) array
    gamma : float
    changed_ids, delta_q : (c,) arrays
        The stored values changed since the candidates' last backup (ΔQ).
    delta_theta : mapping of node name to array, optional
        The model's coefficient change Δθ (only real steps change the model); ``None`` or
        all zeros skips the model terms.
    next_action : {"cheap", "best-of", "greedy"}
        â at ŝ′: the paper's cheap neighbour-weighted action (default) or the greedy search.
    model_term : {"pathwise", "score"}
        Form of the state-node model term (module docstring).
    rng : numpy.random.Generator
        Needed by ``model_term="score"``.
    n_samples : int
        Sampled outcomes per candidate for ``"score"``.
    own_change : bool
        Also the change of each candidate's own prediction (one more ``smooth`` of ``m``
        rows; the paper's priority leaves it out).

    Returns
    -------
    PriorityTerms

    Notes
    -----
    Batched calls, independent of ``m``: ``mean_next``, ``cheap_action`` and ``smooth`` for
    the Q-change term; with a model change also ``mean_change`` (and for ``"score"`` one
    ``predict`` of ``n_samples·m`` rows). The pathwise form's ∇V̂ comes from the same
    neighbours (:func:`local_slope`), with no further query of the memory.
    """
    from lazyrl.planning.backup import pick_actions

    s = np.atleast_2d(np.asarray(obs, dtype=np.float64))
    a = np.atleast_2d(np.asarray(actions, dtype=np.float64))
    nxt, _, p = model.mean_next(s, a)
    nxt, p = np.atleast_2d(nxt), np.atleast_1d(p)
    a_hat = pick_actions(memory, nxt, next_action)
    ids, g = memory.smooth(nxt, a_hat)
    own = memory.smooth(s, a) if own_change else None
    return priority_terms(memory, model, s, a, nxt, p, a_hat, ids, g, gamma=gamma,
                          changed_ids=changed_ids, delta_q=delta_q, delta_theta=delta_theta,
                          model_term=model_term, rng=rng, n_samples=n_samples, own=own)

__all__ = [
    "MODEL_TERMS",
    "PriorityTerms",
    "candidate_priorities",
    "local_slope",
    "pathwise_model_term",
    "priority_terms",
    "q_change_term",
    "score_model_term",
    "smoothed_values",
    "sparse_lookup",
    "termination_term",
]
