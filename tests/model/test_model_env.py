"""ModelEnv: the DPN stepped like an environment."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

from lazyrl.envs import cart_centering as cc
from lazyrl.envs import structure_for
from lazyrl.model import DPN, ModelEnv


@pytest.fixture
def model() -> DPN:
    env = cc.CartCenteringEnv()
    rng = np.random.default_rng(0)
    state = rng.uniform(-3, 3, (1000, 2))
    action = rng.uniform(-1, 1, (1000, 1))
    nxt = cc.transition(state, action, env.dt)
    m = DPN(structure_for(env))
    m.partial_fit(state, action, cc.reward(state, action, nxt, env.bounds, env.dt, 50.0), nxt,
                  cc.terminal(nxt, env.bounds))
    return m


def test_step_follows_the_mean_model_and_the_true_dynamics(model):
    real = cc.CartCenteringEnv()
    env = ModelEnv(model, real.observation_space, real.action_space)
    obs, info = env.reset(options={"state": (1.0, -0.5)})
    assert obs.dtype == np.float32 and info == {}
    state = np.array([1.0, -0.5])
    for a in (0.3, -1.0, 5.0):  # 5.0 is clipped to the action box
        obs, r, term, trunc, info = env.step([a])
        a_clip = np.clip([a], -1, 1)
        true_next = cc.transition(state, a_clip, real.dt)
        np.testing.assert_allclose(obs, true_next, atol=1e-5)
        mean = model.mean_next(state, a_clip)
        assert r == pytest.approx(float(mean.reward))
        assert info["p_terminated"] == pytest.approx(float(mean.p_terminated))
        assert term == (mean.p_terminated >= 0.5) and trunc is False
        state = env.state


def test_leaving_the_world_terminates_and_requires_reset(model):
    env = ModelEnv(model)
    env.reset(options={"state": (1.9, 1.9)})
    _, r, term, _, info = env.step([1.0])
    assert term and info["p_terminated"] > 0.5 and r < -40
    with pytest.raises(RuntimeError, match="reset"):
        env.step([0.0])


def test_sampled_steps_are_seeded(model):
    a = ModelEnv(model, sample=True)
    b = ModelEnv(model, sample=True)
    a.reset(seed=3, options={"state": (0.5, 0.0)})
    b.reset(seed=3, options={"state": (0.5, 0.0)})
    outs = [(a.step([0.1])[0], b.step([0.1])[0]) for _ in range(3)]
    for x, y in outs:
        np.testing.assert_array_equal(x, y)
    mean = ModelEnv(model)
    mean.reset(options={"state": (0.5, 0.0)})
    m_obs = mean.step([0.1])[0]
    a.reset(seed=4, options={"state": (0.5, 0.0)})
    s_obs = a.step([0.1])[0]
    assert not np.array_equal(m_obs, s_obs)  # sampling adds the learned noise
    np.testing.assert_allclose(m_obs, s_obs, atol=0.01)  # ...which is tiny here


def test_step_batch_equals_mean_next_and_clips(model):
    env = ModelEnv(model, action_space=gym.spaces.Box(-1.0, 1.0, (1,)))
    obs = np.array([[0.0, 0.0], [1.0, 0.5], [-1.5, 0.2]])
    out = env.step_batch(obs, np.array([0.5, 3.0, -0.2]))
    mean = model.mean_next(obs, np.array([[0.5], [1.0], [-0.2]]))
    np.testing.assert_array_equal(out.next_obs, mean.next_obs)
    np.testing.assert_array_equal(out.p_terminated, mean.p_terminated)
    np.testing.assert_array_equal(out.terminated, mean.p_terminated >= 0.5)
    drawn = env.step_batch(obs, np.zeros((3, 1)), rng=0, sample=True)
    again = env.step_batch(obs, np.zeros((3, 1)), rng=0, sample=True)
    np.testing.assert_array_equal(drawn.next_obs, again.next_obs)
    assert drawn.terminated.dtype == bool


def test_reset_without_state_samples_a_bounded_space(model):
    box = gym.spaces.Box(-1.0, 1.0, (2,), dtype=np.float64)
    env = ModelEnv(model, observation_space=box)
    first, _ = env.reset(seed=5)
    again, _ = env.reset(seed=5)
    np.testing.assert_array_equal(first, again)
    assert np.all(np.abs(first) <= 1.0)
    with pytest.raises(ValueError, match="unbounded"):
        ModelEnv(model).reset()
    with pytest.raises(ValueError, match="unknown reset option"):
        env.reset(options={"start": (0, 0)})
    with pytest.raises(ValueError, match="options\\['state'\\]"):
        env.reset(options={"state": (0.0, np.nan)})


def test_bad_construction_is_refused(model):
    with pytest.raises(ValueError, match="observation_space must be a Box of shape \\(2,\\)"):
        ModelEnv(model, observation_space=gym.spaces.Box(-1, 1, (3,)))
    with pytest.raises(ValueError, match="termination_threshold"):
        ModelEnv(model, termination_threshold=0.0)
    with pytest.raises(TypeError, match="DPN"):
        ModelEnv("model")  # type: ignore[arg-type]


@pytest.mark.parametrize("sample", [False, True])
def test_passes_gymnasiums_env_checker_without_warnings(model, sample):
    import warnings

    from gymnasium.utils.env_checker import check_env

    real = cc.CartCenteringEnv()
    env = ModelEnv(model, real.observation_space, real.action_space, sample=sample)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(env, skip_render_check=True)
