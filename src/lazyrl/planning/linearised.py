"""The predecessor posterior of a linearised model: proposal shape and exact draws (paper §4).

Predecessor sampling (:mod:`lazyrl.planning.predecessors`) wants draws from
``π(ψ) ∝ p(s' | ψ) p(ψ)`` for ψ = (s, a). With the model's mean linearised at
``ψ₀ = (s', box centre)``, ``μ(ψ) ≈ μ₀ + J (ψ − ψ₀)``, and Gaussian priors (the running
Gaussian on states, the moment-matched uniform ``N(centre, range²/12)`` on actions), that
posterior is Gaussian in closed form. This module holds that algebra:

* :func:`linearise` — ``μ₀`` and ``J`` by forward differences, for many targets in one
  batched model call;
* :func:`linearised_step` — each coordinate's conditional posterior standard deviation, the
  Metropolis proposal's shape;
* :func:`linearised_predecessors` — exact draws from the linearised posterior (exact for
  linear-Gaussian nodes, such as the cart-centering model).

See ``docs/design.md §6.8``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import NamedTuple, cast

import numpy as np
from numpy.typing import ArrayLike

from lazyrl.types import FloatArray

MeanFn = Callable[[FloatArray, FloatArray], FloatArray]
"""``mean_fn(obs (m, obs_dim), act (m, act_dim)) -> (m, obs_dim)``: the model's mean next state."""


def as_vector(value: ArrayLike, size: int, name: str, positive: bool = False) -> FloatArray:
    """``value`` as a finite ``(size,)`` float vector (a scalar is broadcast), or raise.

    With ``positive``, every entry must also be ``> 0``.
    """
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


def action_box(act_low: ArrayLike, act_high: ArrayLike) -> tuple[FloatArray, FloatArray]:
    """The action box as two finite vectors with ``high > low``, or raise."""
    low = np.atleast_1d(np.asarray(act_low, dtype=np.float64))
    high = as_vector(act_high, low.size, "act_high")
    low = as_vector(low, low.size, "act_low")
    if np.any(high <= low):
        raise ValueError(f"act_high must exceed act_low, got [{low.tolist()}, {high.tolist()}]")
    return low, high


class Linearisation(NamedTuple):
    """The model's mean linearised at ``b`` expansion points (:func:`linearise`).

    Attributes
    ----------
    psi0 : (b, d) array
        The expansion points ``(target, box centre)``.
    scale : (d,) array
        The prior standard deviation of ψ: ``prior_std`` on states, ``range/√12`` on actions.
    mu0 : (b, obs_dim) array
        ``μ(ψ₀)``.
    jac : (b, obs_dim, d) array
        ``∂μ/∂ψ`` at ``ψ₀``.
    """

    psi0: FloatArray
    scale: FloatArray
    mu0: FloatArray
    jac: FloatArray


def linearise(targets: FloatArray, mean_fn: MeanFn, prior_std: FloatArray, low: FloatArray,
              high: FloatArray, rel_h: float) -> Linearisation:
    """Linearise ``mean_fn`` at ``ψ₀ = (target, box centre)`` for every row of ``targets``.

    One ``mean_fn`` call of ``b (d + 1)`` rows: each ψ₀ and its forward steps of
    ``rel_h × scale`` along every coordinate.

    Parameters
    ----------
    targets : (b, obs_dim) array
    mean_fn : callable ``(obs (r, obs_dim), act (r, act_dim)) -> (r, obs_dim)``
    prior_std : (obs_dim,) array
    low, high : (act_dim,) arrays
        The action box.
    rel_h : float
        Forward-difference step in units of each coordinate's prior scale.

    Returns
    -------
    Linearisation
    """
    b, od = targets.shape
    scale = np.concatenate([prior_std, (high - low) / math.sqrt(12.0)])
    d = scale.size
    psi0 = np.concatenate([targets, np.broadcast_to(0.5 * (low + high), (b, low.size))], axis=1)
    h = rel_h * scale
    rows = (psi0[:, None, :] + np.vstack([np.zeros(d), np.diag(h)])[None]).reshape(-1, d)
    mu = np.asarray(mean_fn(rows[:, :od], rows[:, od:]), dtype=np.float64)
    if mu.shape != (b * (d + 1), od):
        raise ValueError(f"mean_fn must return shape ({b * (d + 1)}, {od}), got {mu.shape}")
    mu = mu.reshape(b, d + 1, od)
    mu0 = mu[:, 0, :]
    jac = np.swapaxes((mu[:, 1:, :] - mu0[:, None, :]) / h[None, :, None], 1, 2)
    return Linearisation(psi0, scale, mu0, jac)


def linearised_step(s_target: ArrayLike, mean_fn: MeanFn, sigma: ArrayLike,
                    prior_std: ArrayLike, act_low: ArrayLike, act_high: ArrayLike,
                    rel_h: float = 1e-4) -> FloatArray:
    """Proposal shape: each coordinate's conditional posterior std under the linearised model.

    The widened σ lives in next-state units; the proposal moves ψ = (s, a). With the model
    linearised at ``ψ₀ = (s_target, box centre)`` (:func:`linearise`), the target's
    precision along coordinate j is ``Σ_i J_ij² / σ_i² + 1 / v_j²`` (``v_j`` the prior std:
    ``prior_std`` for states, ``range / √12`` for the uniform actions), and

    .. math:: \\text{step}_j = \\Big(\\sum_i J_{ij}^2 / σ_i^2 + 1 / v_j^2\\Big)^{-1/2}

    is the widened σ mapped into ψ's units (for a near-identity transition it is ≈ σ on the
    state coordinates; for an action, the change that moves the outcome by about σ).
    Non-finite entries fall back to the prior scale.

    Returns
    -------
    (obs_dim + act_dim,) array
    """
    s_t = np.atleast_1d(np.asarray(s_target, dtype=np.float64))
    od = s_t.size
    s_t = as_vector(s_t, od, "s_target")
    sig = as_vector(sigma, od, "sigma", positive=True)
    sd0 = as_vector(prior_std, od, "prior_std", positive=True)
    low, high = action_box(act_low, act_high)
    lin = linearise(s_t[None], mean_fn, sd0, low, high, rel_h)
    jac = lin.jac[0].T  # (d, od): row j = ∂μ/∂ψ_j
    with np.errstate(invalid="ignore", over="ignore"):
        prec = np.sum((jac / sig) ** 2, axis=1) + lin.scale**-2.0
        step = prec**-0.5
    return np.where(np.isfinite(step) & (step > 0), step, lin.scale)


class LinearisedDraws(NamedTuple):
    """Output of :func:`linearised_predecessors`.

    Attributes
    ----------
    obs : (b · n_per_target, obs_dim) array
        Target-major: rows ``i·n … (i+1)·n − 1`` are predecessors of target i.
    act : (b · n_per_target, act_dim) array
        Inside the action box.
    post_std : (obs_dim + act_dim,) array
        Mean marginal posterior standard deviation over the targets (a proposal step).
    """

    obs: FloatArray
    act: FloatArray
    post_std: FloatArray


def linearised_predecessors(
    targets: ArrayLike, mean_fn: MeanFn, sigma: ArrayLike, prior_mean: ArrayLike,
    prior_std: ArrayLike, act_low: ArrayLike, act_high: ArrayLike, n_per_target: int,
    rng: np.random.Generator, rel_h: float = 1e-3,
) -> LinearisedDraws:
    """Draws from the predecessor posterior of the model linearised at each target.

    With ``μ(ψ) ≈ μ₀ + J (ψ − ψ₀)`` at ``ψ₀ = (t, box centre)``, the likelihood
    ``N(t; μ(ψ), diag σ²)`` and the prior ``N(m, diag v²)`` on states, ``N(centre,
    range²/12)`` on actions (the moment-matched uniform), the posterior is Gaussian:

    .. math:: Λ = J^T Σ^{-1} J + P_0,\\qquad
              \\bar ψ = Λ^{-1}\\big(J^T Σ^{-1}(t - μ_0 + J ψ_0) + P_0 m_0\\big)

    sampled as ``ψ̄ + L^{-T} ε`` (``Λ = L Lᵀ``); actions are reflected into their box.
    One ``mean_fn`` call of ``b (d + 1)`` rows (:func:`linearise`) and batched ``d × d``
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
        Forward-difference step in units of each coordinate's prior scale.

    Returns
    -------
    LinearisedDraws
    """
    t = np.atleast_2d(np.asarray(targets, dtype=np.float64))
    b, od = t.shape
    lo = np.asarray(act_low, dtype=np.float64).reshape(-1)
    hi = np.asarray(act_high, dtype=np.float64).reshape(-1)
    lin = linearise(t, mean_fn, np.asarray(prior_std, dtype=np.float64), lo, hi, rel_h)
    d = lin.scale.size
    m0 = np.concatenate([np.asarray(prior_mean, dtype=np.float64), 0.5 * (lo + hi)])
    p0 = lin.scale**-2.0
    inv_var = np.asarray(sigma, dtype=np.float64) ** -2.0
    jt_s = np.swapaxes(lin.jac, 1, 2) * inv_var[None, None, :]  # (b, d, od)
    lam = jt_s @ lin.jac + np.diag(p0)[None]
    resid = t - lin.mu0 + np.einsum("bod,bd->bo", lin.jac, lin.psi0)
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
    return LinearisedDraws(psi[:, :od], _reflect(psi[:, od:], lo, hi), post_std)


def _reflect(x: FloatArray, low: FloatArray, high: FloatArray) -> FloatArray:
    """Fold values into ``[low, high]`` by reflection at the walls (keeps the density smooth)."""
    width = high - low
    y = np.mod(x - low, 2.0 * width)
    out: FloatArray = low + np.where(y > width, 2.0 * width - y, y)
    return out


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


__all__ = [
    "Linearisation",
    "LinearisedDraws",
    "MeanFn",
    "action_box",
    "as_vector",
    "linearise",
    "linearised_predecessors",
    "linearised_step",
]
