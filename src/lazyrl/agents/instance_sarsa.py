"""``kr-q`` and ``lwr-q``: model-free SARSA over the instance-based Q-function (paper §2).

Every real transition ``(s, a, r, s', a')`` gives the SARSA target
``r + γ (1 − terminated) Q̂(s', a')`` (a' is the action the agent is about to take, chosen
by the exploration policy); the stored neighbours of ``(s, a)`` move toward it,
``Q_i ← Q_i + α δ ∂Q̂(s, a)/∂Q_i``, and the example is stored when the memory could not
already predict it (paper §2, ``docs/design.md §3.9–§3.10``). Both smoothers of the paper
are offered: kernel regression (``kr-q``, the one the paper keeps after paper §2) and locally
weighted regression (``lwr-q``, "slightly closer to optimal" in Figure 1). The memory is
:class:`lazyrl.memory.InstanceQ`; :class:`InstanceLearner` gives it the learner interface of
:class:`~lazyrl.agents.sarsa.SarsaAgent`, which runs the SARSA loop.
"""

from __future__ import annotations

from typing import Any, ClassVar

import gymnasium as gym
import numpy as np

from lazyrl.agents.sarsa import SarsaAgent
from lazyrl.agents.settings import ExplorationConfig, MemoryConfig, resolve
from lazyrl.memory import InstanceQ, UpdateResult
from lazyrl.types import FloatArray, Transition

__all__ = ["LEARNER_MEMORY", "InstanceLearner", "InstanceSarsa", "instance_memory"]

LEARNER_MEMORY = MemoryConfig(ridge=1.0)
"""The memory of the learning agents: :class:`~lazyrl.memory.config.MemoryConfig`'s defaults
but LWR's relative ridge, 1.0 instead of 10⁻³ (KR does not use it). Why, measured on CC-A
with the Figure 1 schedule: ``docs/results/README.md`` ("LWR's ridge")."""


class InstanceLearner:
    """An :class:`~lazyrl.memory.InstanceQ` as a :class:`~lazyrl.agents.sarsa.QLearner`.

    Parameters
    ----------
    memory : InstanceQ
    """

    def __init__(self, memory: InstanceQ) -> None:
        self.memory = memory

    def q_value(self, obs: FloatArray, action: FloatArray) -> float:
        """``Q̂(s, a)`` by the memory's smoother."""
        return float(self.memory.predict(obs, action)[0])

    def greedy_action(self, obs: FloatArray) -> tuple[FloatArray, Any]:
        """The memory's greedy action at ``obs`` and its value."""
        return self.memory.greedy_action(obs)

    def td_update(self, obs: FloatArray, action: FloatArray, target: float) -> UpdateResult:
        """:meth:`InstanceQ.update <lazyrl.memory.InstanceQ.update>`: the neighbours move by
        ``α δ g_i`` and the example is stored if it is novel."""
        return self.memory.update(obs, action, target)

    def trial_record(self, counts: dict[str, Any]) -> dict[str, Any]:
        """The memory's size, then the agent's counts."""
        return {"instances": int(self.memory.n_instances), **counts}


def instance_memory(agent: SarsaAgent, config: MemoryConfig) -> InstanceQ:
    """The instance memory of a learning agent: scaled by its observation bounds and action
    box, with its own random stream (spawned from the agent's seed)."""
    rng = np.random.default_rng(agent._spare_stream.spawn(1)[0])
    return InstanceQ(agent.obs_low, agent.obs_high, agent.action_low, agent.action_high,
                     config, rng=rng)


class InstanceSarsa(SarsaAgent):
    """SARSA with an instance-based Q-function (paper §2; ``docs/design.md §3``).

    Parameters
    ----------
    env : gymnasium.Env
        Any env with one-dimensional Box observation and finite Box action spaces.
    seed : int or None
        Seeds the exploration noise, the memory's random stream and the first ``reset``.
    memory : MemoryConfig, mapping or None
        The memory's settings (:class:`~lazyrl.memory.config.MemoryConfig`); ``None`` for
        :data:`LEARNER_MEMORY`.
    exploration, gamma, obs_bounds
        As :class:`~lazyrl.agents.sarsa.SarsaAgent` (0.99 for ``gamma``).
    **settings
        Flat names of the settings (``tau=0.2``, ``exploration_scale=0.2``;
        :mod:`lazyrl.agents.settings`).

    Attributes
    ----------
    memory : InstanceQ
        The instance store.
    """

    COMPONENTS: ClassVar[tuple[str, ...]] = ("memory", "exploration")
    """The settings components it takes (:mod:`lazyrl.agents.settings`)."""
    TOP: ClassVar[tuple[str, ...]] = ("gamma", "obs_bounds")
    """Its own keywords."""

    def __init__(self, env: gym.Env, seed: int | None = None, *,
                 memory: MemoryConfig | dict[str, Any] | None = None,
                 exploration: ExplorationConfig | dict[str, Any] | None = None,
                 gamma: float = 0.99, obs_bounds: Any = None, **settings: Any) -> None:
        configs = resolve({"memory": memory, "exploration": exploration}, settings,
                          {"memory": LEARNER_MEMORY})
        super().__init__(env, seed, exploration=configs["exploration"], gamma=gamma,
                         obs_bounds=obs_bounds)
        self.memory = instance_memory(self, configs["memory"])
        self.learner = InstanceLearner(self.memory)

    def _step(self, t: Transition) -> FloatArray | None:
        """The real SARSA step as one memory call (:meth:`InstanceQ.sarsa_step
        <lazyrl.memory.InstanceQ.sarsa_step>`): the greedy search at s′, this agent's
        exploration, Q̂(s′, a′) and the update at (s, a), the same numbers and random draws
        as :meth:`_act` then :meth:`_observe` (which a learner other than the memory's
        still takes)."""
        if type(self.learner) is not InstanceLearner:
            return super()._step(t)
        next_action, result = self.memory.sarsa_step(t.obs, t.action, float(t.reward),
                                                     t.next_obs, bool(t.terminated), self.gamma,
                                                     self._explore)
        self._count(result)
        return next_action

    def _registered_name(self) -> str:
        return f"{self.memory.smoother}-q"
