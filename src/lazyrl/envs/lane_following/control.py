"""Lane following's reference law: LQR on the linearised error model plus curvature
feed-forward (docs/domains.md §4.7)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from numpy.typing import ArrayLike

from lazyrl._validation import check_discount
from lazyrl.envs.control import discrete_lqr, unwrapped_env
from lazyrl.envs.lane_following.dynamics import DEFAULTS, LaneFollowingConstants
from lazyrl.envs.lane_following.env import LaneFollowingEnv
from lazyrl.types import FloatArray


def lqr_gain(constants: LaneFollowingConstants = DEFAULTS, gamma: float = 1.0) -> FloatArray:
    """Discrete LQR gain on the Euler-linearised error model (docs/domains.md §4.7).

    About the feed-forward steering δ_ff = atan(Lκ) (and κ ≈ 0 for the gain):
    ``e_y' = e_y + vΔt·e_ψ``, ``e_ψ' = e_ψ + (vΔt/L)·δ̃`` and, with the lag,
    ``δ̃' = (1 − Δt/τ)δ̃ + (Δt/τ)ũ``; weights from the reward, Q = diag(Δt, 0[, 0]),
    R = w·Δt/u_max²; discounted through :func:`~lazyrl.envs.control.discrete_lqr`.

    Parameters
    ----------
    constants : LaneFollowingConstants
        Δt, v, L, u_max, w and τ_δ (``None``: no steering lag, a gain of two entries).
    gamma : float
        Discount of the LQR objective.

    Returns
    -------
    K : ndarray, shape (2,) or (3,)
        ``u = δ_ff − K·x̃`` on (e_y, e_ψ[, δ − δ_ff]); K ≈ [0.068, 0.696] by default.
    """
    c = constants
    dt, v, L, tau_delta = c.dt, c.speed, c.wheelbase, c.tau_delta
    if tau_delta is None:
        a = np.array([[1.0, v * dt], [0.0, 1.0]])
        b = np.array([[0.0], [v * dt / L]])
    else:
        a = np.array([[1.0, v * dt, 0.0], [0.0, 1.0, v * dt / L], [0.0, 0.0, 1.0 - dt / tau_delta]])
        b = np.array([[0.0], [0.0], [dt / tau_delta]])
    q = np.zeros((a.shape[0], a.shape[0]))
    q[0, 0] = dt
    r = np.array([[c.control_weight * dt / c.u_max**2]])
    return discrete_lqr(a, b, q, r, gamma)[0][0]


class LaneKeepingLaw:
    """``u = atan(L·κ) − K·(e_y, e_ψ[, δ − atan(L·κ)])``: feedback on the errors about the
    curvature feed-forward (docs/domains.md §4.7); clip it to ``±u_max``.

    Parameters
    ----------
    gain : array_like, shape (2,) or (3,)
        K on ``(e_y, e_ψ[, δ − δ_ff])`` (:func:`lqr_gain`); three entries with the
        env's steering lag, whose steering angle δ is the observation's fifth entry.
    wheelbase : float
        L [m] of the feed-forward ``δ_ff = atan(L·κ)``, κ the observation's third entry.
    """

    def __init__(self, gain: ArrayLike, wheelbase: float) -> None:
        self.gain: FloatArray = np.asarray(gain, dtype=np.float64)
        self.wheelbase = float(wheelbase)
        self.steering_lag = self.gain.shape == (3,)

    def __call__(self, obs: FloatArray) -> FloatArray:
        """The steering command for ``obs = (e_y, e_ψ, κ, κ_ahead[, δ])``, unclipped."""
        delta_ff = np.arctan(self.wheelbase * obs[2])
        x = obs[:2] if not self.steering_lag else np.array([obs[0], obs[1], obs[4] - delta_ff])
        return np.array([delta_ff - float(self.gain @ x)])


def lqr_controller(env: gym.Env, gamma: float = 1.0) -> LaneKeepingLaw:
    """The lane-following reference law of an env: :class:`LaneKeepingLaw` with the gain
    :func:`lqr_gain` of the env's constants (the steering state enters K when the env's lag
    is on, docs/domains.md §4.7).

    Parameters
    ----------
    env : gymnasium.Env
        A :class:`~lazyrl.envs.lane_following.env.LaneFollowingEnv`, possibly wrapped.
    gamma : float
        Discount of the LQR objective; 1 (undiscounted) for the reference line
        (docs/domains.md §7.1).

    Raises
    ------
    TypeError
        If ``env`` is not a lane-following env.
    """
    base = unwrapped_env(env, LaneFollowingEnv, "lane_following.lqr_controller")
    gain = lqr_gain(base.constants, check_discount(gamma))
    return LaneKeepingLaw(gain, base.wheelbase)
