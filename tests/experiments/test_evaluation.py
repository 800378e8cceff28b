"""Greedy evaluation, the zero-action baseline and the normalized score."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from lazyrl_testkit import DRIFT_ID, Drift, install

from lazyrl import make_agent
from lazyrl.experiments import evaluate, normalized_score, zero_action_return
from lazyrl.experiments.evaluation import ZeroPolicy, run_episode


@pytest.fixture(autouse=True)
def _kit():
    install()
    Drift.resets.clear()


def test_evaluate_uses_the_fixed_starts_in_order():
    env = gym.make(DRIFT_ID)
    agent = make_agent("steady", env, seed=0)
    returns = evaluate(agent, env, starts=[(0.5,), (-0.3,), (0.0,)])
    assert len(returns) == 3
    assert Drift.resets == pytest.approx([0.5, -0.3, 0.0])
    # deterministic: the same episodes give the same returns, from a fresh env too
    assert evaluate(agent, gym.make(DRIFT_ID), starts=[(0.5,), (-0.3,), (0.0,)]) == returns
    assert returns[0] < returns[2]  # starting further out costs more


def test_evaluate_from_seeds_is_reproducible_and_seed_dependent():
    env = gym.make(DRIFT_ID)
    agent = make_agent("steady", env, seed=0)
    a = evaluate(agent, env, seeds=[1, 2, 3])
    b = evaluate(agent, gym.make(DRIFT_ID), seeds=[1, 2, 3])
    assert a == b
    assert len(set(a)) == 3


def test_evaluate_does_not_change_what_the_agent_does_next():
    env = gym.make(DRIFT_ID)
    first = make_agent("random", env, seed=5)
    second = make_agent("random", env, seed=5)
    evaluate(first, gym.make(DRIFT_ID), seeds=[1, 2])
    obs = np.zeros(1)
    assert np.array_equal(first.predict(obs), second.predict(obs))
    assert first.history_ == []  # no learning


def test_zero_action_return_holds_still():
    env = gym.make(DRIFT_ID)
    ret = zero_action_return(env, starts=[(0.5,)])
    # x stays near 0.5 (only noise moves it): 15 steps of about -0.25
    assert ret[0] == pytest.approx(-15 * 0.25, rel=0.1)
    assert ZeroPolicy(gym.spaces.Box(1.0, 2.0, shape=(2,))).predict(None).tolist() == [1.0, 1.0]


def test_evaluate_needs_episodes():
    env = gym.make(DRIFT_ID)
    agent = make_agent("steady", env, seed=0)
    with pytest.raises(ValueError, match="neither"):
        evaluate(agent, env)
    with pytest.raises(ValueError, match="differ in length"):
        evaluate(agent, env, starts=[(0.1,)], seeds=[1, 2])


def test_run_episode_refuses_an_endless_env():
    env = Drift(gain=0.0)  # no time limit, never leaves the world
    with pytest.raises(RuntimeError, match="time limit"):
        run_episode(
            ZeroPolicy(env.action_space), env, seed=0, options={"state": (0.0,)}, max_steps=50
        )


def test_normalized_score():
    assert normalized_score([-10.0, -2.0, -6.0], -10.0, -2.0).tolist() == [0.0, 1.0, 0.5]
    assert normalized_score(5.0, 0.0, 10.0) == pytest.approx(0.5)
    assert np.isnan(normalized_score([1.0, 2.0], 3.0, 3.0)).all()
    # a reward domain (higher is better) and one above the reference
    assert normalized_score(300.0, 100.0, 200.0) == pytest.approx(2.0)


def test_evaluate_episodes_tell_failures_from_the_time_limit():
    import lazyrl  # noqa: F401  (registers the lazyrl/ envs)
    from lazyrl.experiments.evaluation import evaluate_episodes

    env = gym.make("lazyrl/CartPole-v0")
    starts = [(0.0, 0.0, 0.1, 0.0), (0.0, 0.0, -0.05, 0.0)]
    lqr = evaluate_episodes(make_agent("lqr", env, seed=0), env, starts=starts)
    zero = evaluate_episodes(ZeroPolicy(env.action_space), env, starts=starts)
    limit = env.spec.max_episode_steps
    # LQR balances to the time limit; with no force the pole falls (terminated) early
    assert [(e.length, e.terminated) for e in lqr] == [(limit, False)] * 2
    assert all(e.terminated and e.length < limit for e in zero)
    assert [e.ret for e in lqr] == evaluate(make_agent("lqr", env, seed=0), env, starts=starts)
