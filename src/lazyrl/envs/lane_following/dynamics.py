"""The lane-following dynamics as pure functions (docs/domains.md §4.3, §4.5).

A kinematic bicycle at constant speed in road (Frenet) coordinates, explicit Euler; the
env adds the process noise and the road (:mod:`lazyrl.envs.lane_following.road`).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from lazyrl.types import FloatArray


def transition(
    state: ArrayLike,
    action: ArrayLike,
    kappa: ArrayLike,
    *,
    dt: float = 0.1,
    v: float = 25.0,
    L: float = 2.7,
    tau_delta: float | None = None,
) -> tuple[FloatArray, FloatArray]:
    """One explicit-Euler step of the Frenet kinematic bicycle, without noise
    (docs/domains.md §4.3).

    .. math::
        \\dot s = v\\cos e_\\psi / (1 - \\kappa e_y),\\quad
        \\dot e_y = v \\sin e_\\psi,\\quad
        \\dot e_\\psi = (v/L)\\tan\\delta - \\kappa \\dot s,\\quad
        \\dot\\delta = (u - \\delta)/\\tau_\\delta \\;(\\text{lag; else } \\delta = u)

    Parameters
    ----------
    state : array_like, shape (..., 2) or (..., 3)
        (e_y [m], e_ψ [rad]) and, with the steering lag, δ [rad] last.
    action : array_like, shape (..., 1)
        Steering command u [rad] (already clipped).
    kappa : array_like, shape (...)
        Road curvature at the car [1/m].
    dt, v, L : float
        Time step [s], speed [m/s], wheelbase [m].
    tau_delta : float or None
        Steering time constant [s]; required exactly when ``state`` holds δ.

    Returns
    -------
    next_state : ndarray, shape like ``state``
    ds : ndarray, shape (...)
        Arc length advanced along the centre line [m].
    """
    x = np.asarray(state, dtype=np.float64)
    u = np.asarray(action, dtype=np.float64)[..., 0]
    k = np.asarray(kappa, dtype=np.float64)
    if (x.shape[-1] == 3) != (tau_delta is not None):
        raise ValueError("tau_delta must be given exactly when state holds the steering angle")
    e_y, e_psi = x[..., 0], x[..., 1]
    delta = u if tau_delta is None else x[..., 2]
    s_dot = v * np.cos(e_psi) / (1.0 - k * e_y)
    out = [e_y + dt * v * np.sin(e_psi), e_psi + dt * ((v / L) * np.tan(delta) - k * s_dot)]
    if tau_delta is not None:
        out.append(delta + dt * (u - delta) / tau_delta)
    return np.stack(out, axis=-1), dt * s_dot


def reward(
    state: ArrayLike,
    action: ArrayLike,
    departed: ArrayLike,
    *,
    dt: float = 0.1,
    u_max: float = 0.03,
    control_weight: float = 0.1,
    departure_penalty: float = 50.0,
) -> FloatArray:
    """``−(e_y² + w·(u/u_max)²)·Δt − penalty·departed`` (docs/domains.md §1.4, §4.5).

    ``state`` (..., ≥1) is the state *before* the step (e_y first), ``action`` (..., 1)
    the clipped command and ``departed`` (...) the failure flag of the step's outcome.
    """
    e_y = np.asarray(state, dtype=np.float64)[..., 0]
    u = np.asarray(action, dtype=np.float64)[..., 0]
    cost = (e_y**2 + control_weight * (u / u_max) ** 2) * dt
    return -cost - departure_penalty * np.asarray(departed, dtype=np.float64)


def terminal(state: ArrayLike, lane_half_width: float = 1.83) -> np.ndarray:
    """Lane departure: ``|e_y| > W/2`` (the reference point crosses a lane line)."""
    return np.abs(np.asarray(state, dtype=np.float64)[..., 0]) > lane_half_width
