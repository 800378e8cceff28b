"""The frame every learning agent shares: a Q-learner, exploration, the SARSA step (paper §2).

:class:`SarsaAgent` owns everything the learners have in common — the observation bounds and
the box observations are clipped into, the discount γ, the Gaussian exploration noise, the
SARSA target ``r + γ (1 − terminated) Q̂(s′, a′)``, the per-trial counters — and holds a
*learner* (:class:`QLearner`) that supplies the Q-function: ``q_value``, ``greedy_action``
and ``td_update``. ``kr-q``/``lwr-q`` hold an instance memory
(:class:`~lazyrl.agents.instance_sarsa.InstanceLearner`), ``nn-q`` a network
(:class:`~lazyrl.agents.neural_q.NeuralQFunction`); the model-based agents hold an instance
memory plus a model and a planner.
"""

from __future__ import annotations

from typing import Any, Protocol

import gymnasium as gym
import numpy as np

from lazyrl._validation import check_bool, check_discount, check_in_box, check_real
from lazyrl.agents.base import BaseAgent
from lazyrl.agents.exploration import GaussianExploration, observation_box, resolve_obs_bounds
from lazyrl.agents.settings import ExplorationConfig
from lazyrl.types import FloatArray, Transition

__all__ = ["QLearner", "SarsaAgent", "TDResult"]


class TDResult(Protocol):
    """What a learner's TD update reports."""

    @property
    def td_error(self) -> float:
        """``target − Q̂(s, a)`` before the update."""
        ...

    @property
    def inserted(self) -> bool:
        """Whether the update stored a new instance (always ``False`` for a network)."""
        ...


class QLearner(Protocol):
    """The Q-function a :class:`SarsaAgent` learns with."""

    def q_value(self, obs: FloatArray, action: FloatArray) -> float:
        """``Q̂(s, a)`` of one observation and action."""
        ...

    def greedy_action(self, obs: FloatArray) -> tuple[FloatArray, Any]:
        """``(argmax_a Q̂(s, a), its value)`` over the action box."""
        ...

    def td_update(self, obs: FloatArray, action: FloatArray, target: float) -> TDResult:
        """Move ``Q̂(s, a)`` toward ``target`` (paper §2)."""
        ...

    def trial_record(self, counts: dict[str, Any]) -> dict[str, Any]:
        """The trial's record of the learner's statistics, ``counts`` (``updates``,
        ``inserts``, ``mean_abs_td``, ``exploration_sigma``) included as it sees fit."""
        ...


class SarsaAgent(BaseAgent):
    """SARSA over a Q-learner, with exploration (paper §2; see the module docstring).

    Parameters
    ----------
    env : gymnasium.Env
        Any env with one-dimensional Box observation and finite Box action spaces.
    seed : int or None
        Seeds the agent's random streams and the first ``reset``.
    exploration : ExplorationConfig
        The Gaussian exploration noise (:class:`~lazyrl.agents.settings.ExplorationConfig`).
    gamma : float
        Discount factor γ.
    obs_bounds : None or (low, high)
        The box observations are scaled by; default the env's ``scale_bounds`` (finite
        observation-space bounds for another env, :func:`~lazyrl.agents.exploration.
        resolve_obs_bounds`).

    Attributes
    ----------
    learner : QLearner
        Set by the subclass's constructor.
    n_updates_, n_inserts_ : int
        SARSA updates of real transitions, and the instances they stored, over the agent's
        life.

    Notes
    -----
    Observations are clipped into :func:`~lazyrl.agents.exploration.observation_box` (the
    observation space, at most 1000 widths of ``obs_bounds`` beyond them) before the learner
    sees them.
    """

    learner: QLearner
    _obs_box: tuple[FloatArray, FloatArray] | None = None

    def __init__(self, env: gym.Env, seed: int | None, *, exploration: ExplorationConfig,
                 gamma: float, obs_bounds: Any) -> None:
        super().__init__(env, seed)
        self.gamma = check_discount(gamma)
        self.exploration = GaussianExploration(self.action_low, self.action_high, exploration)
        self.obs_low, self.obs_high = resolve_obs_bounds(env, obs_bounds, self.obs_dim)
        self._obs_box = observation_box(self.observation_space, self.obs_low, self.obs_high)
        self.n_updates_ = 0
        self.n_inserts_ = 0
        self._reset_trial_counters()

    # -- the learner's interface --------------------------------------------------------

    def greedy_action(self, obs: FloatArray) -> tuple[FloatArray, Any]:
        """The learner's greedy action at ``obs`` and its value."""
        return self.learner.greedy_action(obs)

    def sarsa_target(self, t: Transition, next_action: FloatArray | None) -> float:
        """``r + γ (1 − terminated) Q̂(s′, a′)`` (paper §2); a terminal step does not
        bootstrap."""
        if t.terminated or next_action is None:
            return float(t.reward)
        return float(t.reward) + self.gamma * self.learner.q_value(t.next_obs, next_action)

    def update(self, obs: Any, action: Any, reward: Any, next_obs: Any, terminated: Any,
               next_action: Any) -> TDResult:
        """One SARSA backup of a real transition (paper §2), after checking it.

        The target is computed on the Q-function as it is before the update.

        Returns
        -------
        TDResult
            The learner's record (the TD error; the instance memory's adds the changed ids,
            their ΔQ and whether it stored the example).

        Raises
        ------
        TypeError, ValueError
            For a bad transition (:meth:`check_transition`), before anything changes.
        """
        return self._update(*self.check_transition(obs, action, reward, next_obs, terminated,
                                                    next_action))

    def check_transition(self, obs: Any, action: Any, reward: Any, next_obs: Any,
                         terminated: Any, next_action: Any) -> tuple[Transition,
                                                                     FloatArray | None]:
        """Validate one transition as :meth:`update` takes it; nothing is changed.

        Observations as :meth:`predict` takes them (clipped into the observation box),
        actions of shape ``(act_dim,)`` inside the action box (up to float32 rounding), a
        finite real reward and a bool ``terminated``; ``next_action`` may be ``None`` only
        when the step is not bootstrapped.

        Raises
        ------
        TypeError, ValueError
            Naming the argument and the bad value.
        """
        t = Transition(
            self._check_obs(obs, "obs"),
            check_in_box(action, self.action_low, self.action_high, "action"),
            check_real(reward, "reward"),
            self._check_obs(next_obs, "next_obs"),
            check_bool(terminated, "terminated"),
        )
        return t, None if next_action is None else check_in_box(
            next_action, self.action_low, self.action_high, "next_action")

    def _update(self, t: Transition, next_action: FloatArray | None) -> TDResult:
        """:meth:`update` of a checked transition (``learn`` checks each step once, as it
        comes from the env)."""
        result = self.learner.td_update(t.obs, t.action, self.sarsa_target(t, next_action))
        self._count(result)
        return result

    def _count(self, result: TDResult) -> None:
        """The agent's and the trial's counts of one update."""
        self.n_updates_ += 1
        self._trial_updates += 1
        if result.inserted:
            self.n_inserts_ += 1
            self._trial_inserts += 1
        self._trial_abs_td += abs(float(result.td_error))

    # -- BaseAgent hooks ----------------------------------------------------------------

    def _check_obs(self, obs: Any, name: str = "observation") -> FloatArray:
        if self._obs_box is None:  # a checkpoint saved before the box existed
            self._obs_box = observation_box(self.observation_space, self.obs_low, self.obs_high)
        return np.clip(super()._check_obs(obs, name), *self._obs_box)

    def _policy(self, obs: FloatArray, deterministic: bool) -> FloatArray:
        greedy = self.greedy_action(obs)[0]
        if deterministic:
            return np.clip(np.asarray(greedy, dtype=np.float64), self.action_low,
                           self.action_high)
        return self._explore(greedy)

    def _explore(self, greedy: Any) -> FloatArray:
        """The behaviour action from a greedy one: clipped into the box, then perturbed by
        the exploration noise (one draw from the agent's random stream)."""
        action = np.clip(np.asarray(greedy, dtype=np.float64), self.action_low,
                         self.action_high)
        return self.exploration.perturb(action, self.rng)

    def _observe(self, t: Transition, next_action: FloatArray | None) -> None:
        self._update(t, next_action)

    def _reset_trial_counters(self) -> None:
        self._trial_updates = 0
        self._trial_inserts = 0
        self._trial_abs_td = 0.0
        self._trial_sigma = float(np.mean(self.exploration.sigma))

    def _begin_trial(self, obs: FloatArray) -> None:
        self._reset_trial_counters()

    def _end_trial(self) -> None:
        self.exploration.end_trial()

    def _trial_stats(self) -> dict[str, Any]:
        updates = self._trial_updates
        return self.learner.trial_record({
            "updates": updates,
            "inserts": self._trial_inserts,
            "mean_abs_td": self._trial_abs_td / updates if updates else 0.0,
            "exploration_sigma": self._trial_sigma,
        })
