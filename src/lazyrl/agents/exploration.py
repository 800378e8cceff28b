"""Gaussian exploration noise decayed per trial, shared by the model-free learners.

The behaviour action is the greedy one plus independent Gaussian noise in each action
coordinate (0.1 × the action range at first), clipped into the action box; after every
trial the noise width is multiplied by a decay factor (never below a floor).

The module also holds what the learning agents (``kr-q``/``lwr-q``, ``nn-q`` and the
model-based ones) share about observations: :func:`resolve_obs_bounds` for the observation
scale bounds (points are scaled into a box before any distance or network input, paper §2)
and :func:`observation_box`, the box every observation is clipped into.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from lazyrl._validation import as_finite_vector, check_config
from lazyrl.agents.settings import ExplorationConfig
from lazyrl.types import FloatArray

OBS_CLIP_WIDTHS = 1000.0
"""How far beyond its scale bounds an observation may lie, in widths of the bounds, before
the learning agents clip it (:func:`observation_box`)."""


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
    docs/design.md §3.18, docs/domains.md §6.4 (exploration of the instance-based and neural
    SARSA agents).
    """
    action = np.asarray(action, dtype=np.float64)
    noise = rng.standard_normal(action.shape) * np.asarray(sigma, dtype=np.float64)
    return np.clip(action + noise, low, high)


def resolve_obs_bounds(env: Any, obs_bounds: Any, obs_dim: int) -> tuple[FloatArray, FloatArray]:
    """The finite observation box used to scale ψ (points are scaled, paper §2).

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


def observation_box(
    space: Any, scale_low: FloatArray, scale_high: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """The box the learning agents clip every observation into.

    The observation space's box, further limited to the scale bounds widened by
    :data:`OBS_CLIP_WIDTHS` of their widths on each side (so an unbounded or enormous
    space still gives a finite box).

    Why clip rather than refuse: an env never emits an observation outside its space, and
    the scale bounds are a typical range, so no observation a learning run sees is changed
    (seeded runs are bit for bit what they were). Beyond 1000 widths nothing the agents
    compute can still tell points apart — kernel weights vanish beyond 3τ, the network's
    tanh units saturate — but the numbers can still overflow: squared distances, the
    network's ``Wx``, the DPN's quadratic features (``1e308`` gave ``inf``, NaN and a
    failed Cholesky factorisation in the planner). A clipped observation gives the action
    of the nearest point of the box, a finite one.

    Parameters
    ----------
    space : gymnasium.spaces.Box
        The agent's observation space (infinite bounds allowed).
    scale_low, scale_high : ndarray, shape (obs_dim,)
        The finite scale bounds (:func:`resolve_obs_bounds`).

    Returns
    -------
    low, high : ndarray, shape (obs_dim,)
        Finite, ``low < high``.
    """
    width = scale_high - scale_low
    low = np.maximum(np.asarray(space.low, dtype=np.float64), scale_low - OBS_CLIP_WIDTHS * width)
    high = np.minimum(np.asarray(space.high, dtype=np.float64),
                      scale_high + OBS_CLIP_WIDTHS * width)
    # a space that lies entirely outside the widened scale box: keep the widened box
    bad = high <= low
    low[bad], high[bad] = (scale_low - OBS_CLIP_WIDTHS * width)[bad], \
        (scale_high + OBS_CLIP_WIDTHS * width)[bad]
    return low, high


class GaussianExploration:
    """Per-trial decayed Gaussian noise on a box action space.

    Parameters
    ----------
    low, high : array_like, shape (act_dim,)
        The finite action box.
    config : ExplorationConfig, mapping or None
        ``scale``, ``decay`` and ``min_scale``
        (:class:`~lazyrl.agents.settings.ExplorationConfig`, where each is documented).
    **settings
        Its fields, overriding ``config``'s.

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

    def __init__(self, low: Any, high: Any, config: ExplorationConfig | None = None,
                 **settings: Any) -> None:
        low_arr = np.asarray(low, dtype=np.float64).reshape(-1)
        self.low = as_finite_vector(low_arr, low_arr.size, "action low")
        self.high = as_finite_vector(high, self.low.size, "action high")
        if np.any(self.high <= self.low):
            raise ValueError(
                f"the action box needs high > low, got low={self.low.tolist()}, "
                f"high={self.high.tolist()}"
            )
        self.config = check_config(ExplorationConfig, config, "exploration", **settings)
        self.scale, self.decay = self.config.scale, self.config.decay
        self.min_scale = self.config.min_scale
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
