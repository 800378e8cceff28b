"""Gaussian exploration noise decayed per trial, shared by the model-free learners.

DOMAINS.md §6.1 and §8.9: "Gaussian exploration noise of 0.1 × action range, decayed per
trial". The behaviour action is the greedy one plus independent Gaussian noise in each
action coordinate, clipped into the action box; after every trial the noise width is
multiplied by a decay factor (never below a floor).

The module also holds the two small checks both model-free agents (``kr-q``/``lwr-q`` and
``nn-q``) share: :func:`check_real` for hyperparameters and :func:`resolve_obs_bounds` for
the observation scale bounds (DESIGN.md "The linear-smoother view": points are scaled into
a box before any distance or network input).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from lazyrl._validation import as_finite_vector
from lazyrl.types import FloatArray

DEFAULT_SCALE = 0.1
"""Initial noise standard deviation as a fraction of each action range (DOMAINS.md §8.9)."""
DEFAULT_DECAY = 0.99
"""Per-trial multiplier of the noise width: after 100 trials (the Figure 1 schedule) the
noise is 37 % of its initial width (0.99¹⁰⁰ ≈ 0.37). Measured on CC-A with the Figure 1
schedule and ``kr-q`` (10 seeds): decay 0.97 left 24 of 100 trials failing and a mean greedy
return from (±1, 0) of −8.3 (3 of 10 greedy policies left the world from one side), 0.99 gave
20 and −3.1, 0.995 19 and −2.9, no decay 22 and −5.3. Faster decay stops the noise from
revisiting actions whose stored values went stale while the policy was still failing."""
DEFAULT_MIN_SCALE = 0.0
"""Floor of the noise width, as a fraction of each action range."""


def perturb_action(
    action: FloatArray,
    sigma: FloatArray,
    low: FloatArray,
    high: FloatArray,
    rng: np.random.Generator,
) -> FloatArray:
    """Add independent Gaussian noise to actions and clip them into the box.

    .. math:: a' = \\operatorname{clip}(a + \\sigma \\odot \\xi,\\ l,\\ h),
              \\quad \\xi \\sim \\mathcal{N}(0, I)

    Parameters
    ----------
    action : ndarray, shape (act_dim,) or (n, act_dim)
        Actions to perturb.
    sigma : ndarray, shape (act_dim,)
        Standard deviation of the noise in each coordinate (0 gives the action back,
        clipped).
    low, high : ndarray, shape (act_dim,)
        The action box.
    rng : numpy.random.Generator
        The only source of randomness.

    Returns
    -------
    ndarray, same shape as ``action``
        The perturbed actions, inside ``[low, high]``.

    Notes
    -----
    DOMAINS.md §6.1 / §8.9 (exploration of the instance-based and neural SARSA agents).
    """
    action = np.asarray(action, dtype=np.float64)
    noise = rng.standard_normal(action.shape) * np.asarray(sigma, dtype=np.float64)
    return np.clip(action + noise, low, high)


def check_real(
    value: Any,
    name: str,
    *,
    low: float | None = None,
    high: float | None = None,
    low_open: bool = False,
) -> float:
    """Return ``value`` as a finite float in ``[low, high]`` (``(low, high]`` if
    ``low_open``), else raise naming ``name`` and the bad value (STYLE.md 13).

    Raises
    ------
    TypeError
        If ``value`` is not a real number (``bool`` is refused).
    ValueError
        If it is not finite or lies outside the range.
    """
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise TypeError(f"{name} must be a real number, got {value!r}")
    out = float(value)
    too_low = low is not None and (out <= low if low_open else out < low)
    too_high = high is not None and out > high
    if not math.isfinite(out) or too_low or too_high:
        left = "(" if low_open else "["
        lo = "-inf" if low is None else repr(low)
        hi = "inf" if high is None else repr(high)
        raise ValueError(f"{name} must be finite and in {left}{lo}, {hi}], got {value!r}")
    return out


def check_int(value: Any, name: str, *, low: int) -> int:
    """Return ``value`` as an int ``>= low``, else raise naming ``name`` (STYLE.md 13)."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise TypeError(f"{name} must be an integer, got {value!r}")
    if value < low:
        raise ValueError(f"{name} must be >= {low}, got {value!r}")
    return int(value)


def resolve_obs_bounds(env: Any, obs_bounds: Any, obs_dim: int) -> tuple[FloatArray, FloatArray]:
    """The finite observation box used to scale ψ (DESIGN.md, "points are scaled").

    Parameters
    ----------
    env : gymnasium.Env
        Read through :func:`lazyrl.memory.scaling.scale_bounds_for` when ``obs_bounds``
        is ``None`` (a lazyrl env's ``scale_bounds``, else finite observation-space bounds).
    obs_bounds : None or pair of array_like, each shape (obs_dim,)
        User-given ``(low, high)``; wins over the env's.
    obs_dim : int
        Observation size.

    Returns
    -------
    low, high : ndarray, shape (obs_dim,)

    Raises
    ------
    ValueError
        If the bounds are not finite, have the wrong size, or ``high <= low`` somewhere;
        or if ``obs_bounds`` is ``None`` and the env offers no finite bounds.
    """
    if obs_bounds is None:
        from lazyrl.memory.scaling import scale_bounds_for

        low, high = scale_bounds_for(env)
    else:
        try:
            low, high = obs_bounds
        except (TypeError, ValueError) as exc:
            raise ValueError(f"obs_bounds must be a pair (low, high), got {obs_bounds!r}") from exc
    low_v = as_finite_vector(low, obs_dim, "obs_bounds low")
    high_v = as_finite_vector(high, obs_dim, "obs_bounds high")
    if np.any(high_v <= low_v):
        raise ValueError(
            f"obs_bounds need high > low in every coordinate, got low={low_v.tolist()}, "
            f"high={high_v.tolist()}"
        )
    return low_v, high_v


class GaussianExploration:
    """Per-trial decayed Gaussian noise on a box action space (DOMAINS.md §8.9).

    Parameters
    ----------
    low, high : array_like, shape (act_dim,)
        The finite action box.
    scale : float, default 0.1
        Initial standard deviation as a fraction of each action range ``high − low``.
    decay : float, default 0.99
        Multiplier applied to the width after each trial, in ``(0, 1]`` (1 = no decay).
    min_scale : float, default 0.0
        Floor of the width, as a fraction of each range (at most ``scale``).

    Attributes
    ----------
    trials_ : int
        Trials ended so far (how often the width has been decayed).

    Examples
    --------
    >>> import numpy as np
    >>> noise = GaussianExploration([-1.0], [1.0], scale=0.1, decay=0.5)
    >>> noise.sigma.tolist()
    [0.2]
    >>> noise.end_trial()
    >>> noise.sigma.tolist()
    [0.1]
    """

    def __init__(
        self,
        low: Any,
        high: Any,
        *,
        scale: float = DEFAULT_SCALE,
        decay: float = DEFAULT_DECAY,
        min_scale: float = DEFAULT_MIN_SCALE,
    ) -> None:
        low_arr = np.asarray(low, dtype=np.float64).reshape(-1)
        self.low = as_finite_vector(low_arr, low_arr.size, "action low")
        self.high = as_finite_vector(high, self.low.size, "action high")
        if np.any(self.high <= self.low):
            raise ValueError(
                f"the action box needs high > low, got low={self.low.tolist()}, "
                f"high={self.high.tolist()}"
            )
        self.scale = check_real(scale, "exploration_scale", low=0.0)
        self.decay = check_real(decay, "exploration_decay", low=0.0, high=1.0, low_open=True)
        self.min_scale = check_real(min_scale, "exploration_min_scale", low=0.0, high=self.scale)
        self.trials_ = 0

    @property
    def current_scale(self) -> float:
        """The current width as a fraction of the action range."""
        return max(self.scale * self.decay**self.trials_, self.min_scale)

    @property
    def sigma(self) -> FloatArray:
        """Current standard deviation per action coordinate, shape (act_dim,)."""
        return self.current_scale * (self.high - self.low)

    def perturb(self, action: FloatArray, rng: np.random.Generator) -> FloatArray:
        """Return ``action`` plus the current noise, clipped into the box."""
        return perturb_action(action, self.sigma, self.low, self.high, rng)

    def end_trial(self) -> None:
        """Decay the width once (call after every trial)."""
        self.trials_ += 1
