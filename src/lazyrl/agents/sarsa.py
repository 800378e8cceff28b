"""The frame the learning agents share: greedy action plus exploration, SARSA update (§2).

:class:`SarsaAgent` turns two methods of a Q-learner — ``greedy_action(obs)`` and
``update(obs, action, reward, next_obs, terminated, next_action)`` — into BaseAgent's
hooks: the policy is the greedy action (clipped into the box) with the Gaussian exploration
noise of :class:`~lazyrl.agents.exploration.GaussianExploration` when not deterministic, each
real transition is one SARSA update, and the noise decays after every trial.
"""

from __future__ import annotations

import abc
from typing import Any

import numpy as np

from lazyrl.agents.base import BaseAgent
from lazyrl.agents.exploration import GaussianExploration
from lazyrl.types import FloatArray


class SarsaAgent(BaseAgent):
    """Base of ``kr-q``/``lwr-q``, ``nn-q`` and the model-based agents (see module docstring).

    Subclasses set ``self.exploration`` in their constructor.
    """

    exploration: GaussianExploration

    @abc.abstractmethod
    def greedy_action(self, obs: FloatArray) -> tuple[FloatArray, Any]:
        """``(argmax_a Q(obs, a), its value)`` for one observation."""

    @abc.abstractmethod
    def update(
        self,
        obs: FloatArray,
        action: FloatArray,
        reward: float,
        next_obs: FloatArray,
        terminated: bool,
        next_action: FloatArray | None,
    ) -> Any:
        """One SARSA backup of a real transition (§2)."""

    def _policy(self, obs: FloatArray, deterministic: bool) -> FloatArray:
        action = np.asarray(self.greedy_action(obs)[0], dtype=np.float64)
        action = np.clip(action, self.action_low, self.action_high)
        if deterministic:
            return action
        return self.exploration.perturb(action, self.rng)

    def _observe(
        self,
        obs: FloatArray,
        action: FloatArray,
        reward: float,
        next_obs: FloatArray,
        terminated: bool,
        next_action: FloatArray | None,
    ) -> None:
        self.update(obs, action, reward, next_obs, terminated, next_action)

    def _end_trial(self) -> None:
        self.exploration.end_trial()
