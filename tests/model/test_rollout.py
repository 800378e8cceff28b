"""Tests of the compiled mean rollout (:mod:`lazyrl.model.rollout`) against its loop."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import lazyrl  # noqa: F401  (registers the envs)
from lazyrl.envs import structure_for
from lazyrl.model import DPN
from lazyrl.model.rollout import RolloutPlan, mean_rollout

ENVS = ["lazyrl/CartCentering-v0", "lazyrl/CartPole-v0", "lazyrl/Tailgating-v0",
        "lazyrl/LaneFollowing-v0", "Pendulum-v1"]


def _fitted(env_id: str, steps: int = 300) -> tuple[DPN, gym.Env, np.ndarray]:
    env = gym.make(env_id)
    env.action_space.seed(0)
    model = DPN(structure_for(env))
    obs, _ = env.reset(seed=0)
    for _ in range(steps):
        act = env.action_space.sample()
        nxt, r, term, trunc, _ = env.step(act)
        model.partial_fit(obs, act, r, nxt, term)
        obs = nxt
        if term or trunc:
            obs, _ = env.reset()
    return model, env, np.asarray(obs, dtype=np.float64)


@pytest.mark.parametrize("env_id", ENVS)
@pytest.mark.parametrize("boxed", [False, True])
def test_the_compiled_rollout_equals_the_loop_over_mean_next(env_id: str, boxed: bool) -> None:
    model, env, obs = _fitted(env_id)
    low, high = env.action_space.low, env.action_space.high
    seqs = np.random.default_rng(1).uniform(low, high, size=(40, 30, low.size))
    box = (obs - 0.5, obs + 0.5) if boxed else None
    got = mean_rollout(model, obs, seqs, 0.97, box)
    want = mean_rollout(model, obs, seqs, 0.97, box, compiled=False)
    for g, w in zip(got, want, strict=True):
        np.testing.assert_allclose(g, w, rtol=1e-12, atol=1e-12)
    if boxed:
        assert np.all(got.final_obs >= box[0]) and np.all(got.final_obs <= box[1])


def test_every_shipped_structure_runs_compiled() -> None:
    """Lane following's tan is compiled in the rollouts' loose code, so all five run in the
    kernel."""
    assert all(RolloutPlan(_fitted(e, 20)[0]).native for e in ENVS)


def test_the_loop_is_the_dpn_step_by_step() -> None:
    """The oracle itself, against mean_next called by hand for one sequence."""
    model, _, obs = _fitted("lazyrl/CartPole-v0")
    seq = np.random.default_rng(2).uniform(-10, 10, size=(1, 12, 1))
    s, ret, weight = obs.copy(), 0.0, 1.0
    for t in range(12):
        out = model.mean_next(s, seq[0, t])
        ret += weight * float(out.reward)
        weight *= 0.9 * (1.0 - float(out.p_terminated))
        s = np.asarray(out.next_obs)
    got = mean_rollout(model, obs, seq, 0.9)
    np.testing.assert_allclose(got.returns, [ret], rtol=1e-12)
    np.testing.assert_allclose(got.weight, [weight], rtol=1e-12)
    np.testing.assert_allclose(got.final_obs[0], s, rtol=1e-12, atol=1e-14)


@pytest.mark.parametrize("compiled", [True, False])
def test_a_diverging_prediction_scores_minus_infinity(compiled: bool) -> None:
    model, _, obs = _fitted("lazyrl/CartCentering-v0")
    model._g.weights[0][0, :] = 1e300  # next_x explodes to inf after a step or two
    seqs = np.zeros((3, 5, 1))
    got = mean_rollout(model, obs, seqs, 0.99, compiled=compiled)
    assert np.all(got.returns == -np.inf)
    assert np.all(np.isfinite(got.final_obs))
