"""The tailgating dynamics as pure functions (docs/domains.md §5.2–§5.5).

Two point masses in one lane: the ego car driven by its acceleration and the lead car by
:func:`lead_acceleration`; both hold their acceleration over a step with their speeds
clipped to [0, v_max]. The constants the functions share travel together as one
:class:`TailgatingConstants`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from lazyrl.types import FloatArray


@dataclass(frozen=True)
class TailgatingConstants:
    """The constants that :func:`transition`, :func:`lead_acceleration` and :func:`reward`
    share (docs/domains.md §5.2, §5.3, §5.5), grouped by the function that reads them.

    The defaults are :class:`~lazyrl.envs.tailgating.env.TailgatingEnv`'s (its signature
    reads them from :data:`DEFAULTS`); an env's own are its ``constants``.

    Attributes
    ----------
    dt : float
        Decision step Δt [s].
    v_max : float
        Speed limit of both cars [m/s]; also the reward's speed scale.
    lead_accel, lead_exponent : float
        IDM's a₀ [m/s²] and δ of the lead car's free-road term.
    lead_accel_limits : (float, float)
        The clip of that term [m/s²].
    braking_decel : float
        The lead's acceleration during a braking event [m/s²] (< 0).
    s0, h_safe : float
        Jam distance [m] and time headway [s] of ``d_safe(v) = s₀ + h_safe·v``.
    tailgating_weight, collision_penalty : float
        The reward's weight on the intrusion into d_safe and its collision penalty.
    """

    # the two cars' kinematics (docs/domains.md §5.2)
    dt: float = 0.1
    v_max: float = 33.3
    # the lead car (docs/domains.md §5.3)
    lead_accel: float = 0.73
    lead_exponent: float = 4.0
    lead_accel_limits: tuple[float, float] = (-4.0, 1.5)
    braking_decel: float = -6.0
    # the reward (docs/domains.md §5.5)
    s0: float = 2.0
    h_safe: float = 2.0
    tailgating_weight: float = 5.0
    collision_penalty: float = 100.0


DEFAULTS = TailgatingConstants()
"""The domain's constants as docs/domains.md §5 gives them."""


def safe_distance(
    v: ArrayLike, s0: float = DEFAULTS.s0, h_safe: float = DEFAULTS.h_safe
) -> FloatArray:
    """``d_safe(v) = s₀ + h_safe·v`` [m]: IDM's jam distance plus the two-second rule."""
    return s0 + h_safe * np.asarray(v, dtype=np.float64)


def lead_acceleration(
    v_lead: ArrayLike,
    v_desired: ArrayLike,
    braking: ArrayLike,
    constants: TailgatingConstants = DEFAULTS,
) -> FloatArray:
    """The lead car's acceleration (docs/domains.md §5.3).

    .. math:: a_L = \\mathrm{clip}(a_0 (1 - (v_L/v_L^*)^\\delta), a_{min}, a_{max}),
              \\text{or } a_{brake} \\text{ during a braking event}

    the IDM free-road term toward the desired speed v_L* (a₀, δ, the clip and a_brake from
    ``constants``). Shapes broadcast.
    """
    c = constants
    v_l = np.asarray(v_lead, dtype=np.float64)
    free = c.lead_accel * (1.0 - (v_l / np.asarray(v_desired, dtype=np.float64)) ** c.lead_exponent)
    braking = np.asarray(braking, dtype=bool)
    return np.where(braking, c.braking_decel, np.clip(free, *c.lead_accel_limits))


def _advance(
    v: FloatArray, a: FloatArray, dt: float, v_max: float
) -> tuple[FloatArray, FloatArray]:
    """Speed and distance after ``dt`` under constant ``a`` with the speed held in
    [0, v_max]: the exact integral of the clipped speed ramp (no reversing,
    docs/domains.md §5.2)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        to_bound = np.where(a > 0, (v_max - v) / a, np.where(a < 0, v / -a, np.inf))
    t_free = np.clip(to_bound, 0.0, dt)
    v_next = np.clip(v + a * dt, 0.0, v_max)
    return v_next, v * t_free + 0.5 * a * t_free**2 + v_next * (dt - t_free)


def transition(
    state: ArrayLike,
    action: ArrayLike,
    lead_accel: ArrayLike,
    constants: TailgatingConstants = DEFAULTS,
) -> FloatArray:
    """One step of the two-car kinematics (docs/domains.md §5.2).

    Both cars hold their acceleration over the step with speeds clipped to [0, v_max];
    positions integrate the clipped speeds. Unclipped this is
    ``v' = v + aΔt``, ``g' = g + Δv·Δt + ½(a_L − a)Δt²``, ``Δv' = Δv + (a_L − a)Δt``.

    Parameters
    ----------
    state : array_like, shape (..., 3)
        (g [m] net gap, v [m/s] ego speed, Δv = v_L − v [m/s]).
    action : array_like, shape (..., 1)
        Ego acceleration a [m/s²] (already clipped).
    lead_accel : array_like, shape (...)
        The lead car's acceleration a_L [m/s²] (hidden from the agent).
    constants : TailgatingConstants
        Δt and v_max.

    Returns
    -------
    next_state : ndarray, shape (..., 3)
    """
    x = np.asarray(state, dtype=np.float64)
    a = np.asarray(action, dtype=np.float64)[..., 0]
    g, v, dv = x[..., 0], x[..., 1], x[..., 2]
    dt, v_max = constants.dt, constants.v_max
    v_next, dx = _advance(v, a, dt, v_max)
    vl_next, dxl = _advance(v + dv, np.asarray(lead_accel, dtype=np.float64), dt, v_max)
    return np.stack([g + dxl - dx, v_next, vl_next - v_next], axis=-1)


def reward(
    state: ArrayLike, collided: ArrayLike, constants: TailgatingConstants = DEFAULTS
) -> FloatArray:
    """``v/v_max − 5·max(0, 1 − g/d_safe(v)) − 100·collision`` (docs/domains.md §1.4, §5.5).

    ``state`` (..., 3) is the state *before* the step; ``collided`` (...) the failure
    flag of its outcome; the weights and d_safe come from ``constants``. The action does
    not enter the reward.
    """
    c = constants
    x = np.asarray(state, dtype=np.float64)
    g, v = x[..., 0], x[..., 1]
    intrusion = np.maximum(0.0, 1.0 - g / safe_distance(v, c.s0, c.h_safe))
    penalty = c.collision_penalty * np.asarray(collided, dtype=np.float64)
    return v / c.v_max - c.tailgating_weight * intrusion - penalty


def terminal(state: ArrayLike) -> np.ndarray:
    """Collision: the net gap ``g ≤ 0``."""
    return np.asarray(state, dtype=np.float64)[..., 0] <= 0.0
