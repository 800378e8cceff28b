"""Candidate ψ for planning: random draws and likely predecessors (paper §4; DOMAINS.md §8.12).

The paper's ``update-priorities`` evaluates the priority of ``W = PickRandomPsi(NumStates) ∪
UseMCMCForPsi(state)``:

* :class:`RandomCandidates` — each state attribute from a Gaussian with its running mean and
  variance (:class:`RunningGaussian`), mixed with draws uniform over the env's
  ``scale_bounds`` (so planning reaches the walls the model knows before the agent hits
  them), the action uniform over its box. Dyna's candidates and the fallback of an empty queue.
* :class:`Predecessors` — ψ whose outcome is likely the given state, from the posterior
  ``π(ψ) ∝ p(s | ψ) p(ψ)`` with the likelihood widened to the memory's resolution
  (:func:`lazyrl.planning.mcmc.widened_sigma`). Two methods:

  - ``"mcmc"``: the paper's random-walk Metropolis, one :class:`~lazyrl.planning.mcmc.
    PredecessorSampler` run per target (chains started near the target; ~46 batched model
    calls a run);
  - ``"linear"`` (default): :func:`linearised_predecessors`, exact draws from the posterior
    of the model linearised at the target (one batched model call for all targets, exact for
    the linear-Gaussian domains), optionally refined by ``mh_steps`` Metropolis steps of the
    exact target run for all targets' chains as one array — the chains then start where the
    posterior is, so a few steps suffice where the paper's chains need a long burn-in.
"""

from __future__ import annotations

import math
from typing import Any, cast

import numpy as np
from numpy.typing import ArrayLike, NDArray

from lazyrl._validation import check_choice, check_int, check_positive, check_real
from lazyrl.planning.mcmc import PredecessorSampler, metropolis_hastings
from lazyrl.types import FloatArray

PREDECESSOR_METHODS = ("linear", "mcmc")
"""How predecessors are drawn (module docstring)."""


class RunningGaussian:
    """Running per-coordinate mean and variance (Welford), the paper's random-state prior (§4).

    Parameters
    ----------
    low, high : (n,) arrays
        The scale box: before two observations the Gaussian is the box's centre and
        ``range/√12`` (the uniform's standard deviation); the std never drops below
        ``floor · range``.
    floor : float
    """

    def __init__(self, low: ArrayLike, high: ArrayLike, floor: float = 0.01) -> None:
        self.low = np.asarray(low, dtype=np.float64).reshape(-1)
        self.high = np.asarray(high, dtype=np.float64).reshape(-1)
        self.range = self.high - self.low
        self.floor = check_positive(floor, "floor", allow_zero=True)
        self.n_ = 0
        self._mean = 0.5 * (self.low + self.high)
        self._m2 = np.zeros_like(self._mean)

    def observe(self, x: ArrayLike) -> None:
        """Add one observation ``(n,)``."""
        v = np.asarray(x, dtype=np.float64).reshape(-1)
        self.n_ += 1
        if self.n_ == 1:
            self._mean = v.copy()
            return
        d = v - self._mean
        self._mean = self._mean + d / self.n_
        self._m2 = self._m2 + d * (v - self._mean)

    @property
    def mean(self) -> FloatArray:
        """Running mean ``(n,)`` (the box centre before any observation)."""
        return self._mean.copy()

    @property
    def std(self) -> FloatArray:
        """Running standard deviation ``(n,)``, floored."""
        if self.n_ < 2:
            return self.range / math.sqrt(12.0)
        out: FloatArray = np.maximum(np.sqrt(self._m2 / (self.n_ - 1)), self.floor * self.range)
        return out


class RandomCandidates:
    """``PickRandomPsi`` mixed with uniform draws over the scale box (DOMAINS.md §8.12).

    Parameters
    ----------
    obs_low, obs_high : (obs_dim,) arrays
        The env's ``scale_bounds`` (the uniform part, and the Gaussian's start).
    act_low, act_high : (act_dim,) arrays
        The action box (actions are always uniform on it).
    uniform_fraction : float
        Share of draws uniform over the scale box (DOMAINS.md §8.12: half).
    """

    def __init__(self, obs_low: ArrayLike, obs_high: ArrayLike, act_low: ArrayLike,
                 act_high: ArrayLike, uniform_fraction: float = 0.5) -> None:
        self.states = RunningGaussian(obs_low, obs_high)
        self.act_low = np.asarray(act_low, dtype=np.float64).reshape(-1)
        self.act_high = np.asarray(act_high, dtype=np.float64).reshape(-1)
        self.uniform_fraction = check_real(uniform_fraction, "uniform_fraction", low=0.0,
                                           high=1.0)

    def observe(self, obs: ArrayLike) -> None:
        """Feed a real observed state to the running Gaussian."""
        self.states.observe(obs)

    def draw(self, n: int, rng: np.random.Generator) -> tuple[FloatArray, FloatArray]:
        """``n`` candidates: ``obs (n, obs_dim)``, ``act (n, act_dim)``.

        Row i is uniform over the box with probability ``uniform_fraction``, else from the
        running Gaussian truncated to the box (redrawn up to ``_REDRAWS`` times, then
        uniform): a state outside the box is one the episode has already left, and a
        backup there would pull the values of the instances nearest to it, at the box's
        edge, toward the model's extrapolation.
        """
        st = self.states
        gauss = st.mean + st.std * rng.standard_normal((n, st.mean.size))
        unif = st.low + st.range * rng.random((n, st.mean.size))
        pick = rng.random(n) < self.uniform_fraction
        bad = ~pick & ~inside_box(gauss, st.low, st.high)
        for _ in range(_REDRAWS):
            if not bad.any():
                break
            rows = np.flatnonzero(bad)
            gauss[rows] = st.mean + st.std * rng.standard_normal((rows.size, st.mean.size))
            bad[rows] = ~inside_box(gauss[rows], st.low, st.high)
        obs = np.where((pick | bad)[:, None], unif, gauss)
        act = self.act_low + (self.act_high - self.act_low) * rng.random((n, self.act_low.size))
        return obs, act


_REDRAWS = 8


def inside_box(x: FloatArray, low: FloatArray, high: FloatArray) -> NDArray[np.bool_]:
    """Rows of ``x`` inside the box ``[low, high]`` (inclusive)."""
    out: NDArray[np.bool_] = np.all((x >= low) & (x <= high), axis=1)
    return out


def _reflect(x: FloatArray, low: FloatArray, high: FloatArray) -> FloatArray:
    """Fold values into ``[low, high]`` by reflection at the walls (keeps the density smooth)."""
    width = high - low
    y = np.mod(x - low, 2.0 * width)
    out: FloatArray = low + np.where(y > width, 2.0 * width - y, y)
    return out


def linearised_predecessors(
    targets: ArrayLike, mean_fn: Any, sigma: ArrayLike, prior_mean: ArrayLike,
    prior_std: ArrayLike, act_low: ArrayLike, act_high: ArrayLike, n_per_target: int,
    rng: np.random.Generator, rel_h: float = 1e-3,
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Draws from the predecessor posterior of the model linearised at each target.

    With ``μ(ψ) ≈ μ₀ + J (ψ − ψ₀)`` at ``ψ₀ = (t, box centre)``, the likelihood
    ``N(t; μ(ψ), diag σ²)`` and the prior ``N(m, diag v²)`` on states, ``N(centre,
    range²/12)`` on actions (the moment-matched uniform), the posterior is Gaussian:

    .. math:: Λ = J^T Σ^{-1} J + P_0,\\qquad
              \\bar ψ = Λ^{-1}\\big(J^T Σ^{-1}(t - μ_0 + J ψ_0) + P_0 m_0\\big)

    sampled as ``ψ̄ + L^{-T} ε`` (``Λ = L Lᵀ``); actions are reflected into their box.
    Exact for linear-Gaussian nodes (the cart-centering model). One ``mean_fn`` call of
    ``b (d + 1)`` rows (forward differences of step ``rel_h · scale``) and batched ``d × d``
    factorizations for all ``b`` targets.

    Parameters
    ----------
    targets : (b, obs_dim) array
    mean_fn : callable ``(obs (r, obs_dim), act (r, act_dim)) -> (r, obs_dim)``
    sigma : (obs_dim,) array
        Likelihood standard deviation (widened).
    prior_mean, prior_std : (obs_dim,) arrays
        The running Gaussian over states.
    act_low, act_high : (act_dim,) arrays
    n_per_target : int
    rng : numpy.random.Generator
    rel_h : float

    Returns
    -------
    obs : (b · n_per_target, obs_dim) array
        Target-major: rows ``i·n … (i+1)·n − 1`` are predecessors of target i.
    act : (b · n_per_target, act_dim) array
    post_std : (obs_dim + act_dim,) array
        Mean marginal posterior standard deviation over the targets (a proposal step).
    """
    t = np.atleast_2d(np.asarray(targets, dtype=np.float64))
    b, od = t.shape
    lo = np.asarray(act_low, dtype=np.float64).reshape(-1)
    hi = np.asarray(act_high, dtype=np.float64).reshape(-1)
    ad = lo.size
    d = od + ad
    centre = 0.5 * (lo + hi)
    scale = np.concatenate([np.asarray(prior_std, dtype=np.float64), (hi - lo) / math.sqrt(12)])
    m0 = np.concatenate([np.asarray(prior_mean, dtype=np.float64), centre])
    p0 = scale**-2.0
    psi0 = np.concatenate([t, np.broadcast_to(centre, (b, ad))], axis=1)  # (b, d)
    h = rel_h * scale
    rows = (psi0[:, None, :] + np.vstack([np.zeros(d), np.diag(h)])[None]).reshape(-1, d)
    mu = np.asarray(mean_fn(rows[:, :od], rows[:, od:]), dtype=np.float64).reshape(b, d + 1, od)
    mu0 = mu[:, 0, :]
    jac = np.swapaxes((mu[:, 1:, :] - mu0[:, None, :]) / h[None, :, None], 1, 2)  # (b, od, d)
    inv_var = np.asarray(sigma, dtype=np.float64) ** -2.0
    jt_s = np.swapaxes(jac, 1, 2) * inv_var[None, None, :]  # (b, d, od)
    lam = jt_s @ jac + np.diag(p0)[None]
    resid = t - mu0 + np.einsum("bod,bd->bo", jac, psi0)
    eta = np.einsum("bdo,bo->bd", jt_s, resid) + p0 * m0
    try:
        chol, mean, cov = _posterior(lam, eta)
        usable = _usable(chol, mean, cov)
    except np.linalg.LinAlgError:
        usable = False
    if not usable:
        chol, mean, cov = _prior_where_degenerate(lam, eta, p0, m0)
    eps = rng.standard_normal((b, d, n_per_target))
    draws = mean[:, :, None] + np.linalg.solve(np.swapaxes(chol, 1, 2), eps)  # (b, d, n)
    psi = np.swapaxes(draws, 1, 2).reshape(b * n_per_target, d)
    post_std = np.sqrt(np.diagonal(cov, axis1=1, axis2=2)).mean(axis=0)
    return psi[:, :od], _reflect(psi[:, od:], lo, hi), post_std


def _usable(chol: FloatArray, mean: FloatArray, cov: FloatArray) -> bool:
    """Whether a computed posterior is one: finite, with positive variances."""
    return bool(np.all(np.isfinite(chol)) and np.all(np.isfinite(mean))
                and np.all(np.isfinite(cov)) and np.all(np.diagonal(cov, axis1=-2, axis2=-1) > 0))


def _posterior(lam: FloatArray, eta: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Cholesky factor, mean ``Λ⁻¹η`` and covariance ``Λ⁻¹`` of Gaussians in natural form,
    batched ``(b, d, d)``, ``(b, d)``, ``(b, d, d)``; ``LinAlgError`` if a Λ is not
    numerically positive definite."""
    chol = np.linalg.cholesky(lam)
    mean = np.linalg.solve(lam, eta[..., None])[..., 0]
    return cast(FloatArray, chol), cast(FloatArray, mean), cast(FloatArray, np.linalg.inv(lam))


def _prior_where_degenerate(lam: FloatArray, eta: FloatArray, p0: FloatArray, m0: FloatArray
                            ) -> tuple[FloatArray, FloatArray, FloatArray]:
    """:func:`_posterior` target by target, with the prior for each target where it fails.

    ``Λ = JᵀΣ⁻¹J + P₀`` is positive definite in exact arithmetic, but a model fitted to a
    handful of transitions can have a Jacobian so large that ``JᵀΣ⁻¹J`` (of rank at most
    ``obs_dim < d``) swamps ``P₀`` in floating point, or overflows: one real step from
    ``(0, 0)`` to ``(1, 1e-113)`` gave the generic structure coefficients of 5e111 and a
    failed Cholesky factorisation, one to ``(0.002, 2e-16)`` a singular Λ. Such a
    linearisation says nothing usable, so those targets' predecessors come from the prior
    ``N(m₀, P₀⁻¹)``; the others keep their posterior.
    """
    b, d = eta.shape
    chol, mean, cov = np.empty((b, d, d)), np.empty((b, d)), np.empty((b, d, d))
    for i in range(b):
        try:
            c, m, v = _posterior(lam[i][None], eta[i][None])
            if _usable(c, m, v):
                chol[i], mean[i], cov[i] = c[0], m[0], v[0]
                continue
        except np.linalg.LinAlgError:
            pass
        chol[i], mean[i], cov[i] = np.diag(np.sqrt(p0)), m0, np.diag(1.0 / p0)
    return chol, mean, cov


def _multi_target_log_density(targets: FloatArray, mean_fn: Any, sigma: FloatArray,
                              prior_mean: FloatArray, prior_std: FloatArray, lo: FloatArray,
                              hi: FloatArray) -> Any:
    """``log π`` of §4 with one target state per chain (rows of ``targets``), up to constants."""
    od = targets.shape[1]
    inv_sig, inv_sd = 1.0 / sigma, 1.0 / prior_std

    def log_target(psi: FloatArray) -> FloatArray:
        s, a = psi[:, :od], psi[:, od:]
        inside = inside_box(a, lo, hi)
        mu = np.asarray(mean_fn(s, np.clip(a, lo, hi)), dtype=np.float64)
        zl = (targets - mu) * inv_sig
        zp = (s - prior_mean) * inv_sd
        lp: FloatArray = -0.5 * np.einsum("md,md->m", zl, zl) - 0.5 * np.einsum("md,md->m", zp, zp)
        lp[~inside] = -np.inf
        return lp

    return log_target


class Predecessors:
    """``UseMCMCForPsi`` of the paper (§4): likely predecessors of a batch of states.

    Parameters
    ----------
    method : {"linear", "mcmc"}
        See the module docstring.
    n_chains : int
        Chains per target for ``"mcmc"`` (DOMAINS.md §8.12: 4).
    mh_steps : int
        Metropolis refinement steps after the linearised draws (``"linear"`` only; 0 = none).
    n_burn, thin : int
        Burn-in and thinning of the ``"mcmc"`` sampler (DOMAINS.md §8.12: 20, 5).

    Attributes
    ----------
    n_calls_, accept_sum_ : int, float
        Sampler runs and the sum of their acceptance rates (``accept_rate_`` is the mean).
    """

    def __init__(self, method: str = "linear", n_chains: int = 4, mh_steps: int = 0,
                 n_burn: int = 20, thin: int = 5) -> None:
        # named as ModelBasedAgent's parameters, which pass straight through
        self.method = check_choice(method, "predecessors", PREDECESSOR_METHODS)
        self.n_chains = check_int(n_chains, "mcmc_chains", low=1)
        self.mh_steps = check_int(mh_steps, "mh_steps", low=0)
        self.n_burn = check_int(n_burn, "n_burn", low=0)
        self.thin = check_int(thin, "thin", low=1)
        self._samplers: dict[int, PredecessorSampler] = {}
        self.reset_stats()

    def reset_stats(self) -> None:
        """Zero the acceptance statistics."""
        self.n_calls_ = 0
        self.accept_sum_ = 0.0

    @property
    def accept_rate_(self) -> float:
        """Mean acceptance rate of the Metropolis runs since :meth:`reset_stats` (NaN if none)."""
        return self.accept_sum_ / self.n_calls_ if self.n_calls_ else math.nan

    def sample(self, targets: ArrayLike, n_total: int, mean_fn: Any, sigma: ArrayLike,
               prior_mean: ArrayLike, prior_std: ArrayLike, act_low: ArrayLike,
               act_high: ArrayLike, rng: np.random.Generator) -> tuple[FloatArray, FloatArray]:
        """About ``n_total`` predecessors spread over the ``b`` targets (at least one each).

        Returns ``obs (r, obs_dim)``, ``act (r, act_dim)``.
        """
        t = np.atleast_2d(np.asarray(targets, dtype=np.float64))
        per = max(1, int(n_total) // t.shape[0])
        sig = np.asarray(sigma, dtype=np.float64)
        mean0 = np.asarray(prior_mean, dtype=np.float64)
        std0 = np.asarray(prior_std, dtype=np.float64)
        lo = np.asarray(act_low, dtype=np.float64).reshape(-1)
        hi = np.asarray(act_high, dtype=np.float64).reshape(-1)
        od = t.shape[1]
        if self.method == "mcmc":
            keep = max(1, per // self.n_chains)
            if keep not in self._samplers:  # one warm-started sampler per sample count
                self._samplers[keep] = PredecessorSampler(
                    n_chains=self.n_chains, n_burn=self.n_burn, n_keep=keep, thin=self.thin)
            sampler = self._samplers[keep]
            out = []
            for row in t:
                res = sampler.sample(row, mean_fn, sig, mean0, std0, lo, hi, rng)
                out.append(res.samples)
                self.n_calls_ += 1
                self.accept_sum_ += res.accept_rate
            psi = np.concatenate(out)
            return psi[:, :od], psi[:, od:]
        obs, act, step = linearised_predecessors(t, mean_fn, sig, mean0, std0, lo, hi, per, rng)
        if self.mh_steps == 0:
            return obs, act
        log_target = _multi_target_log_density(np.repeat(t, per, axis=0), mean_fn, sig, mean0,
                                               std0, lo, hi)
        res = metropolis_hastings(log_target, np.concatenate([obs, act], axis=1), step, rng,
                                  n_burn=self.mh_steps - 1, n_keep=1, thin=1)
        self.n_calls_ += 1
        n_b = self.mh_steps - 1
        burn = 0.0 if n_b == 0 else res.burn_accept_rate * n_b
        self.accept_sum_ += (burn + res.accept_rate) / self.mh_steps
        return res.samples[:, :od], res.samples[:, od:]


__all__ = ["PREDECESSOR_METHODS", "Predecessors", "RandomCandidates", "RunningGaussian",
           "inside_box", "linearised_predecessors"]
