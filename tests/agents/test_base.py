"""The agent frame: trial loop, seeding, records, checkpoints, the registry's errors."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import lazyrl
from lazyrl.agents import BaseAgent, RandomAgent, make_agent
from lazyrl.agents.registry import agent_spec, register_agent


class _CountingAgent(BaseAgent):
    """Records every hook call, acts with a constant action."""

    def __init__(self, env: gym.Env, seed: int | None = None, level: float = 0.0) -> None:
        super().__init__(env, seed)
        self.level = level
        self.calls: list[tuple[str, object]] = []

    def _policy(self, obs, deterministic):
        return np.full(self.act_dim, self.level)

    def _observe(self, t, next_action):
        self.calls.append(("observe", (t.terminated, next_action is None)))

    def _begin_trial(self, obs):
        self.calls.append(("begin", None))

    def _end_trial(self):
        self.calls.append(("end", None))

    def _trial_stats(self):
        return {"observed": sum(1 for c in self.calls if c[0] == "observe")}


def _pendulum(max_steps: int = 7) -> gym.Env:
    return gym.make("Pendulum-v1", max_episode_steps=max_steps)


def test_learn_runs_trials_and_records_them():
    env = _pendulum()
    agent = _CountingAgent(env, seed=1)
    seen = []
    agent.learn(env, trials=3, callback=seen.append)
    assert [r["trial"] for r in agent.history_] == [1, 2, 3]
    assert seen == agent.history_
    for record in agent.history_:
        assert record["length"] == 7
        assert record["failure"] == 0  # Pendulum only truncates
        assert record["wall_s"] >= 0.0
    assert agent.history_[-1]["observed"] == 21
    # a time-limit truncation is not terminal: every observe call saw terminated=False
    assert all(c[1] == (False, False) for c in agent.calls if c[0] == "observe")
    assert [c[0] for c in agent.calls].count("begin") == 3


def test_second_learn_continues_numbering_and_does_not_reseed():
    env = _pendulum()
    agent = _CountingAgent(env, seed=2)
    agent.learn(env, trials=2)
    agent.learn(env, trials=2)
    assert [r["trial"] for r in agent.history_] == [1, 2, 3, 4]
    # the first reset is seeded from the agent's seed, later ones continue the env's stream
    other_env = _pendulum()
    twin = _CountingAgent(other_env, seed=2)
    twin.learn(other_env, trials=4)
    assert [r["return"] for r in twin.history_] == [r["return"] for r in agent.history_]


def test_callback_false_stops_learning():
    env = _pendulum()
    agent = _CountingAgent(env, seed=0)
    agent.learn(env, trials=5, callback=lambda record: record["trial"] < 2)
    assert len(agent.history_) == 2


@pytest.mark.parametrize("bad", [-1, 1.5, "3", True])
def test_learn_rejects_bad_trial_counts(bad):
    env = _pendulum()
    with pytest.raises((TypeError, ValueError), match="trials must be an integer >= 0"):
        _CountingAgent(env).learn(env, trials=bad)


def test_predict_validates_observations():
    env = _pendulum()
    agent = _CountingAgent(env)
    with pytest.raises(ValueError, match=r"observation must have shape \(3,\)"):
        agent.predict([0.0, 1.0])
    with pytest.raises(ValueError, match="finite"):
        agent.predict([0.0, np.nan, 1.0])
    assert agent.predict([1.0, 0.0, 0.0]).shape == (1,)


def test_learn_rejects_env_with_other_spaces():
    agent = _CountingAgent(_pendulum())
    with pytest.raises(ValueError, match="observation shape"):
        agent.learn(gym.make("MountainCarContinuous-v0"), trials=1)


def test_non_box_spaces_are_refused():
    with pytest.raises(TypeError, match="Box"):
        _CountingAgent(gym.make("CartPole-v1"))


def test_random_agent_is_seeded_and_in_box():
    env = _pendulum()
    a = RandomAgent(env, seed=3)
    b = RandomAgent(env, seed=3)
    acts_a = np.array([a.predict([1.0, 0.0, 0.0]) for _ in range(50)])
    acts_b = np.array([b.predict([1.0, 0.0, 0.0]) for _ in range(50)])
    np.testing.assert_array_equal(acts_a, acts_b)
    assert np.all(acts_a >= -2.0) and np.all(acts_a <= 2.0)
    assert acts_a.std() > 0.5


def test_a_users_agent_class_saves_once_registered(tmp_path):
    from lazyrl.checkpoint import register_checkpoint_class, same_state

    env = _pendulum()
    agent = _CountingAgent(env, seed=4, level=0.25)
    agent.learn(env, trials=1)
    with pytest.raises(TypeError, match=r"_CountingAgent.*not part of the checkpoint format"):
        agent.save(tmp_path / "agent.ckpt")
    assert not (tmp_path / "agent.ckpt").exists()
    register_checkpoint_class(_CountingAgent)
    register_agent("test-counting", _CountingAgent, "test agent")
    _CountingAgent.agent_name = "test-counting"
    try:
        path = agent.save(tmp_path / "agent.ckpt")
        loaded = _CountingAgent.load(path)
        assert loaded.history_ == agent.history_ and same_state(loaded, agent)
        np.testing.assert_array_equal(loaded.predict([1.0, 0.0, 0.0]), [0.25])
        with pytest.raises(ValueError, match="not a RandomAgent"):
            RandomAgent.load(path)
    finally:
        _CountingAgent.agent_name = None


def test_make_agent_errors_name_the_problem():
    with pytest.raises(ValueError, match="unknown agent 'nope'"):
        make_agent("nope", _pendulum())
    register_agent("test-counting", _CountingAgent, "test agent")
    agent = make_agent("test-counting", _pendulum(), seed=1, level=0.5)
    assert isinstance(agent, _CountingAgent) and agent.level == 0.5
    with pytest.raises(ValueError, match=r"no parameter\(s\) \['speed'\].*level"):
        make_agent("test-counting", _pendulum(), speed=3)
    assert "test-counting" in lazyrl.list_agents()
    assert agent_spec("random").learns is False


def test_agents_satisfy_the_protocol():
    assert isinstance(RandomAgent(_pendulum()), lazyrl.types.Agent)


def test_lqr_refuses_envs_it_has_no_controller_for():
    with pytest.raises(ValueError, match="no controller for PendulumEnv"):
        make_agent("lqr", _pendulum())
