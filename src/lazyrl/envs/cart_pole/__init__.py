"""Cart-pole balancing with a continuous force, and its LQR reference (docs/domains.md
§3).

* :mod:`~lazyrl.envs.cart_pole.dynamics` — the constants and the true dynamics as pure
  functions (:func:`transition`, :func:`reward`, :func:`running_cost`, :func:`terminal`)
  and :func:`linearize`, the Jacobian at upright;
* :mod:`~lazyrl.envs.cart_pole.env` — :class:`ContinuousCartPoleEnv`;
* :mod:`~lazyrl.envs.cart_pole.control` — :func:`lqr_controller`, the reference law (the
  ``lqr`` agent wraps it).
"""

from __future__ import annotations

from lazyrl.envs.cart_pole.control import lqr_controller
from lazyrl.envs.cart_pole.dynamics import (
    COST_WEIGHTS,
    FORCE_MAX,
    GRAVITY,
    LENGTH,
    MASSCART,
    MASSPOLE,
    TAU,
    THETA_THRESHOLD,
    X_THRESHOLD,
    linearize,
    reward,
    running_cost,
    terminal,
    transition,
)
from lazyrl.envs.cart_pole.env import ContinuousCartPoleEnv

__all__ = [
    "COST_WEIGHTS",
    "FORCE_MAX",
    "GRAVITY",
    "LENGTH",
    "MASSCART",
    "MASSPOLE",
    "TAU",
    "THETA_THRESHOLD",
    "X_THRESHOLD",
    "ContinuousCartPoleEnv",
    "linearize",
    "lqr_controller",
    "reward",
    "running_cost",
    "terminal",
    "transition",
]
