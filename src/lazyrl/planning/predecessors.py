"""Likely predecessors of a state: the paper's ``UseMCMCForPsi`` (paper §4).

The paper's ``update-priorities`` scores ``W = PickRandomPsi(NumStates) ∪
UseMCMCForPsi(state)``; this module is the second part. The predecessors ψ = (s, a) of a
state s' are drawn from the posterior

.. math:: π(ψ) = p(ψ | s') ∝ p(s' | ψ)\\, p(ψ)

with the model's Gaussian likelihood widened to the memory's resolution
(:func:`widened_sigma`: a noise-free model would otherwise make ``p(s' | ψ)`` a spike no
chain can find), the running Gaussian on states and the uniform action box as the prior.
The density is written once (:func:`predecessor_log_target`), the sampler is the generic
:mod:`lazyrl.planning.mcmc`, the linearised posterior is :mod:`lazyrl.planning.linearised`.
:class:`Predecessors`, what the prioritized planner holds, has two methods:

* ``"mcmc"``: the paper's random-walk Metropolis, one :func:`sample_predecessors` run per
  target (chains started near the target, the step warm-started across calls by a
  :class:`PredecessorSampler`; about 46 batched model calls a run);
* ``"linear"`` (default): exact draws from the posterior of the model linearised at the
  targets (one batched model call for all targets, exact for linear-Gaussian nodes),
  optionally refined by ``mh_steps`` Metropolis steps of the exact target for all chains as
  one array: they start where the posterior is, so a few steps suffice.

See ``docs/design.md §6.8``.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike

from lazyrl._validation import check_bool, check_choice, check_int, check_positive
from lazyrl.planning.linearised import (
    MeanFn,
    action_box,
    as_vector,
    linearised_predecessors,
    linearised_step,
)
from lazyrl.planning.mcmc import (
    AcceptanceStats,
    LogTarget,
    MCMCResult,
    check_accept_band,
    log_density,
    metropolis_hastings,
)
from lazyrl.types import FloatArray

PREDECESSOR_METHODS = ("linear", "mcmc")
"""How predecessors are drawn (module docstring)."""


def widened_sigma(model_sigma: ArrayLike, tau: float, ranges: ArrayLike) -> FloatArray:
    """The likelihood standard deviation ``max(σ̂_i, τ · range_i)`` of predecessor sampling.

    Predecessors matter at the resolution of the Q memory (kernel width τ in unit-box units),
    and a noise-free model's ``σ̂ ≈ 0`` would make the likelihood a spike.

    Parameters
    ----------
    model_sigma : (obs_dim,) array
        The model's learned noise standard deviation per next-state node (≥ 0).
    tau : float
        Kernel width in unit-box units.
    ranges : (obs_dim,) array
        Width of each observation's ``scale_bounds``.
    """
    rng_ = np.atleast_1d(np.asarray(ranges, dtype=np.float64))
    r = as_vector(rng_, rng_.size, "ranges", positive=True)
    s = as_vector(model_sigma, r.size, "model_sigma")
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
    s_target : (obs_dim,) or (m, obs_dim) array
        The state whose predecessors are wanted, or one target per row of the ψ the density
        is evaluated at (many chains with different targets as one array).
    mean_fn : callable ``(obs (m, obs_dim), act (m, act_dim)) -> (m, obs_dim)``
        The model's mean next state (the DPN's ``mean_next(...).next_obs``). It only ever sees
        actions inside the box (out-of-box rows are evaluated at the clipped action and then
        given zero density).
    sigma : (obs_dim,) array
        Likelihood standard deviation, widened (:func:`widened_sigma`).
    prior_mean, prior_std : (obs_dim,) arrays
        The running Gaussian over states (the paper's ``PickRandomPsi``).
    act_low, act_high : (act_dim,) arrays
        The action box; the action prior is uniform on it (π = 0 outside).
    obs_dim : int, optional
        Defaults to ``s_target``'s last dimension.

    Returns
    -------
    callable ``(m, obs_dim + act_dim) -> (m,)``
        ``log p(s' | ψ) + log p(ψ)`` with every constant: the log posterior up to
        ``log p(s')`` (constants do not matter to Metropolis–Hastings).
    """
    s_t = np.atleast_1d(np.asarray(s_target, dtype=np.float64))
    od = s_t.shape[-1] if obs_dim is None else check_int(obs_dim, "obs_dim", low=1)
    if s_t.ndim == 1:
        s_t = as_vector(s_t, od, "s_target")
    elif s_t.ndim != 2 or s_t.shape[1] != od or not np.all(np.isfinite(s_t)):
        raise ValueError(f"s_target must be a finite ({od},) or (m, {od}) array, got shape "
                         f"{s_t.shape}")
    sig = as_vector(sigma, od, "sigma", positive=True)
    m0 = as_vector(prior_mean, od, "prior_mean")
    sd0 = as_vector(prior_std, od, "prior_std", positive=True)
    low, high = action_box(act_low, act_high)
    d = od + low.size
    rows = s_t.shape[0] if s_t.ndim == 2 else None
    inv_sig, inv_sd0 = 1.0 / sig, 1.0 / sd0
    one_action = low.size == 1
    const = float(-np.log(sig).sum() - np.log(sd0).sum() - od * math.log(2.0 * math.pi)
                  - np.log(high - low).sum())

    def log_target(psi: FloatArray) -> FloatArray:
        psi = np.asarray(psi, dtype=np.float64)
        if psi.ndim != 2 or psi.shape[1] != d or rows not in (None, psi.shape[0]):
            raise ValueError(f"psi must be a ({rows or 'm'}, {d}) array, got shape {psi.shape}")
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


def sample_predecessors(s: ArrayLike, mean_fn: MeanFn, sigma: ArrayLike, prior_mean: ArrayLike,
                        prior_std: ArrayLike, act_low: ArrayLike, act_high: ArrayLike,
                        rng: np.random.Generator, n_chains: int = 4, *, n_burn: int = 20,
                        n_keep: int = 5, thin: int = 5, step: ArrayLike | None = None,
                        step_scale: float = 1.0, init_noise: float = 0.05, adapt: bool = True,
                        target_accept: tuple[float, float] = (0.2, 0.5)) -> MCMCResult:
    """Likely predecessors ψ = (s, a) of the state ``s`` by Metropolis–Hastings (paper §4).

    Chains start at ``(s + N(0, (init_noise · prior_std)²), a ∼ U(box))`` (the paper's
    "initial sample nearby s with Gaussian noise"); the proposal is ``step_scale · step``
    with ``step`` defaulting to :func:`~lazyrl.planning.linearised.linearised_step` (the
    widened σ in ψ units — not 0.1σ, which accepted 94 % and did not move);
    :func:`~lazyrl.planning.mcmc.metropolis_hastings` does the rest. The defaults give 20
    predecessors from 4 chains (20 burn-in steps, every 5th state, 5 per chain), costing
    ``1 + n_burn + n_keep·thin`` batched ``mean_fn`` calls plus one for the step.

    Parameters
    ----------
    s : (obs_dim,) array
    mean_fn, sigma, prior_mean, prior_std, act_low, act_high
        As in :func:`predecessor_log_target`.
    rng : numpy.random.Generator
    n_chains : int
    n_burn, n_keep, thin, adapt, target_accept
        As in :func:`~lazyrl.planning.mcmc.metropolis_hastings`.
    step : (obs_dim + act_dim,) array, optional
        Initial proposal std; default :func:`~lazyrl.planning.linearised.linearised_step`.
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
    sd0 = as_vector(prior_std, od, "prior_std", positive=True)
    low, high = action_box(act_low, act_high)
    n_chains = check_int(n_chains, "n_chains", low=1)
    step_scale = check_positive(step_scale, "step_scale")
    init_noise = check_positive(init_noise, "init_noise", allow_zero=True)
    log_target = predecessor_log_target(s_t, mean_fn, sigma, prior_mean, sd0, low, high, od)
    if step is None:
        st = linearised_step(s_t, mean_fn, sigma, sd0, low, high)
    else:
        st = as_vector(step, od + low.size, "step", positive=True)
    init = np.concatenate([s_t + init_noise * sd0 * rng.standard_normal((n_chains, od)),
                           rng.uniform(low, high, size=(n_chains, low.size))], axis=1)
    step_ok = bool(np.all(np.isfinite(st)) and np.all(st > 0))
    lp0 = log_density(log_target, init) if step_ok else np.full(n_chains, -np.inf)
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


class PredecessorSampler(AcceptanceStats):
    """Stateful wrapper of :func:`sample_predecessors`: warm-started step, acceptance statistics.

    The step scale adapted in one call starts the next one (the model and the target change
    slowly between real steps), so later burn-ins start near the band. Each call's kept
    samples still come from a frozen kernel.

    Parameters
    ----------
    n_chains, n_burn, n_keep, thin, init_noise, adapt, target_accept
        As in :func:`sample_predecessors` (defaults 4, 20, 5, 5, 0.05, True, (0.2, 0.5)).
    warm_start : bool
        Carry the adapted step scale over to the next call.

    Attributes
    ----------
    step_scale_ : float
        The multiplier of the linearised step the next call starts from.
    n_calls_, accept_sum_, accept_rate_
        Calls, and their post-burn-in acceptance rates (:class:`AcceptanceStats`).
    """

    def __init__(self, n_chains: int = 4, n_burn: int = 20, n_keep: int = 5, thin: int = 5,
                 init_noise: float = 0.05, adapt: bool = True,
                 target_accept: tuple[float, float] = (0.2, 0.5),
                 warm_start: bool = True) -> None:
        super().__init__()
        self.n_chains = check_int(n_chains, "n_chains", low=1)
        self.n_burn = check_int(n_burn, "n_burn", low=0)
        self.n_keep = check_int(n_keep, "n_keep", low=1)
        self.thin = check_int(thin, "thin", low=1)
        self.init_noise = check_positive(init_noise, "init_noise", allow_zero=True)
        self.adapt = check_bool(adapt, "adapt")
        self.target_accept = check_accept_band(target_accept)
        self.warm_start = check_bool(warm_start, "warm_start")
        self.step_scale_ = 1.0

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
        self._record(res.accept_rate)
        return res


class _Inputs(NamedTuple):
    """What every predecessor draw is given, as arrays (:func:`predecessor_log_target`)."""

    mean_fn: MeanFn
    sigma: FloatArray
    prior_mean: FloatArray
    prior_std: FloatArray
    act_low: FloatArray
    act_high: FloatArray


class Predecessors(AcceptanceStats):
    """``UseMCMCForPsi`` (paper §4): likely predecessors of a batch of states.

    Parameters
    ----------
    method : {"linear", "mcmc"}
        See the module docstring (default ``"linear"``).
    n_chains : int
        Chains per target for ``"mcmc"`` (default 4).
    mh_steps : int
        Metropolis refinement steps after the linearised draws (``"linear"`` only; default
        0 = none).
    n_burn, thin : int
        Burn-in and thinning of the ``"mcmc"`` sampler (defaults 20, 5).

    Attributes
    ----------
    n_calls_, accept_sum_, accept_rate_
        Sampler runs and their acceptance rates (:class:`AcceptanceStats`).
    """

    def __init__(self, method: str = "linear", n_chains: int = 4, mh_steps: int = 0,
                 n_burn: int = 20, thin: int = 5) -> None:
        super().__init__()
        # named as ModelBasedAgent's parameters, which pass straight through
        self.method = check_choice(method, "predecessors", PREDECESSOR_METHODS)
        self.n_chains = check_int(n_chains, "mcmc_chains", low=1)
        self.mh_steps = check_int(mh_steps, "mh_steps", low=0)
        self.n_burn = check_int(n_burn, "n_burn", low=0)
        self.thin = check_int(thin, "thin", low=1)
        self._samplers: dict[int, PredecessorSampler] = {}

    def sample(self, targets: ArrayLike, n_total: int, mean_fn: MeanFn, sigma: ArrayLike,
               prior_mean: ArrayLike, prior_std: ArrayLike, act_low: ArrayLike,
               act_high: ArrayLike, rng: np.random.Generator) -> tuple[FloatArray, FloatArray]:
        """About ``n_total`` predecessors spread over the ``b`` targets (at least one each).

        Parameters
        ----------
        targets : (b, obs_dim) array
        n_total : int
        mean_fn, sigma, prior_mean, prior_std, act_low, act_high
            As in :func:`predecessor_log_target`.
        rng : numpy.random.Generator

        Returns
        -------
        obs : (r, obs_dim) array
        act : (r, act_dim) array
        """
        t = np.atleast_2d(np.asarray(targets, dtype=np.float64))
        per = max(1, int(n_total) // t.shape[0])
        sig = np.asarray(sigma, dtype=np.float64)
        mean0 = np.asarray(prior_mean, dtype=np.float64)
        std0 = np.asarray(prior_std, dtype=np.float64)
        lo = np.asarray(act_low, dtype=np.float64).reshape(-1)
        hi = np.asarray(act_high, dtype=np.float64).reshape(-1)
        args = _Inputs(mean_fn, sig, mean0, std0, lo, hi)
        if self.method == "mcmc":
            psi = self._by_chains(t, per, args, rng)
        else:
            psi = self._by_linearisation(t, per, args, rng)
        od = t.shape[1]
        return psi[:, :od], psi[:, od:]

    def _by_chains(self, t: FloatArray, per: int, args: _Inputs,
                   rng: np.random.Generator) -> FloatArray:
        """The paper's method: one warm-started Metropolis run per target."""
        keep = max(1, per // self.n_chains)
        if keep not in self._samplers:  # one warm-started sampler per sample count
            self._samplers[keep] = PredecessorSampler(
                n_chains=self.n_chains, n_burn=self.n_burn, n_keep=keep, thin=self.thin)
        sampler = self._samplers[keep]
        out = []
        for row in t:
            res = sampler.sample(row, *args, rng)
            out.append(res.samples)
            self._record(res.accept_rate)
        return np.concatenate(out)

    def _by_linearisation(self, t: FloatArray, per: int, args: _Inputs,
                          rng: np.random.Generator) -> FloatArray:
        """Exact draws of the linearised posterior, then ``mh_steps`` Metropolis steps of the
        exact one (all targets' chains as one array)."""
        draws = linearised_predecessors(t, *args, per, rng)
        psi = np.concatenate([draws.obs, draws.act], axis=1)
        if self.mh_steps == 0:
            return psi
        log_target = predecessor_log_target(np.repeat(t, per, axis=0), *args)
        res = metropolis_hastings(log_target, psi, draws.post_std, rng,
                                  n_burn=self.mh_steps - 1, n_keep=1, thin=1)
        n_b = self.mh_steps - 1
        burn = 0.0 if n_b == 0 else res.burn_accept_rate * n_b
        self._record((burn + res.accept_rate) / self.mh_steps)
        return res.samples


__all__ = [
    "PREDECESSOR_METHODS",
    "PredecessorSampler",
    "Predecessors",
    "predecessor_log_target",
    "sample_predecessors",
    "widened_sigma",
]
