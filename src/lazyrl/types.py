"""Shared types: array aliases, transition batches and the agent protocol.

The agent interface follows Stable-Baselines3 where it can: ``predict`` maps an
observation to an action and ``learn`` continues where the previous call stopped.
Unlike SB3, ``predict`` returns the action alone — no agent in lazyrl carries a
recurrent state, so there is no ``(action, state)`` pair.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple, Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
"""A float64 array; shapes are documented where it is used."""

TrialStats = dict[str, Any]
"""One trial's record: ``trial``, ``return``, ``length``, ``wall_s``, domain event
counts and the agent's own statistics (instances, updates, backups, ...)."""

TrialCallback = Callable[[TrialStats], "bool | None"]
"""Called after every trial with its record; returning ``False`` stops ``learn``."""


class Transition(NamedTuple):
    """One transition (``obs (obs_dim,)``, a float reward, a bool ``terminated``, as the
    agents' loop passes it), or a batch of them with a leading axis ``n``.

    Attributes
    ----------
    obs : (obs_dim,) or (n, obs_dim) array
    action : (act_dim,) or (n, act_dim) array
    reward : float or (n,) array
    next_obs : (obs_dim,) or (n, obs_dim) array
    terminated : bool or (n,) bool array
        True when the step ended the episode in failure (not a time limit).
    """

    obs: FloatArray
    action: FloatArray
    reward: FloatArray | float
    next_obs: FloatArray
    terminated: NDArray[np.bool_] | bool


@runtime_checkable
class Agent(Protocol):
    """What every lazyrl agent offers (reference controllers and learners alike)."""

    history_: list[TrialStats]
    """One record per trial learned so far, across all ``learn`` calls."""

    def predict(self, obs: Any, deterministic: bool = True) -> FloatArray:
        """Return the action for one observation (the action alone: no recurrent state)."""
        ...

    def learn(self, env: Any, trials: int = 1, callback: TrialCallback | None = None) -> Agent:
        """Learn for ``trials`` episodes on ``env``; a second call continues."""
        ...
