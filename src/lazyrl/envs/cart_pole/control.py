"""Cart-pole's reference law: LQR about the upright equilibrium (docs/domains.md §3.5)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np

from lazyrl._validation import check_discount
from lazyrl.envs.cart_pole.dynamics import linearize
from lazyrl.envs.cart_pole.env import ContinuousCartPoleEnv
from lazyrl.envs.control import LinearFeedback, unwrapped_env


def lqr_controller(env: gym.Env, gamma: float = 1.0) -> LinearFeedback:
    """The LQR law ``F = −K·(x, ẋ, θ, θ̇)`` of a cart-pole env (clip it to ``±force_max``).

    The model is :func:`~lazyrl.envs.cart_pole.dynamics.linearize` (the Jacobian of the
    Euler step at upright); the weights match the reward's quadratic terms
    (docs/domains.md §3.5): ``Q = diag(0.01, 0.01, 1, 0.1)`` on ``(x, ẋ, θ, θ̇)`` and
    ``R = 0.001 / force_max² = 10⁻⁵`` on F (read from the env's ``cost_weights``).

    Parameters
    ----------
    env : gymnasium.Env
        A :class:`~lazyrl.envs.cart_pole.env.ContinuousCartPoleEnv`, possibly wrapped.
    gamma : float
        Discount in (0, 1] (default 1).

    Returns
    -------
    LinearFeedback
        ``K`` (1, 4), ``P`` (4, 4) the Riccati solution of the linear model.

    Raises
    ------
    TypeError
        If ``env`` is not a cart-pole env.
    """
    base = unwrapped_env(env, ContinuousCartPoleEnv, "cart_pole.lqr_controller")
    A, B = linearize(base.physics())
    w = base.cost_weights
    Q = np.diag(w[:4])
    R = np.array([[w[4] / base.force_max**2]])
    return LinearFeedback.solve(A, B, Q, R, check_discount(gamma))
