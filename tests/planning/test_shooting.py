"""Tests of the model-predictive action choice (:mod:`lazyrl.planning.shooting`)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest

import lazyrl  # noqa: F401  (registers the envs)
from lazyrl import load_agent
from lazyrl.agents import make_agent
from lazyrl.model import MeanNext
from lazyrl.planning.shooting import policy_prior, sequence_returns, shooting_action


class DoubleIntegrator:
    """A known model: x' = x + 0.1 v, v' = v + 0.1 a, r = −x² − 0.01 a², ending (p = 1)
    once |x'| > 2 (p = 0 otherwise)."""

    def mean_next(self, obs: Any, act: Any) -> MeanNext:
        s, a = np.atleast_2d(obs), np.atleast_2d(act)
        x, v, u = s[:, 0], s[:, 1], a[:, 0]
        nx, nv = x + 0.1 * v, v + 0.1 * u
        p = (np.abs(nx) > 2.0).astype(float)
        return MeanNext(np.stack([nx, nv], axis=1), -x * x - 0.01 * u * u, p)


class ConstantMemory:
    """A memory whose Q̂ is ``value`` everywhere and whose cheap action is 0."""

    def __init__(self, value: float) -> None:
        self.value = value

    def cheap_action(self, obs: Any) -> np.ndarray:
        return np.zeros((np.atleast_2d(obs).shape[0], 1))

    def predict(self, obs: Any, act: Any) -> np.ndarray:
        return np.full(np.atleast_2d(obs).shape[0], self.value)


def _looped_return(model: DoubleIntegrator, obs: np.ndarray, seq: np.ndarray, gamma: float,
                   leaf_value: float | None) -> float:
    """The oracle: one sequence, one step at a time."""
    s, total, surv = obs.astype(float), 0.0, 1.0
    for t in range(seq.shape[0]):
        out = model.mean_next(s, seq[t])
        total += gamma**t * surv * float(out.reward[0])
        surv *= 1.0 - float(out.p_terminated[0])
        s = out.next_obs[0]
    if leaf_value is not None:
        total += gamma ** seq.shape[0] * surv * leaf_value
    return total


@pytest.mark.parametrize("leaf", ["q", "none"])
def test_sequence_returns_equal_a_looped_oracle(leaf: str) -> None:
    rng = np.random.default_rng(0)
    model, memory = DoubleIntegrator(), ConstantMemory(-7.0)
    obs = np.array([1.5, 2.0])  # some sequences leave |x| ≤ 2 and end there
    seqs = rng.uniform(-1, 1, size=(20, 12, 1))
    got = sequence_returns(model, memory, obs, seqs, 0.9, leaf)
    want = [_looped_return(model, obs, s, 0.9, -7.0 if leaf == "q" else None) for s in seqs]
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)


def test_a_terminating_sequence_gets_no_leaf_value() -> None:
    model, memory = DoubleIntegrator(), ConstantMemory(1e6)
    obs = np.array([1.95, 1.0])  # x' = 2.05: the first step ends the episode
    got = sequence_returns(model, memory, obs, np.zeros((1, 3, 1)), 0.9, "q")
    np.testing.assert_allclose(got, [-1.95**2])


def test_shooting_pushes_the_cart_toward_the_origin() -> None:
    model, memory = DoubleIntegrator(), ConstantMemory(0.0)
    low, high = np.array([-1.0]), np.array([1.0])
    for x in (1.0, -1.0):
        res = shooting_action(model, memory, np.array([x, 0.0]), low, high, 0.95,
                              np.random.default_rng(1), horizon=20, samples=32, iters=3,
                              leaf="none")
        assert np.sign(res.action[0]) == -np.sign(x)
        assert low[0] <= res.action[0] <= high[0]
        np.testing.assert_allclose(
            res.value, sequence_returns(model, memory, np.array([x, 0.0]),
                                        res.sequence[None], 0.95, "none")[0])


def test_more_iterations_never_return_a_worse_sequence() -> None:
    model, memory = DoubleIntegrator(), ConstantMemory(0.0)
    low, high = np.array([-1.0]), np.array([1.0])
    obs = np.array([0.7, -0.3])
    vals = [shooting_action(model, memory, obs, low, high, 0.95, np.random.default_rng(3),
                            horizon=15, samples=16, iters=n, leaf="none").value
            for n in (1, 2, 4)]
    assert vals[0] <= vals[1] <= vals[2]


def test_a_bad_leaf_is_refused() -> None:
    with pytest.raises(ValueError, match="leaf"):
        sequence_returns(DoubleIntegrator(), ConstantMemory(0.0), np.zeros(2),
                         np.zeros((1, 2, 1)), 0.9, "max")


def test_act_by_is_checked() -> None:
    env = gym.make("lazyrl/CartCentering-v0")
    with pytest.raises(ValueError, match="act_by"):
        make_agent("ps-10", env, act_by="mpc")
    with pytest.raises(ValueError, match="act_horizon"):
        make_agent("ps-10", env, act_by="model", act_horizon=0)


def _learned(seed: int = 0) -> Any:
    env = gym.make("lazyrl/CartCentering-v0")
    agent = make_agent("dyna-10", env, seed=seed, act_by="model", act_horizon=8, act_samples=16,
                       act_iters=2)
    agent.learn(env, trials=1)
    return agent


def test_the_greedy_model_action_is_a_function_of_the_observation() -> None:
    agent = _learned()
    obs = np.array([0.5, -0.2], dtype=np.float32)
    a1 = agent.predict(obs)
    agent.learn(gym.make("lazyrl/CartCentering-v0"), trials=0)
    assert np.array_equal(a1, agent.predict(obs))
    # and it is the model's choice, not Q̂'s greedy action
    q_greedy = np.clip(agent.greedy_action(obs)[0], agent.action_low, agent.action_high)
    assert not np.array_equal(a1, q_greedy)


def test_acting_through_the_model_leaves_the_other_streams_alone() -> None:
    """The action choice draws from its own stream: planning's draws are unchanged, so a
    run that acts by the model differs from one that does not only through its actions."""
    env = gym.make("lazyrl/CartCentering-v0")
    plain = make_agent("dyna-10", env, seed=4)
    model = make_agent("dyna-10", env, seed=4, act_by="model")
    assert plain.planner.rng.bit_generator.state == model.planner.rng.bit_generator.state
    assert plain.rng.bit_generator.state == model.rng.bit_generator.state


def test_an_agent_acting_by_the_model_checkpoints_and_continues(tmp_path: Path) -> None:
    agent = _learned(seed=2)
    path = agent.save(tmp_path / "mpc.ckpt")
    back = load_agent(path)
    obs = np.array([-0.8, 0.4], dtype=np.float32)
    assert np.array_equal(agent.predict(obs), back.predict(obs))
    env_a, env_b = gym.make("lazyrl/CartCentering-v0"), gym.make("lazyrl/CartCentering-v0")
    agent.learn(env_a, trials=1)
    back.learn(env_b, trials=1)
    assert agent.history_[-1]["return"] == back.history_[-1]["return"]


def test_the_policy_prior_follows_the_cheap_action_through_the_model() -> None:
    class Cheap(ConstantMemory):
        def cheap_action(self, obs: Any) -> np.ndarray:  # push against the position
            return -np.atleast_2d(obs)[:, :1] * 3.0

    model, memory = DoubleIntegrator(), Cheap(0.0)
    low, high = np.array([-1.0]), np.array([1.0])
    plan = policy_prior(model, memory, np.array([0.2, 0.0]), low, high, blocks=4, hold=3)
    s = np.array([0.2, 0.0])
    for b in range(4):
        a = np.clip(-3.0 * s[:1], low, high)
        np.testing.assert_allclose(plan[b], a, rtol=1e-12)
        for _ in range(3):
            s = model.mean_next(s, a).next_obs[0]
    # the search starts from it: with one iteration and no draws it returns the prior itself
    res = shooting_action(model, memory, np.array([0.2, 0.0]), low, high, 0.9,
                          np.random.default_rng(0), horizon=12, hold=3, samples=1, iters=1,
                          elites=1, leaf="none", init=plan)
    assert res.value >= sequence_returns(model, memory, np.array([0.2, 0.0]),
                                         np.repeat(plan, 3, axis=0)[None], 0.9, "none")[0]


@pytest.mark.parametrize(("env_id", "steps"), [
    ("lazyrl/CartPole-v0", (50, 5)),        # dt 0.02 s: 0.1 s blocks, a 1 s horizon
    ("lazyrl/CartCentering-v0", (10, 1)),   # dt 0.5 s: one step per block
    ("lazyrl/Tailgating-v0", (10, 1)),
    ("Pendulum-v1", (20, 2)),               # dt 0.05 s
])
def test_the_sequence_length_follows_the_decision_step(env_id: str, steps: tuple) -> None:
    agent = make_agent("ps-10", gym.make(env_id), act_by="model")
    assert agent.act_steps == steps
    assert make_agent("ps-10", gym.make(env_id), act_by="model", act_hold=3).act_steps == (30, 3)
    assert make_agent("ps-10", gym.make(env_id), act_by="model",
                      act_horizon=7).act_steps[0] == 7
