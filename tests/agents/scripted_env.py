"""A Gymnasium env that plays back a script of transitions, whatever the agent does.

For the tests of what the agents accept from an env: every ``reset`` returns the script's
start observation and every ``step`` its next ``(obs, reward, terminated, truncated)``,
unchecked — a NaN reward, an observation of the wrong shape, ``1e308`` — so the agent's own
checks are what is tested. Past the end of the script the episode is truncated.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np


class ScriptedEnv(gym.Env):
    """Plays ``steps`` back after ``start``; the spaces are ``Box(low, high, (obs_dim,))``
    and ``Box(-1, 1, (act_dim,))``.

    Parameters
    ----------
    start : array_like
        What ``reset`` returns.
    steps : sequence of (obs, reward, terminated, truncated)
        What the steps return, in order (repeated from the start after each ``reset``
        when ``repeat``).
    low, high : float
        The observation space's bounds (infinite by default: an unbounded space).
    """

    metadata = {"render_modes": []}  # noqa: RUF012

    def __init__(self, start: Any, steps: Sequence[tuple[Any, Any, Any, Any]], *,
                 low: float = -np.inf, high: float = np.inf, act_dim: int = 1) -> None:
        self.start = start
        self.steps = list(steps)
        obs_dim = len(np.atleast_1d(np.asarray(start, dtype=object)))
        self.observation_space = gym.spaces.Box(low, high, (obs_dim,), dtype=np.float64)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (act_dim,), dtype=np.float64)
        self._i = 0
        self.actions: list[np.ndarray] = []

    def reset(self, *, seed: int | None = None,
              options: dict[str, Any] | None = None) -> tuple[Any, dict[str, Any]]:
        super().reset(seed=seed)
        self._i = 0
        return self.start, {}

    def step(self, action: Any) -> tuple[Any, Any, Any, Any, dict[str, Any]]:
        self.actions.append(np.array(action, dtype=np.float64))
        if self._i >= len(self.steps):
            return self.start, 0.0, False, True, {}
        obs, reward, terminated, truncated = self.steps[self._i]
        self._i += 1
        return obs, reward, terminated, truncated, {}
