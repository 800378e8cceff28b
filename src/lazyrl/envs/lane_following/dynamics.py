"""The lane-following dynamics as pure functions (docs/domains.md §4.3, §4.5).

A kinematic bicycle at constant speed in road (Frenet) coordinates, explicit Euler; the
env adds the process noise and the road (:mod:`lazyrl.envs.lane_following.road`). The
constants the functions share travel together as one :class:`LaneFollowingConstants`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from lazyrl.types import FloatArray


@dataclass(frozen=True)
class LaneFollowingConstants:
    """The car's and the reward's constants that :func:`transition`, :func:`reward` and the
    LQR gain share (docs/domains.md §4.3, §4.5, §4.7).

    The defaults are :class:`~lazyrl.envs.lane_following.env.LaneFollowingEnv`'s (its
    signature reads them from :data:`DEFAULTS`); an env's own are its ``constants``.

    Attributes
    ----------
    dt : float
        Decision and Euler step Δt [s].
    speed : float
        Constant forward speed v [m/s].
    wheelbase : float
        Wheelbase L [m].
    u_max : float
        Steering bound [rad].
    tau_delta : float or None
        Time constant τ_δ [s] of the steering lag; ``None``: no lag, δ = u.
    control_weight : float
        Weight w on (u/u_max)² in the reward.
    departure_penalty : float
        Subtracted on the step that leaves the lane.
    """

    dt: float = 0.1
    speed: float = 25.0
    wheelbase: float = 2.7
    u_max: float = 0.03
    tau_delta: float | None = None
    control_weight: float = 0.1
    departure_penalty: float = 50.0


DEFAULTS = LaneFollowingConstants()
"""The domain's constants as docs/domains.md §4 gives them (no steering lag)."""


def transition(
    state: ArrayLike,
    action: ArrayLike,
    kappa: ArrayLike,
    constants: LaneFollowingConstants = DEFAULTS,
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
    constants : LaneFollowingConstants
        Δt, v, L and τ_δ; ``tau_delta`` is given exactly when ``state`` holds δ.

    Returns
    -------
    next_state : ndarray, shape like ``state``
    ds : ndarray, shape (...)
        Arc length advanced along the centre line [m].
    """
    x = np.asarray(state, dtype=np.float64)
    u = np.asarray(action, dtype=np.float64)[..., 0]
    k = np.asarray(kappa, dtype=np.float64)
    dt, v, L, tau_delta = constants.dt, constants.speed, constants.wheelbase, constants.tau_delta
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
    constants: LaneFollowingConstants = DEFAULTS,
) -> FloatArray:
    """``−(e_y² + w·(u/u_max)²)·Δt − penalty·departed`` (docs/domains.md §1.4, §4.5).

    ``state`` (..., ≥1) is the state *before* the step (e_y first), ``action`` (..., 1)
    the clipped command and ``departed`` (...) the failure flag of the step's outcome;
    Δt, u_max, w and the penalty come from ``constants``.
    """
    c = constants
    e_y = np.asarray(state, dtype=np.float64)[..., 0]
    u = np.asarray(action, dtype=np.float64)[..., 0]
    cost = (e_y**2 + c.control_weight * (u / c.u_max) ** 2) * c.dt
    return -cost - c.departure_penalty * np.asarray(departed, dtype=np.float64)


def terminal(state: ArrayLike, lane_half_width: float = 1.83) -> np.ndarray:
    """Lane departure: ``|e_y| > W/2`` (the reference point crosses a lane line)."""
    return np.abs(np.asarray(state, dtype=np.float64)[..., 0]) > lane_half_width
