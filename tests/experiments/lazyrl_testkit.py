"""A tiny env and tiny agents for the experiment tests (importable in loky workers too).

``Drift``: a 1-D state ``x`` pushed by ``a ∈ [-1, 1]``, ``x' = x + 0.1·a``, reward
``-x²``, failure (event ``out``) when ``|x| > 1``; ``reset(options={"state": (x0,)})``
sets the start, otherwise ``x0 ~ U[-0.5, 0.5]`` from the env's seeded generator. Every
reset is logged in ``Drift.resets`` (per process) so the tests can see the starts.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.envs.registration import register, registry

from lazyrl.agents import BaseAgent, register_agent
from lazyrl.envs import LazyEnv
from lazyrl.experiments import (
    AgentConfig,
    EnvConfig,
    EvalConfig,
    ExperimentConfig,
    ReferenceConfig,
)

DRIFT_ID = "lazyrl-test/Drift-v0"


class Drift(LazyEnv):
    state_names = ("x",)
    action_names = ("a",)
    events = ("out", "near")
    failure_events = ("out",)
    resets: list[float] = []  # noqa: RUF012  (a per-process log, on purpose)

    def __init__(self, gain: float = 0.1) -> None:
        self.gain = gain
        self.observation_space = gym.spaces.Box(-2.0, 2.0, shape=(1,), dtype=np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)
        self._scale_bounds = (np.array([-1.0]), np.array([1.0]))
        self.x = 0.0

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        start = self._start_state_option(options)
        self.x = float(start[0]) if start is not None else float(self.np_random.uniform(-0.5, 0.5))
        Drift.resets.append(self.x)
        return np.array([self.x], dtype=np.float32), self._events_info()

    def step(self, action: Any):
        a = float(self._clip_action(action)[0])
        reward = -(self.x**2)
        self.x += self.gain * a + 0.01 * float(self.np_random.standard_normal())
        out = abs(self.x) > 1.0
        info = self._events_info(out=out, near=abs(self.x) < 0.05)
        return np.array([self.x], dtype=np.float32), reward, out, False, info


class Steady(BaseAgent):
    """Acts ``-level·sign(x)`` plus its own noise; reports a count of steps seen."""

    def __init__(
        self,
        env: gym.Env,
        seed: int | None = None,
        level: float = 0.5,
        fail_at_trial: int | None = None,
    ) -> None:
        super().__init__(env, seed)
        self.level = level
        self.fail_at_trial = fail_at_trial
        self.steps = 0
        self.first_obs = float("nan")

    def _begin_trial(self, obs):
        self.first_obs = float(obs[0])

    def _policy(self, obs, deterministic):
        a = -self.level * np.sign(obs[: self.act_dim])
        if not deterministic:
            a = a + 0.1 * self.rng.standard_normal(self.act_dim)
        return np.clip(a, self.action_low, self.action_high)

    def _observe(self, t, next_action):
        self.steps += 1
        if self.fail_at_trial is not None and len(self.history_) + 1 >= self.fail_at_trial:
            raise RuntimeError(f"planned failure in trial {len(self.history_) + 1}")

    def _trial_stats(self):
        return {"steps_seen": self.steps, "first_obs": self.first_obs}


def analysis(run_dir):
    """A test analysis hook: one claim per agent, from summary.json."""
    import json

    summary = json.loads((run_dir / "summary.json").read_text())
    claims = [
        {"claim": f"{agent} ran", "measured": s["return_all"]["n"], "holds": True}
        for env in summary["envs"].values()
        for agent, s in env["agents"].items()
    ]
    return claims, "analysis of the test run\n"


def install() -> None:
    """Register the Drift env and the ``steady`` agent (idempotent)."""
    if DRIFT_ID not in registry:
        register(id=DRIFT_ID, entry_point=Drift, max_episode_steps=15)
    register_agent("steady", Steady, "test agent: -level·sign(x) plus noise")


def drift_config(**kw: Any) -> ExperimentConfig:
    """The experiment most runner tests use: ``Drift`` from two starts, evaluated against
    and drawn beside the ``steady`` reference, a ``steady`` and a ``random`` agent, 3 trials
    of 2 seeds (``kw`` overrides any field)."""
    base: dict[str, Any] = dict(
        name="drift",
        envs=(
            EnvConfig(
                DRIFT_ID,
                start_states=((0.4,), (-0.3,)),
                evaluation=EvalConfig(
                    starts=((0.5,), (-0.5,)), reference=ReferenceConfig("steady", {"level": 1.0})
                ),
                reference_lines=(ReferenceConfig("steady", {"level": 1.0}, label="best"),),
            ),
        ),
        agents=(AgentConfig("steady", "steady", {"level": 0.3}), AgentConfig("random", "random")),
        trials=3,
        seeds=2,
        eval_every=2,
    )
    base.update(kw)
    return ExperimentConfig(**base)
