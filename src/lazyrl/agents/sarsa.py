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

from lazyrl._validation import check_bool, check_in_box, check_real
from lazyrl.agents.base import BaseAgent
from lazyrl.agents.exploration import GaussianExploration, observation_box
from lazyrl.types import FloatArray


class SarsaAgent(BaseAgent):
    """Base of ``kr-q``/``lwr-q``, ``nn-q`` and the model-based agents (see module docstring).

    Subclasses set ``self.exploration``, ``obs_low``/``obs_high`` (the scale bounds) and
    ``_obs_box`` in their constructor; every observation is validated and clipped into
    ``_obs_box`` before the learner sees it, and :meth:`check_transition` validates what
    ``update`` is given.
    """

    exploration: GaussianExploration
    obs_low: FloatArray
    obs_high: FloatArray
    _obs_box: tuple[FloatArray, FloatArray] | None = None
    """Where observations are clipped (:func:`~lazyrl.agents.exploration.observation_box`);
    subclasses set it from ``obs_low``/``obs_high`` in their constructor."""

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
        """One SARSA backup of a real transition (§2), after :meth:`check_transition`."""

    @abc.abstractmethod
    def _update(
        self,
        obs: FloatArray,
        action: FloatArray,
        reward: float,
        next_obs: FloatArray,
        terminated: bool,
        next_action: FloatArray | None,
    ) -> Any:
        """:meth:`update` of a transition already checked (``learn`` checks each step once,
        as it comes from the env)."""

    def _check_obs(self, obs: Any, name: str = "observation") -> FloatArray:
        if self._obs_box is None:  # an agent saved before the box existed
            self._obs_box = observation_box(self.observation_space, self.obs_low, self.obs_high)
        return np.clip(super()._check_obs(obs, name), *self._obs_box)

    def check_transition(
        self,
        obs: Any,
        action: Any,
        reward: Any,
        next_obs: Any,
        terminated: Any,
        next_action: Any,
    ) -> tuple[FloatArray, FloatArray, float, FloatArray, bool, FloatArray | None]:
        """Validate one transition as :meth:`update` takes it; nothing is changed.

        Observations as :meth:`predict` takes them (clipped into the observation box),
        actions of shape ``(act_dim,)`` inside the action box (up to float32 rounding:
        the agent's own actions always are), a finite real reward and a bool
        ``terminated``; ``next_action`` may be ``None`` only when the step terminated or
        is not bootstrapped.

        Raises
        ------
        TypeError, ValueError
            Naming the argument and the bad value.
        """
        return (
            self._check_obs(obs, "obs"),
            check_in_box(action, self.action_low, self.action_high, "action"),
            check_real(reward, "reward"),
            self._check_obs(next_obs, "next_obs"),
            check_bool(terminated, "terminated"),
            None if next_action is None else check_in_box(
                next_action, self.action_low, self.action_high, "next_action"),
        )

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
        self._update(obs, action, reward, next_obs, terminated, next_action)

    def _end_trial(self) -> None:
        self.exploration.end_trial()
