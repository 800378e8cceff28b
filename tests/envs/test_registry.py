"""Checks over the whole registry (docs/design.md §8.4): every lazyrl env passes Gymnasium's
checker without warnings, is deterministic under a seed and follows LazyEnv's contract."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import lazyrl
from lazyrl.envs import LazyEnv

# The one expected warning: the action spaces are in physical units (N, rad, m/s²) as the
# paper's models are written in them, so Gymnasium's advice to normalize them does not apply.
_EXPECTED = ("symmetric and normalized space",)


@pytest.mark.parametrize("env_id", lazyrl.ENV_IDS)
def test_check_env_without_unexpected_warnings(env_id):
    env = gym.make(env_id)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env.unwrapped, skip_render_check=False)
    messages = [str(w.message) for w in caught]
    assert [m for m in messages if not any(e in m for e in _EXPECTED)] == []


@pytest.mark.parametrize("env_id", lazyrl.ENV_IDS)
def test_same_seed_same_rollout(env_id):
    def rollout(seed: int) -> list:
        env = gym.make(env_id)
        actions = np.random.default_rng(7).uniform(
            env.action_space.low, env.action_space.high, size=(60, env.action_space.shape[0])
        )
        obs, info = env.reset(seed=seed)
        out = [(obs.tolist(), sorted(info.items()))]
        for a in actions:
            obs, r, term, trunc, info = env.step(a)
            out.append((obs.tolist(), r, term, trunc, sorted((k, str(v)) for k, v in info.items())))
            if term or trunc:
                obs, info = env.reset()
        return out

    assert rollout(11) == rollout(11)
    assert rollout(11) != rollout(12)


@pytest.mark.parametrize("env_id", lazyrl.ENV_IDS)
def test_lazyenv_contract(env_id):
    env = gym.make(env_id)
    base = env.unwrapped
    assert isinstance(base, LazyEnv)
    assert len(base.state_names) == env.observation_space.shape[0]
    assert len(base.action_names) == env.action_space.shape[0]
    assert set(base.failure_events) <= set(base.events)
    low, high = base.scale_bounds
    assert np.all(np.isfinite(low)) and np.all(np.isfinite(high)) and np.all(high > low)
    assert env.observation_space.dtype == np.float32 and env.action_space.dtype == np.float32
    obs, info = env.reset(seed=0)
    assert env.observation_space.contains(obs)
    _, _, _, _, info = env.step(env.action_space.sample())
    assert set(base.events) <= set(info)
    with pytest.raises(ValueError, match="action"):
        env.step(np.full(env.action_space.shape, np.nan))
    frame = gym.make(env_id, render_mode="rgb_array")
    frame.reset(seed=0)
    image = frame.render()
    assert image.ndim == 3 and image.shape[2] == 3 and image.dtype == np.uint8


def _terminate(env: LazyEnv) -> None:
    """Drive ``env`` (unwrapped: no time limit) into a terminating step: full action."""
    for _ in range(5000):
        if env.step(env.action_space.high)[2]:
            return
    raise AssertionError(f"{type(env).__name__} never terminated under its largest action")


@pytest.mark.parametrize("env_id", lazyrl.ENV_IDS)
def test_step_before_reset_and_after_termination_raises(env_id):
    """A step from no state or from past a failure is refused, as by Gymnasium's own envs
    (tailgating used to go on behind the collision: gap -2.53 m)."""
    env = gym.make(env_id).unwrapped
    with pytest.raises(RuntimeError, match=r"call reset\(\) before step\(\)"):
        env.step(env.action_space.high)
    env.reset(seed=0)
    _terminate(env)
    with pytest.raises(RuntimeError, match=r"call reset\(\) before step\(\)"):
        env.step(env.action_space.high)
    env.reset()  # a new episode steps again
    env.step(env.action_space.high)
    # a refused action does not end the episode
    with pytest.raises(ValueError):
        env.step(np.full(env.action_space.shape, np.nan))
    env.step(env.action_space.low)


@pytest.mark.parametrize("env_id", lazyrl.ENV_IDS)
def test_envs_take_the_actions_gymnasium_users_pass(env_id):
    """``(act_dim,)`` of any real dtype, as a list or array, and a single number when the
    action space is one-dimensional; nothing that needs guessing."""
    env = gym.make(env_id).unwrapped
    high = env.action_space.high.astype(np.float64)
    good = [high, high.astype(np.float32), list(high), np.zeros(env.action_space.shape, int)]
    if high.size == 1:
        good += [float(high[0]), np.float32(high[0]), np.float64(0.0), 0]
    for action in good:
        env.reset(seed=1)
        first = env.step(action)[0]
        env.reset(seed=1)
        np.testing.assert_array_equal(first, env.step(np.asarray(action, float).reshape(-1))[0])
    env.reset(seed=1)
    refused = [
        (high[None, :], ValueError),  # (1, act_dim): a batch is not an action
        (np.append(high, 0.0), ValueError),
        (np.zeros(high.shape, bool), TypeError),
        (high.astype(complex), TypeError),
        (["0.0"] * high.size, TypeError),
        ("fast", TypeError),
        (None, TypeError),
    ]
    for action, error in refused:
        with pytest.raises(error, match="action"):
            env.step(action)
