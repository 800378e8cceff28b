"""Stable-Baselines3's SAC and TD3 in lazyrl's trial loop: the peers lazyrl is measured against.

``make_agent("sac", env)`` and ``make_agent("td3", env)`` are SB3's algorithms with SB3's own
defaults (``MlpPolicy``; SAC: 100 random steps before learning, one gradient step of a
256-batch per env step; TD3 the same, without action noise, as SB3 ships it), driven by
lazyrl's :meth:`~lazyrl.agents.base.BaseAgent.learn` loop instead of SB3's ``learn``. So they
see the same trials, seeds, step checks, start schedules and greedy evaluations as lazyrl's
agents, and their records have the same columns, which is what an experiment comparing them
needs (``docs/results/README.md``).

Each real step goes into SB3's replay buffer (the action scaled into SB3's [−1, 1] box, a
termination ending the bootstrap and a truncation not), then SB3's ``train`` takes its
gradient steps. Before ``learning_starts`` steps the behaviour action is uniform over the
action box, from the agent's own random stream; ``predict(obs, deterministic=True)`` is the
policy's mean action.

They need the ``bench`` extra (``pip install "lazyrl[bench]"``: SB3 and the CPU build of
torch); without it, making one raises an ``ImportError`` saying so. torch runs on one
thread, as the runner pins BLAS to one thread for every agent. They cannot be saved in a
lazyrl checkpoint: SB3's own files are pickles, which lazyrl never reads.
"""

from __future__ import annotations

import time
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np

from lazyrl.agents.base import BaseAgent
from lazyrl.types import FloatArray, Transition

__all__ = ["ALGORITHMS", "SB3Agent", "make_sac", "make_td3"]

ALGORITHMS = ("sac", "td3")
"""The SB3 algorithms lazyrl wraps."""

BENCH_EXTRA = 'pip install "lazyrl[bench]"'


class _Spaces(gym.Env):
    """An env holding only the spaces: SB3 builds its networks and buffer from them."""

    def __init__(self, observation_space: gym.Space, action_space: gym.Space) -> None:
        self.observation_space = observation_space
        self.action_space = action_space

    def reset(self, *, seed: int | None = None, options: Any = None) -> Any:  # pragma: no cover
        raise RuntimeError("lazyrl drives SB3's buffer itself; this env is never stepped")

    def step(self, action: Any) -> Any:  # pragma: no cover
        raise RuntimeError("lazyrl drives SB3's buffer itself; this env is never stepped")


def _sb3() -> Any:
    try:
        import stable_baselines3
        import torch
    except ImportError as err:
        raise ImportError(f"the sac and td3 agents need Stable-Baselines3 and torch, the "
                          f"bench extra: {BENCH_EXTRA} ({err})") from err
    torch.set_num_threads(1)
    return stable_baselines3


class SB3Agent(BaseAgent):
    """SB3's SAC or TD3 (SB3 defaults) learning through lazyrl's trial loop.

    Parameters
    ----------
    env : gymnasium.Env
        Any env with one-dimensional Box spaces.
    seed : int or None
        Seeds SB3 (torch, its buffer's sampling) and the agent's own streams.
    algo : {"sac", "td3"}
    **sb3_kwargs
        Passed to SB3's constructor (``learning_rate``, ``batch_size``, ...); SB3 checks them.

    Attributes
    ----------
    model : stable_baselines3.SAC or stable_baselines3.TD3
    """

    agent_name: ClassVar[str | None] = None

    def __init__(self, env: gym.Env, seed: int | None = None, *, algo: str = "sac",
                 **sb3_kwargs: Any) -> None:
        super().__init__(env, seed)
        if algo not in ALGORITHMS:
            raise ValueError(f"algo must be one of {ALGORITHMS}, got {algo!r}")
        sb3 = _sb3()
        from stable_baselines3.common.logger import configure

        cls = {"sac": sb3.SAC, "td3": sb3.TD3}[algo]
        self.algo = algo
        self.model = cls("MlpPolicy", _Spaces(env.observation_space, env.action_space),
                         seed=seed, device="cpu", verbose=0, **sb3_kwargs)
        self.model.set_logger(configure(None, []))
        self._train_s = 0.0
        self._trial_train = 0

    def _registered_name(self) -> str | None:
        return self.algo

    def _policy(self, obs: FloatArray, deterministic: bool) -> FloatArray:
        m = self.model
        if not deterministic and m.num_timesteps < m.learning_starts:
            return self.rng.uniform(self.action_low, self.action_high)
        action, _ = m.predict(obs.astype(np.float32), deterministic=deterministic)
        return np.clip(np.asarray(action, dtype=np.float64).reshape(-1), self.action_low,
                       self.action_high)

    def _observe(self, t: Transition, next_action: FloatArray | None) -> None:
        m = self.model
        scaled = m.policy.scale_action(np.asarray(t.action, dtype=np.float32)[None, :])
        m.replay_buffer.add(np.asarray(t.obs, dtype=np.float32)[None, :],
                            np.asarray(t.next_obs, dtype=np.float32)[None, :], scaled,
                            np.array([t.reward], dtype=np.float32),
                            np.array([bool(t.terminated)]), [{}])
        m.num_timesteps += 1
        if m.num_timesteps > m.learning_starts and m.num_timesteps % m.train_freq.frequency == 0:
            t0 = time.perf_counter()
            m.train(gradient_steps=m.gradient_steps, batch_size=m.batch_size)
            self._train_s += time.perf_counter() - t0
            self._trial_train += m.gradient_steps

    def _begin_trial(self, obs: FloatArray) -> None:
        self._train_s, self._trial_train = 0.0, 0

    def _trial_stats(self) -> dict[str, Any]:
        return {"train_s": self._train_s, "gradient_steps": self._trial_train,
                "env_steps": int(self.model.num_timesteps)}

    def save(self, path: Any) -> Any:
        """Refused: an SB3 model is not saved in a lazyrl checkpoint (SB3's own files are
        pickles, which lazyrl never reads back)."""
        raise TypeError(f"a {self.algo} agent cannot be saved in a lazyrl checkpoint; use "
                        f"agent.model.save() for SB3's own format")


def make_sac(env: gym.Env, seed: int | None = None, **kw: Any) -> SB3Agent:
    """SB3's SAC with its defaults (:class:`SB3Agent`)."""
    return SB3Agent(env, seed, algo="sac", **kw)


def make_td3(env: gym.Env, seed: int | None = None, **kw: Any) -> SB3Agent:
    """SB3's TD3 with its defaults (:class:`SB3Agent`)."""
    return SB3Agent(env, seed, algo="td3", **kw)
