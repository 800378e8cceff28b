"""Tailgating: follow a lead car as fast as possible without tailgating, and its reference
laws (docs/domains.md §5).

* :mod:`~lazyrl.envs.tailgating.dynamics` — the two-car kinematics as pure functions
  (:func:`transition`, :func:`reward`, :func:`terminal`, :func:`safe_distance`,
  :func:`lead_acceleration`) and the constants they share (:class:`TailgatingConstants`,
  :data:`DEFAULTS`);
* :mod:`~lazyrl.envs.tailgating.env` — :class:`TailgatingEnv`;
* :mod:`~lazyrl.envs.tailgating.control` — the Intelligent Driver Model
  (:func:`idm_acceleration`, :class:`IDMLaw`, :func:`idm_controller`) and the
  constant-time-gap law (:class:`TimeGapLaw`, :func:`time_gap_controller`), which the
  ``idm`` and ``time-gap`` agents wrap.
"""

from __future__ import annotations

from lazyrl.envs.tailgating.control import (
    IDMLaw,
    TimeGapLaw,
    idm_acceleration,
    idm_controller,
    time_gap_controller,
)
from lazyrl.envs.tailgating.dynamics import (
    DEFAULTS,
    TailgatingConstants,
    lead_acceleration,
    reward,
    safe_distance,
    terminal,
    transition,
)
from lazyrl.envs.tailgating.env import TailgatingEnv

__all__ = [
    "DEFAULTS",
    "IDMLaw",
    "TailgatingConstants",
    "TailgatingEnv",
    "TimeGapLaw",
    "idm_acceleration",
    "idm_controller",
    "lead_acceleration",
    "reward",
    "safe_distance",
    "terminal",
    "time_gap_controller",
    "transition",
]
