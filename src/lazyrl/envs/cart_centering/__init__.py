"""Cart-centering, the double integrator, and its LQR reference (docs/domains.md §2).

* :mod:`~lazyrl.envs.cart_centering.dynamics` — the true dynamics as pure functions
  (:func:`transition`, :func:`reward`, :func:`terminal`, :func:`in_world`,
  :func:`zoh_matrices`), for the env, tests and the DPN structure;
* :mod:`~lazyrl.envs.cart_centering.env` — :class:`CartCenteringEnv` (Figure 3's CC-B) and
  :class:`CartCenteringSmallEnv` (Figure 1's CC-A);
* :mod:`~lazyrl.envs.cart_centering.control` — :func:`lqr_controller`, Figure 1's
  "optimal policy" line as a law (the ``lqr`` agent wraps it).
"""

from __future__ import annotations

from lazyrl.envs.cart_centering.control import lqr_controller
from lazyrl.envs.cart_centering.dynamics import (
    in_world,
    reward,
    terminal,
    transition,
    zoh_matrices,
)
from lazyrl.envs.cart_centering.env import CartCenteringEnv, CartCenteringSmallEnv

__all__ = [
    "CartCenteringEnv",
    "CartCenteringSmallEnv",
    "in_world",
    "lqr_controller",
    "reward",
    "terminal",
    "transition",
    "zoh_matrices",
]
