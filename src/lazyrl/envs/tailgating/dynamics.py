"""The tailgating dynamics as pure functions (docs/domains.md §5.2–§5.5).

Two point masses in one lane: the ego car driven by its acceleration and the lead car by
:func:`lead_acceleration`; both hold their acceleration over a step with their speeds
clipped to [0, v_max].
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from lazyrl.types import FloatArray


def safe_distance(v: ArrayLike, s0: float = 2.0, h_safe: float = 2.0) -> FloatArray:
    """``d_safe(v) = s₀ + h_safe·v`` [m]: IDM's jam distance plus the two-second rule."""
    return s0 + h_safe * np.asarray(v, dtype=np.float64)


def lead_acceleration(
    v_lead: ArrayLike,
    v_desired: ArrayLike,
    braking: ArrayLike,
    *,
    accel: float = 0.73,
    exponent: float = 4.0,
    limits: tuple[float, float] = (-4.0, 1.5),
    braking_decel: float = -6.0,
) -> FloatArray:
    """The lead car's acceleration (docs/domains.md §5.3).

    .. math:: a_L = \\mathrm{clip}(a_0 (1 - (v_L/v_L^*)^\\delta), a_{min}, a_{max}),
              \\text{or } a_{brake} \\text{ during a braking event}

    the IDM free-road term toward the desired speed v_L*. Shapes broadcast.
    """
    v_l = np.asarray(v_lead, dtype=np.float64)
    free = accel * (1.0 - (v_l / np.asarray(v_desired, dtype=np.float64)) ** exponent)
    return np.where(np.asarray(braking, dtype=bool), braking_decel, np.clip(free, *limits))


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
    *,
    dt: float = 0.1,
    v_max: float = 33.3,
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

    Returns
    -------
    next_state : ndarray, shape (..., 3)
    """
    x = np.asarray(state, dtype=np.float64)
    a = np.asarray(action, dtype=np.float64)[..., 0]
    g, v, dv = x[..., 0], x[..., 1], x[..., 2]
    v_next, dx = _advance(v, a, dt, v_max)
    vl_next, dxl = _advance(v + dv, np.asarray(lead_accel, dtype=np.float64), dt, v_max)
    return np.stack([g + dxl - dx, v_next, vl_next - v_next], axis=-1)


def reward(
    state: ArrayLike,
    collided: ArrayLike,
    *,
    v_max: float = 33.3,
    s0: float = 2.0,
    h_safe: float = 2.0,
    tailgating_weight: float = 5.0,
    collision_penalty: float = 100.0,
) -> FloatArray:
    """``v/v_max − 5·max(0, 1 − g/d_safe(v)) − 100·collision`` (docs/domains.md §1.4, §5.5).

    ``state`` (..., 3) is the state *before* the step; ``collided`` (...) the failure
    flag of its outcome. The action does not enter the reward.
    """
    x = np.asarray(state, dtype=np.float64)
    g, v = x[..., 0], x[..., 1]
    intrusion = np.maximum(0.0, 1.0 - g / safe_distance(v, s0, h_safe))
    penalty = collision_penalty * np.asarray(collided, dtype=np.float64)
    return v / v_max - tailgating_weight * intrusion - penalty


def terminal(state: ArrayLike) -> np.ndarray:
    """Collision: the net gap ``g ≤ 0``."""
    return np.asarray(state, dtype=np.float64)[..., 0] <= 0.0
