"""Tests of the SB3 peers (``sac``, ``td3``) in lazyrl's trial loop."""

from __future__ import annotations

from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import lazyrl  # noqa: F401  (registers the envs)
from lazyrl.agents import make_agent


@pytest.mark.usefixtures("without_bench_extra")
def test_without_the_bench_extra_making_one_says_what_to_install() -> None:
    with pytest.raises(ImportError, match=r"bench extra: pip install \"lazyrl\[bench\]\""):
        make_agent("sac", gym.make("lazyrl/CartCentering-v0"), seed=0)


def test_an_unknown_algorithm_is_refused() -> None:
    from lazyrl.agents.peers import SB3Agent

    with pytest.raises(ValueError, match="algo"):
        SB3Agent(gym.make("lazyrl/CartCentering-v0"), 0, algo="ppo")


@pytest.mark.parametrize("name", ["sac", "td3"])
def test_a_peer_learns_through_the_trial_loop(name: str, tmp_path: Path) -> None:
    pytest.importorskip("stable_baselines3")
    env = gym.make("lazyrl/CartCentering-v0")
    agent = make_agent(name, env, seed=0, learning_starts=20, batch_size=32)
    agent.learn(env, trials=3)
    h = agent.history_
    assert [r["trial"] for r in h] == [1, 2, 3]
    steps = sum(r["length"] for r in h)
    assert h[-1]["env_steps"] == steps
    assert sum(r["gradient_steps"] for r in h) == steps - 20  # one per step after the start
    obs = np.array([0.5, 0.0], dtype=np.float32)
    a = agent.predict(obs)
    assert a.shape == (1,) and np.array_equal(a, agent.predict(obs))
    assert np.all(np.abs(a) <= env.action_space.high)
    # the same seed gives the same trials
    again = make_agent(name, gym.make("lazyrl/CartCentering-v0"), seed=0, learning_starts=20,
                       batch_size=32)
    again.learn(gym.make("lazyrl/CartCentering-v0"), trials=3)
    assert [r["return"] for r in again.history_] == [r["return"] for r in h]
    with pytest.raises(TypeError, match="cannot be saved"):
        agent.save(tmp_path / "sac.ckpt")
    assert not (tmp_path / "sac.ckpt").exists()
