"""Lane following on a curved highway, and its LQR reference (docs/domains.md §4).

* :mod:`~lazyrl.envs.lane_following.dynamics` — the kinematic bicycle in road coordinates
  as pure functions (:func:`transition`, :func:`reward`, :func:`terminal`) and the
  constants they share (:class:`LaneFollowingConstants`, :data:`DEFAULTS`);
* :mod:`~lazyrl.envs.lane_following.road` — :class:`Road`, the random highway;
* :mod:`~lazyrl.envs.lane_following.env` — :class:`LaneFollowingEnv`;
* :mod:`~lazyrl.envs.lane_following.control` — :func:`lqr_gain`, :class:`LaneKeepingLaw`
  and :func:`lqr_controller`, the reference law (the ``lqr`` agent wraps it).
"""

from __future__ import annotations

from lazyrl.envs.lane_following.control import LaneKeepingLaw, lqr_controller, lqr_gain
from lazyrl.envs.lane_following.dynamics import (
    DEFAULTS,
    LaneFollowingConstants,
    reward,
    terminal,
    transition,
)
from lazyrl.envs.lane_following.env import LaneFollowingEnv
from lazyrl.envs.lane_following.road import Road

__all__ = [
    "DEFAULTS",
    "LaneFollowingConstants",
    "LaneFollowingEnv",
    "LaneKeepingLaw",
    "Road",
    "lqr_controller",
    "lqr_gain",
    "reward",
    "terminal",
    "transition",
]
