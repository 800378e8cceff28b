"""Generic random-walk Metropolis–Hastings: many chains as one array (paper §4).

The paper samples likely predecessors with Metropolis–Hastings (``UseMCMCForPsi``); this
module is the sampler alone, arrays in and arrays out, and knows nothing of models or
states (the predecessor target and its proposal shape are in
:mod:`lazyrl.planning.predecessors`):

* :func:`mh_step` and :func:`metropolis_hastings` take any batched ``log_target`` and advance
  many chains as one array (``log_target`` is called once per step for all chains), with a
  symmetric Gaussian proposal and acceptance ``min(1, π(x_c) / π(x_k))``;
* one global step scale is adapted during burn-in only (:func:`adapt_log_scale`, a
  Robbins–Monro rule on the log scale toward the middle of the acceptance band, 0.2–0.5 by
  default) and frozen afterwards, so the kept samples come from a fixed, valid Metropolis
  kernel (``docs/design.md §6.8``).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from lazyrl._validation import check_bool, check_int, check_range, describe
from lazyrl.types import FloatArray

LogTarget = Callable[[FloatArray], FloatArray]
"""``log_target(points (m, d)) -> (m,)``: an unnormalised log-density, ``-inf`` off support."""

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


class AcceptanceStats:
    """Acceptance statistics of Metropolis runs: how many, and their summed acceptance rate.

    Attributes
    ----------
    n_calls_, accept_sum_ : int, float
        Runs since construction or :meth:`reset_stats`, and the sum of their acceptance
        rates (``accept_rate_`` is the mean).
    """

    def __init__(self) -> None:
        self.n_calls_ = 0
        self.accept_sum_ = 0.0

    def reset_stats(self) -> None:
        """Zero the acceptance statistics (e.g. at the start of a trial)."""
        self.n_calls_ = 0
        self.accept_sum_ = 0.0

    @property
    def accept_rate_(self) -> float:
        """Mean acceptance rate of the runs since :meth:`reset_stats` (NaN before the first)."""
        return self.accept_sum_ / self.n_calls_ if self.n_calls_ else math.nan

    def _record(self, accept_rate: float) -> None:
        """Count one run of acceptance rate ``accept_rate``."""
        self.n_calls_ += 1
        self.accept_sum_ += accept_rate


def log_density(log_target: LogTarget, x: FloatArray) -> FloatArray:
    """``log_target(x)`` checked to be ``(m,)``, with NaN read as zero density (``-inf``).

    Parameters
    ----------
    log_target : callable ``(m, d) -> (m,)``
    x : (m, d) array

    Returns
    -------
    (m,) array
    """
    lp = np.asarray(log_target(x), dtype=np.float64)
    if lp.shape != (x.shape[0],):
        raise ValueError(f"log_target must return shape ({x.shape[0]},), got {lp.shape}")
    return np.fmax(lp, -np.inf)  # fmax drops NaN: NaN counts as zero density, never accepted


def mh_step(log_target: LogTarget, x: FloatArray, log_p: FloatArray, step: FloatArray | float,
            rng: np.random.Generator) -> MHStep:
    """One random-walk Metropolis transition for every chain at once (paper §4).

    .. math:: x_c = x_k + \\text{step} ⊙ ε,\\quad ε ∼ N(0, I);\\qquad
              \\text{accept w.p. } \\min(1, π(x_c)/π(x_k))

    in log space (``log u < log π(x_c) − log π(x_k)`` with ``log u = −Exp(1)``).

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
        (``min(1, π(x_c)/π(x_k))``, the expected acceptance: a low-noise signal for adaptation).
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
    lp_prop = log_density(log_target, prop)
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
    small and a far too large step equally fast (``docs/design.md §6.8``: the step is tuned
    during burn-in toward an acceptance of 0.2–0.5).
    """
    mid = 0.5 * (target_accept[0] + target_accept[1])
    err = (accept_rate - mid) / (1.0 - mid) if accept_rate > mid else (accept_rate - mid) / mid
    return log_scale + rate * (iteration + 1.0) ** (-decay) * err


def check_accept_band(target_accept: tuple[float, float]) -> tuple[float, float]:
    """Return ``target_accept`` as ``(low, high)`` with ``0 < low <= high < 1``, or raise."""
    lo, hi = check_range(target_accept, "target_accept")
    if not hi < 1.0:
        raise ValueError(f"target_accept must be a range (low, high) with 0 < low <= high < 1, "
                         f"got {describe(target_accept)}")
    return lo, hi


def metropolis_hastings(log_target: LogTarget, init: ArrayLike, step: ArrayLike,
                        rng: np.random.Generator, *, n_burn: int = 20, n_keep: int = 5,
                        thin: int = 5, adapt: bool = True,
                        target_accept: tuple[float, float] = (0.2, 0.5)) -> MCMCResult:
    """Run ``c`` random-walk Metropolis chains as one array (paper §4).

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
    ``min(1, π(x_c)/π(x_k))`` rather than the accept/reject outcomes: the same expectation with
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
    band = check_accept_band(target_accept)

    lp = log_density(log_target, x)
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


__all__ = [
    "ADAPT_DECAY",
    "ADAPT_RATE",
    "AcceptanceStats",
    "LogTarget",
    "MCMCResult",
    "MHStep",
    "adapt_log_scale",
    "check_accept_band",
    "log_density",
    "metropolis_hastings",
    "mh_step",
]
