"""Metropolis–Hastings predecessors of a state (§4 of the paper; DESIGN.md, DOMAINS.md §6.5, §8.12).

The paper finds likely predecessors ψ = (s, a) of a state s' by sampling
``π(ψ) ∝ p(s' | ψ) p(ψ)`` with random-walk Metropolis: a symmetric Gaussian proposal, acceptance
``min(1, π(ψ_c) / π(ψ_k))``. Here:

* :func:`mh_step` and :func:`metropolis_hastings` are generic: any batched ``log_target``, many
  chains advanced as one array (``log_target`` is called once per step for all chains), one
  global step scale adapted during burn-in only (:func:`adapt_log_scale`, a Robbins–Monro rule
  on the log scale toward the middle of the acceptance band) and frozen afterwards, so the kept
  samples come from a fixed, valid Metropolis kernel.
* :func:`predecessor_log_target` builds the predecessor target from the model's mean function,
  with the likelihood widened to the memory's resolution (:func:`widened_sigma`): a noise-free
  model would otherwise make ``p(s' | ψ)`` a spike no chain can find.
* :func:`sample_predecessors` (and the thin :class:`PredecessorSampler`, which warm-starts the
  step scale across calls and keeps acceptance statistics) start the chains near s' and use
  :func:`linearised_step` as the proposal's shape.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from lazyrl._validation import check_bool, check_int, check_positive, check_range, describe
from lazyrl.types import FloatArray

LogTarget = Callable[[FloatArray], FloatArray]
"""``log_target(points (m, d)) -> (m,)``: an unnormalised log-density, ``-inf`` off support."""

MeanFn = Callable[[FloatArray, FloatArray], FloatArray]
"""``mean_fn(obs (m, obs_dim), act (m, act_dim)) -> (m, obs_dim)``: the model's mean next state."""

ADAPT_RATE = 3.0
"""Robbins–Monro gain of :func:`adapt_log_scale` at the first burn-in iteration."""
ADAPT_DECAY = 1.0
"""The gain decays as ``(t + 1) ** -ADAPT_DECAY``."""


class MCMCResult(NamedTuple):
    """Output of :func:`metropolis_hastings`.

    Attributes
    ----------
    samples : (n_chains * n_keep, d) array
        Kept states, chain-major: row ``c * n_keep + k`` is chain ``c``'s ``k``-th kept state.
    log_prob : (n_chains * n_keep,) array
        ``log_target`` at the samples.
    accept_rate : float
        Acceptance rate after burn-in, with the frozen step.
    burn_accept_rate : float
        Acceptance rate during burn-in, while the step adapts (NaN without burn-in).
    step : (d,) array
        The frozen proposal standard deviation used after burn-in.
    scale : float
        ``step / initial step``: the factor the burn-in adaptation applied (1 without it).
    """

    samples: FloatArray
    log_prob: FloatArray
    accept_rate: float
    burn_accept_rate: float
    step: FloatArray
    scale: float


class MHStep(NamedTuple):
    """One transition of all chains (:func:`mh_step`)."""

    x: FloatArray
    log_p: FloatArray
    accepted: NDArray[np.bool_]
    accept_prob: FloatArray


def _evaluate(log_target: LogTarget, x: FloatArray) -> FloatArray:
    lp = np.asarray(log_target(x), dtype=np.float64)
    if lp.shape != (x.shape[0],):
        raise ValueError(f"log_target must return shape ({x.shape[0]},), got {lp.shape}")
    return np.fmax(lp, -np.inf)  # fmax drops NaN: NaN counts as zero density, never accepted


def mh_step(log_target: LogTarget, x: FloatArray, log_p: FloatArray, step: FloatArray | float,
            rng: np.random.Generator) -> MHStep:
    """One random-walk Metropolis transition for every chain at once (§4 of the paper).

    .. math:: ψ_c = ψ_k + \\text{step} ⊙ ε,\\quad ε ∼ N(0, I);\\qquad
              \\text{accept w.p. } \\min(1, π(ψ_c)/π(ψ_k))

    in log space (``log u < log π(ψ_c) − log π(ψ_k)`` with ``log u = −Exp(1)``).

    Parameters
    ----------
    log_target : callable
        Batched log-density, called once with all ``(c, d)`` proposals.
    x : (c, d) array
        Current states.
    log_p : (c,) array
        ``log_target(x)``.
    step : (d,) array
        Proposal standard deviation per coordinate.
    rng : numpy.random.Generator

    Returns
    -------
    MHStep
        ``x (c, d)``, ``log_p (c,)``, ``accepted (c,)`` and ``accept_prob (c,)``
        (``min(1, π(ψ_c)/π(ψ_k))``, the expected acceptance: a low-noise signal for adaptation).
    """
    x_new = np.array(x, dtype=np.float64)
    lp_new = np.array(log_p, dtype=np.float64)
    accepted, log_ratio = _transition(log_target, x_new, lp_new,
                                      step * rng.standard_normal(x_new.shape),
                                      -rng.standard_exponential(size=(x_new.shape[0],)))
    return MHStep(x_new, lp_new, accepted, np.exp(np.minimum(log_ratio, 0.0)))


def _transition(log_target: LogTarget, x: FloatArray, log_p: FloatArray, delta: FloatArray,
                log_u: FloatArray) -> tuple[NDArray[np.bool_], FloatArray]:
    """:func:`mh_step` with its random numbers given (the move ``delta`` and ``log u``).

    Updates ``x`` and ``log_p`` in place; returns ``accepted`` and the log acceptance ratio.
    """
    prop = x + delta
    lp_prop = _evaluate(log_target, prop)
    log_ratio = lp_prop - log_p  # log_p is finite (checked at the start), so never NaN
    accepted = log_u < log_ratio
    np.copyto(x, prop, where=accepted[:, None])
    np.copyto(log_p, lp_prop, where=accepted)
    return accepted, log_ratio


def adapt_log_scale(log_scale: float, accept_rate: float, iteration: int,
                    target_accept: tuple[float, float] = (0.2, 0.5),
                    rate: float = ADAPT_RATE, decay: float = ADAPT_DECAY) -> float:
    """Robbins–Monro update of the log step scale toward the middle of the acceptance band.

    .. math:: \\log λ_{t+1} = \\log λ_t + \\frac{\\text{rate}}{(t+1)^{\\text{decay}}}\\, e_t,
              \\qquad e_t = \\frac{α_t − α^*}{1 − α^*} \\text{ if } α_t > α^* \\text{ else }
              \\frac{α_t − α^*}{α^*}

    with ``α*`` the band's midpoint: the normalised error ``e_t ∈ [−1, 1]`` moves a far too
    small and a far too large step equally fast (DESIGN.md: "tuned during burn-in toward an
    acceptance rate of 0.2–0.5").
    """
    mid = 0.5 * (target_accept[0] + target_accept[1])
    err = (accept_rate - mid) / (1.0 - mid) if accept_rate > mid else (accept_rate - mid) / mid
    return log_scale + rate * (iteration + 1.0) ** (-decay) * err


def _check_band(target_accept: tuple[float, float]) -> tuple[float, float]:
    lo, hi = check_range(target_accept, "target_accept")
    if not hi < 1.0:
        raise ValueError(f"target_accept must be a range (low, high) with 0 < low <= high < 1, "
                         f"got {describe(target_accept)}")
    return lo, hi


def metropolis_hastings(log_target: LogTarget, init: ArrayLike, step: ArrayLike,
                        rng: np.random.Generator, *, n_burn: int = 20, n_keep: int = 5,
                        thin: int = 5, adapt: bool = True,
                        target_accept: tuple[float, float] = (0.2, 0.5)) -> MCMCResult:
    """Run ``c`` random-walk Metropolis chains as one array (§4; DOMAINS.md §8.12).

    ``n_burn`` burn-in steps (adapting one global scale of ``step`` when ``adapt``), then
    ``n_keep * thin`` steps with the step frozen, keeping every ``thin``-th state. ``log_target``
    is called ``1 + n_burn + n_keep * thin`` times, each with all ``c`` chains.

    Parameters
    ----------
    log_target : callable ``(m, d) -> (m,)``
        Unnormalised log-density; ``-inf`` (or NaN) where the density is zero.
    init : (c, d) array
        Starting states of the ``c`` chains, where ``log_target`` is finite.
    step : (d,) array or float
        Initial proposal standard deviation per coordinate (positive).
    rng : numpy.random.Generator
    n_burn, n_keep, thin : int
        Burn-in steps, kept states per chain, steps between kept states.
    adapt : bool
        Adapt the step scale during burn-in (:func:`adapt_log_scale`).
    target_accept : (low, high)
        Acceptance band the adaptation aims at (its middle).

    Returns
    -------
    MCMCResult

    Notes
    -----
    The adaptation is fed, at each burn-in step, the chains' mean acceptance probability
    ``min(1, π(ψ_c)/π(ψ_k))`` rather than the accept/reject outcomes: the same expectation with
    far less noise at 4 chains. With 4 chains and 20 burn-in steps it brought the kept
    acceptance into 0.2–0.5 in about 95 % of seeds from initial steps 100× too small or too
    large (tests/planning/test_mcmc.py).
    """
    if not isinstance(rng, np.random.Generator):
        raise TypeError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
    x = np.array(init, dtype=np.float64)
    if x.ndim != 2 or x.shape[0] == 0 or x.shape[1] == 0:
        raise ValueError(f"init must be a non-empty (n_chains, d) array, got shape {x.shape}")
    if not np.all(np.isfinite(x)):
        raise ValueError("init must be finite")
    c, d = x.shape
    st = np.broadcast_to(np.asarray(step, dtype=np.float64), (d,)).copy()
    if not np.all(np.isfinite(st)) or np.any(st <= 0):
        raise ValueError(f"step must be positive and finite, got {st.tolist()}")
    n_burn = check_int(n_burn, "n_burn", low=0)
    n_keep = check_int(n_keep, "n_keep", low=1)
    thin = check_int(thin, "thin", low=1)
    adapt = check_bool(adapt, "adapt")
    band = _check_band(target_accept)

    lp = _evaluate(log_target, x)
    if not np.all(np.isfinite(lp)):
        bad = np.flatnonzero(~np.isfinite(lp))
        raise ValueError(f"init must lie where log_target is finite; rows {bad.tolist()} "
                         f"give {lp[bad].tolist()}")
    # all random numbers in two calls (numpy call overhead dominates at a few chains)
    n_steps = n_burn + n_keep * thin
    eps = rng.standard_normal((n_steps, c, d))
    log_u = -rng.standard_exponential((n_steps, c))
    log_scale, acc_burn = 0.0, 0
    for t in range(n_burn):
        acc, log_ratio = _transition(log_target, x, lp, st * math.exp(log_scale) * eps[t],
                                     log_u[t])
        acc_burn += int(np.count_nonzero(acc))
        if adapt:
            prob = float(np.add.reduce(np.exp(np.minimum(log_ratio, 0.0)))) / c
            log_scale = adapt_log_scale(log_scale, prob, t, band)
    frozen = st * math.exp(log_scale)
    kept = np.empty((c, n_keep, d))
    kept_lp = np.empty((c, n_keep))
    acc_keep, t = 0, n_burn
    for k in range(n_keep):
        for _ in range(thin):
            acc, _ = _transition(log_target, x, lp, frozen * eps[t], log_u[t])
            acc_keep += int(np.count_nonzero(acc))
            t += 1
        kept[:, k] = x
        kept_lp[:, k] = lp
    return MCMCResult(
        samples=kept.reshape(c * n_keep, d),
        log_prob=kept_lp.reshape(c * n_keep),
        accept_rate=acc_keep / (c * n_keep * thin),
        burn_accept_rate=acc_burn / (c * n_burn) if n_burn else math.nan,
        step=frozen,
        scale=math.exp(log_scale),
    )


# ---------------------------------------------------------------------- predecessors
def _vector(value: ArrayLike, size: int, name: str, positive: bool = False) -> FloatArray:
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be numeric, got {value!r}") from exc
    arr = np.broadcast_to(arr, (size,)).copy() if arr.ndim == 0 else arr
    if arr.shape != (size,):
        raise ValueError(f"{name} must have shape ({size},), got {arr.shape}")
    if not np.all(np.isfinite(arr)) or (positive and np.any(arr <= 0)):
        kind = "positive and finite" if positive else "finite"
        raise ValueError(f"{name} must be {kind}, got {arr.tolist()}")
    return arr


def _box(act_low: ArrayLike, act_high: ArrayLike) -> tuple[FloatArray, FloatArray]:
    low = np.atleast_1d(np.asarray(act_low, dtype=np.float64))
    high = _vector(act_high, low.size, "act_high")
    low = _vector(low, low.size, "act_low")
    if np.any(high <= low):
        raise ValueError(f"act_high must exceed act_low, got [{low.tolist()}, {high.tolist()}]")
    return low, high


def widened_sigma(model_sigma: ArrayLike, tau: float, ranges: ArrayLike) -> FloatArray:
    """The sampler's likelihood standard deviation ``max(σ̂_i, τ · range_i)`` (DOMAINS.md §8.12).

    Predecessors matter at the resolution of the Q memory (kernel width τ in unit-box units),
    and a noise-free model's ``σ̂ ≈ 0`` would make the likelihood a spike (DESIGN.md).

    Parameters
    ----------
    model_sigma : (obs_dim,) array
        The model's learned noise standard deviation per next-state node (≥ 0).
    tau : float
        Kernel width in unit-box units (DOMAINS.md §8.9: 0.1).
    ranges : (obs_dim,) array
        Width of each observation's ``scale_bounds``.
    """
    rng_ = np.atleast_1d(np.asarray(ranges, dtype=np.float64))
    r = _vector(rng_, rng_.size, "ranges", positive=True)
    s = _vector(model_sigma, r.size, "model_sigma")
    if np.any(s < 0):
        raise ValueError(f"model_sigma must be >= 0, got {s.tolist()}")
    return np.maximum(s, check_positive(tau, "tau") * r)


def predecessor_log_target(s_target: ArrayLike, mean_fn: MeanFn, sigma: ArrayLike,
                           prior_mean: ArrayLike, prior_std: ArrayLike, act_low: ArrayLike,
                           act_high: ArrayLike, obs_dim: int | None = None) -> LogTarget:
    """Build ``log π(ψ) = log p(s' | ψ) + log p(ψ)`` for predecessors ψ = (s, a) of ``s_target``.

    .. math:: \\log π(ψ) = \\sum_i \\log N(s'_i; μ_i(ψ), σ_i^2)
              + \\sum_j \\log N(s_j; m_j, v_j^2) + \\log 1[a ∈ \\text{box}] + \\text{const}

    Parameters
    ----------
    s_target : (obs_dim,) array
        The state whose predecessors are wanted.
    mean_fn : callable ``(obs (m, obs_dim), act (m, act_dim)) -> (m, obs_dim)``
        The model's mean next state (the DPN's ``mean_next(...).next_obs``). It only ever sees
        actions inside the box (out-of-box rows are evaluated at the clipped action and then
        given zero density).
    sigma : (obs_dim,) array
        Likelihood standard deviation, widened (:func:`widened_sigma`).
    prior_mean, prior_std : (obs_dim,) arrays
        The running Gaussian over states (DESIGN.md ``PickRandomPsi``).
    act_low, act_high : (act_dim,) arrays
        The action box; the action prior is uniform on it (π = 0 outside, DOMAINS.md §6.5).
    obs_dim : int, optional
        Defaults to ``len(s_target)``.

    Returns
    -------
    callable ``(m, obs_dim + act_dim) -> (m,)``
        ``log p(s' | ψ) + log p(ψ)`` with every constant: the log posterior up to
        ``log p(s')`` (constants do not matter to Metropolis–Hastings).

    Notes
    -----
    The paper's §4 target ``p(ψ | s) ∝ p(s | ψ) p(ψ)``; DOMAINS.md §6.5.
    """
    s_t = np.atleast_1d(np.asarray(s_target, dtype=np.float64))
    od = s_t.size if obs_dim is None else check_int(obs_dim, "obs_dim", low=1)
    s_t = _vector(s_t, od, "s_target")
    sig = _vector(sigma, od, "sigma", positive=True)
    m0 = _vector(prior_mean, od, "prior_mean")
    sd0 = _vector(prior_std, od, "prior_std", positive=True)
    low, high = _box(act_low, act_high)
    d = od + low.size
    inv_sig, inv_sd0 = 1.0 / sig, 1.0 / sd0
    one_action = low.size == 1
    const = float(-np.log(sig).sum() - np.log(sd0).sum() - od * math.log(2.0 * math.pi)
                  - np.log(high - low).sum())

    def log_target(psi: FloatArray) -> FloatArray:
        psi = np.asarray(psi, dtype=np.float64)
        if psi.ndim != 2 or psi.shape[1] != d:
            raise ValueError(f"psi must be a (m, {d}) array, got shape {psi.shape}")
        s, a = psi[:, :od], psi[:, od:]
        a_in = np.minimum(np.maximum(a, low), high)
        moved = a_in != a
        outside = moved.ravel() if one_action else np.logical_or.reduce(moved, axis=1)
        mu = np.asarray(mean_fn(s, a_in), dtype=np.float64)
        if mu.shape != (psi.shape[0], od):
            raise ValueError(f"mean_fn must return shape ({psi.shape[0]}, {od}), got {mu.shape}")
        zl = (s_t - mu) * inv_sig
        zp = (s - m0) * inv_sd0  # same shape as zl: one reduction for both terms
        lp = const - 0.5 * np.add.reduce(zl * zl + zp * zp, axis=1)
        lp[outside] = -np.inf
        return lp

    return log_target


def linearised_step(s_target: ArrayLike, mean_fn: MeanFn, sigma: ArrayLike,
                    prior_std: ArrayLike, act_low: ArrayLike, act_high: ArrayLike,
                    rel_h: float = 1e-4) -> FloatArray:
    """Proposal shape: each coordinate's conditional posterior std under the linearised model.

    The widened σ lives in next-state units; the proposal moves ψ = (s, a). With the model
    linearised at ``ψ₀ = (s_target, box centre)``, ``μ(ψ) ≈ μ(ψ₀) + J (ψ − ψ₀)``, the target's
    precision along coordinate j is ``Σ_i J_ij² / σ_i² + 1 / v_j²`` (``v_j`` the prior std:
    ``prior_std`` for states, ``range / √12`` for the uniform actions), and

    .. math:: \\text{step}_j = \\Big(\\sum_i J_{ij}^2 / σ_i^2 + 1 / v_j^2\\Big)^{-1/2}

    is the widened σ mapped into ψ's units (for a near-identity transition it is ≈ σ on the
    state coordinates; for an action, the change that moves the outcome by about σ). J comes
    from forward differences in one batched ``mean_fn`` call of ``d + 1`` rows (steps
    ``rel_h`` × the coordinate's prior scale). Non-finite entries fall back to the prior scale.

    Returns
    -------
    (obs_dim + act_dim,) array
    """
    s_t = np.atleast_1d(np.asarray(s_target, dtype=np.float64))
    od = s_t.size
    s_t = _vector(s_t, od, "s_target")
    sig = _vector(sigma, od, "sigma", positive=True)
    sd0 = _vector(prior_std, od, "prior_std", positive=True)
    low, high = _box(act_low, act_high)
    scale = np.concatenate([sd0, (high - low) / math.sqrt(12.0)])
    d = scale.size
    h = rel_h * scale
    psi0 = np.concatenate([s_t, 0.5 * (low + high)])
    rows = np.vstack([psi0, psi0 + np.diag(h)])
    mu = np.asarray(mean_fn(rows[:, :od], rows[:, od:]), dtype=np.float64)
    if mu.shape != (d + 1, od):
        raise ValueError(f"mean_fn must return shape ({d + 1}, {od}), got {mu.shape}")
    jac = (mu[1:] - mu[0]) / h[:, None]  # (d, od): row j = ∂μ/∂ψ_j
    with np.errstate(invalid="ignore", over="ignore"):
        prec = np.sum((jac / sig) ** 2, axis=1) + scale**-2.0
        step = prec**-0.5
    return np.where(np.isfinite(step) & (step > 0), step, scale)


def sample_predecessors(s: ArrayLike, mean_fn: MeanFn, sigma: ArrayLike, prior_mean: ArrayLike,
                        prior_std: ArrayLike, act_low: ArrayLike, act_high: ArrayLike,
                        rng: np.random.Generator, n_chains: int = 4, *, n_burn: int = 20,
                        n_keep: int = 5, thin: int = 5, step: ArrayLike | None = None,
                        step_scale: float = 1.0, init_noise: float = 0.05, adapt: bool = True,
                        target_accept: tuple[float, float] = (0.2, 0.5)) -> MCMCResult:
    """Likely predecessors ψ = (s, a) of the state ``s`` (the paper's ``UseMCMCForPsi``, §4).

    Chains start at ``(s + N(0, (init_noise · prior_std)²), a ∼ U(box))`` (DOMAINS.md §6.5:
    "nearby s with Gaussian noise"); the proposal is ``step_scale · step`` with ``step``
    defaulting to :func:`linearised_step` (the widened σ in ψ units — not 0.1σ, which accepted
    94 % and did not move); :func:`metropolis_hastings` does the rest. The defaults give
    DOMAINS.md §8.12's 20 predecessors from 4 chains (20 burn-in steps, every 5th state, 5 per
    chain), costing ``1 + n_burn + n_keep·thin`` batched ``mean_fn`` calls plus one for the
    step.

    Parameters
    ----------
    s : (obs_dim,) array
    mean_fn, sigma, prior_mean, prior_std, act_low, act_high
        As in :func:`predecessor_log_target`.
    rng : numpy.random.Generator
    n_chains : int
    n_burn, n_keep, thin, adapt, target_accept
        As in :func:`metropolis_hastings`.
    step : (obs_dim + act_dim,) array, optional
        Initial proposal std; default :func:`linearised_step`.
    step_scale : float
        Multiplies the initial step (the warm start of :class:`PredecessorSampler`).
    init_noise : float
        Start noise in units of ``prior_std``.

    Returns
    -------
    MCMCResult
        ``samples (n_chains · n_keep, obs_dim + act_dim)``: states in the first ``obs_dim``
        columns, actions (always inside the box) in the rest, in the units of ``s`` and of
        the box (scale them before keying a :class:`~lazyrl.planning.queue.CellQueue`).
    """
    if not isinstance(rng, np.random.Generator):
        raise TypeError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
    s_t = np.atleast_1d(np.asarray(s, dtype=np.float64))
    od = s_t.size
    sd0 = _vector(prior_std, od, "prior_std", positive=True)
    low, high = _box(act_low, act_high)
    n_chains = check_int(n_chains, "n_chains", low=1)
    step_scale = check_positive(step_scale, "step_scale")
    init_noise = check_positive(init_noise, "init_noise", allow_zero=True)
    log_target = predecessor_log_target(s_t, mean_fn, sigma, prior_mean, sd0, low, high, od)
    if step is None:
        st = linearised_step(s_t, mean_fn, sigma, sd0, low, high)
    else:
        st = _vector(step, od + low.size, "step", positive=True)
    init = np.concatenate([s_t + init_noise * sd0 * rng.standard_normal((n_chains, od)),
                           rng.uniform(low, high, size=(n_chains, low.size))], axis=1)
    step_ok = bool(np.all(np.isfinite(st)) and np.all(st > 0))
    lp0 = _evaluate(log_target, init) if step_ok else np.full(n_chains, -np.inf)
    if not np.all(np.isfinite(lp0)):
        # A model fitted to a handful of extreme transitions can predict so far from the
        # target that the likelihood underflows to zero at a start point (or make the
        # linearised step infinite): the chains cannot start. Their start points — the
        # target plus noise, uniform actions — stand in for the samples, none accepted.
        n_keep = check_int(n_keep, "n_keep", low=1)
        return MCMCResult(np.repeat(init, n_keep, axis=0), np.repeat(lp0, n_keep), 0.0,
                          math.nan, np.where(np.isfinite(st) & (st > 0), st, 1.0), 1.0)
    return metropolis_hastings(log_target, init, step_scale * st, rng, n_burn=n_burn,
                               n_keep=n_keep, thin=thin, adapt=adapt,
                               target_accept=target_accept)


class PredecessorSampler:
    """Stateful wrapper of :func:`sample_predecessors`: warm-started step, acceptance statistics.

    The step scale adapted in one call starts the next one (the model and the target change
    slowly between real steps), so later burn-ins start near the band. Each call's kept
    samples still come from a frozen kernel.

    Parameters
    ----------
    n_chains, n_burn, n_keep, thin, init_noise, adapt, target_accept
        As in :func:`sample_predecessors` (DOMAINS.md §8.12 defaults).
    warm_start : bool
        Carry the adapted step scale over to the next call.

    Attributes
    ----------
    step_scale_ : float
        The multiplier of :func:`linearised_step` the next call starts from.
    n_calls_ : int
        Calls since construction or :meth:`reset_stats`.
    accept_rate_ : float
        Mean post-burn-in acceptance rate over those calls (NaN before the first).
    """

    def __init__(self, n_chains: int = 4, n_burn: int = 20, n_keep: int = 5, thin: int = 5,
                 init_noise: float = 0.05, adapt: bool = True,
                 target_accept: tuple[float, float] = (0.2, 0.5),
                 warm_start: bool = True) -> None:
        self.n_chains = check_int(n_chains, "n_chains", low=1)
        self.n_burn = check_int(n_burn, "n_burn", low=0)
        self.n_keep = check_int(n_keep, "n_keep", low=1)
        self.thin = check_int(thin, "thin", low=1)
        self.init_noise = check_positive(init_noise, "init_noise", allow_zero=True)
        self.adapt = check_bool(adapt, "adapt")
        self.target_accept = _check_band(target_accept)
        self.warm_start = check_bool(warm_start, "warm_start")
        self.step_scale_ = 1.0
        self.reset_stats()

    def reset_stats(self) -> None:
        """Restart the acceptance statistics (e.g. at the start of a trial)."""
        self.n_calls_ = 0
        self._acc_sum = 0.0

    @property
    def accept_rate_(self) -> float:
        return self._acc_sum / self.n_calls_ if self.n_calls_ else math.nan

    def sample(self, s: ArrayLike, mean_fn: MeanFn, sigma: ArrayLike, prior_mean: ArrayLike,
               prior_std: ArrayLike, act_low: ArrayLike, act_high: ArrayLike,
               rng: np.random.Generator) -> MCMCResult:
        """Predecessors of ``s``; arguments as in :func:`sample_predecessors`."""
        res = sample_predecessors(
            s, mean_fn, sigma, prior_mean, prior_std, act_low, act_high, rng, self.n_chains,
            n_burn=self.n_burn, n_keep=self.n_keep, thin=self.thin,
            step_scale=self.step_scale_, init_noise=self.init_noise, adapt=self.adapt,
            target_accept=self.target_accept)
        if self.warm_start and self.adapt and self.n_burn:
            # keep the scale within a sane range so one odd call cannot wreck the next
            self.step_scale_ = float(np.clip(self.step_scale_ * res.scale, 1e-3, 1e3))
        self.n_calls_ += 1
        self._acc_sum += res.accept_rate
        return res
