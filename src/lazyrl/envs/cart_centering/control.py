"""Cart-centering's reference law: the LQR "optimal policy" of Figure 1 (docs/domains.md
§2.8)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np

from lazyrl._validation import check_discount
from lazyrl.envs.cart_centering.dynamics import zoh_matrices
from lazyrl.envs.cart_centering.env import CartCenteringEnv
from lazyrl.envs.control import LinearFeedback, unwrapped_env


def lqr_controller(env: gym.Env, gamma: float = 1.0) -> LinearFeedback:
    """The LQR law ``a = −K·(x, v)`` of a cart-centering env (clip it to ``±a_max``).

    The gain solves the discrete Riccati equation of the exact ZOH model (docs/domains.md
    §2.8) with ``Q = diag(1, 0)`` and ``R = 1``. The env's reward is this quadratic cost times
    Δt (docs/domains.md §2.3); a common factor on Q and R leaves K unchanged, so only the cost-to-go
    scales: the law's ``cost_scale`` is Δt, and the undiscounted return from ``(x₀, v₀)``
    without clipping is ``−Δt·sᵀ P s``, e.g. ``−1.5177·x₀²`` on CC-A.

    Parameters
    ----------
    env : gymnasium.Env
        A cart-centering env, possibly wrapped (its constants are read from
        ``env.unwrapped``).
    gamma : float
        Discount in (0, 1]; 1 (the default) is the reference line of docs/domains.md §7.1.

    Returns
    -------
    LinearFeedback
        ``K`` (1, 2) on ``(x, v)``; ``P`` (2, 2) the Riccati solution.

    Raises
    ------
    TypeError
        If ``env`` is not a cart-centering env.
    """
    base = unwrapped_env(env, CartCenteringEnv, "cart_centering.lqr_controller",
                         "cart-centering env")
    A, B = zoh_matrices(base.dt)
    return LinearFeedback.solve(A, B, np.diag([1.0, 0.0]), np.eye(1), check_discount(gamma),
                                cost_scale=base.dt)
