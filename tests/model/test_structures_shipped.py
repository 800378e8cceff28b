"""structure_for: the five expert structures, env constants, and the generic fallback."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

from lazyrl.envs import ENV_IDS, structure_for
from lazyrl.envs import lane_following as lf
from lazyrl.envs.structures import tailgating_structure
from lazyrl.envs.tailgating import TailgatingEnv
from lazyrl.model import DPN


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_every_env_gets_its_structure_by_id_and_by_instance(env_id):
    env = gym.make(env_id)
    by_instance, by_id = structure_for(env), structure_for(env_id)
    assert by_instance == by_id  # default constants either way
    base = env.unwrapped
    assert by_id.state_names == tuple(base.state_names)
    assert by_id.action_names == tuple(base.action_names)
    # a DPN on it runs on real transitions of the env
    model = DPN(by_id)
    obs, _ = env.reset(seed=0)
    for _ in range(5):
        a = env.action_space.sample()
        nxt, r, term, trunc, _ = env.step(a)
        model.partial_fit(obs, a, r, nxt, term)
        obs = nxt
        if term or trunc:
            obs, _ = env.reset()
    pred = model.mean_next(obs, env.action_space.sample())
    assert pred.next_obs.shape == env.observation_space.shape
    env.close()


def test_lane_following_with_steering_lag_has_a_steering_node():
    env = lf.LaneFollowingEnv(steering_lag=True, noise=False)
    s = structure_for(env)
    assert s.state_names[-1] == "delta" and "next_delta" in s.order
    assert s.node("next_e_psi").features[1] == "tan(delta)"
    model = DPN(s)
    rng = np.random.default_rng(0)
    obs, _ = env.reset(seed=1)
    for _ in range(300):
        a = rng.uniform(-env.u_max, env.u_max, 1)
        nxt, r, term, _, _ = env.step(a)
        model.partial_fit(obs, a, r, nxt, term)
        obs = nxt if not term else env.reset()[0]
    k = env.dt / env.tau_delta  # δ' = (1 − Δt/τ)δ + (Δt/τ)u, observed in float32
    np.testing.assert_allclose(model.coef_["next_delta"], [0, 1 - k, k], atol=1e-6)
    assert structure_for("lazyrl/LaneFollowing-v0").state_names[-1] == "kappa_ahead"


def test_tailgating_structure_uses_the_env_constants():
    env = TailgatingEnv(s0=3.0, h_safe=1.5, dt=0.05, v_max=30.0)
    assert structure_for(env) == tailgating_structure(dt=0.05, v_max=30.0, s0=3.0, h_safe=1.5)
    assert "1 - g/(3.0 + 1.5*v)" in structure_for(env).node("reward").features[1]


def test_tailgating_speed_clip_features_make_next_v_exact():
    from lazyrl.envs.tailgating import transition

    rng = np.random.default_rng(0)
    n = 1000
    state = np.column_stack([rng.uniform(5, 80, n), rng.uniform(0, 33.3, n),
                             rng.uniform(-10, 10, n)])
    state[:, 2] = np.clip(state[:, 2], -state[:, 1], 33.3 - state[:, 1])  # lead in [0, v_max]
    action = rng.uniform(-6, 2, (n, 1))
    nxt = transition(state, action, np.zeros(n))
    assert np.mean((nxt[:, 1] == 0) | (nxt[:, 1] == 33.3)) > 0.01  # the clip binds
    model = DPN(structure_for("lazyrl/Tailgating-v0"))
    model.partial_fit(state, action, np.zeros(n), nxt, np.zeros(n, dtype=bool))
    np.testing.assert_allclose(model.coef_["next_v"], [0, 1, 0.1, -1, 1], atol=1e-5)
    np.testing.assert_allclose(model.mean_next(state, action).next_obs[:, 1], nxt[:, 1],
                               atol=1e-6)


@pytest.mark.parametrize("env_id", ["Pendulum-v1", "MountainCarContinuous-v0"])
def test_unknown_box_envs_get_the_generic_structure(env_id):
    env = gym.make(env_id)
    s = structure_for(env)
    n_obs, n_act = env.observation_space.shape[0], env.action_space.shape[0]
    assert s.state_names == tuple(f"x{i}" for i in range(n_obs))
    assert s.action_names == tuple(f"a{i}" for i in range(n_act))
    assert s.name == env_id
    assert structure_for(env_id) == s
    model = DPN(s)
    obs, _ = env.reset(seed=0)
    for _ in range(50):
        a = env.action_space.sample()
        nxt, r, term, _, _ = env.step(a)
        model.partial_fit(obs, a, r, nxt, term)
        obs = nxt
    assert np.all(np.isfinite(model.mean_next(obs, env.action_space.sample()).next_obs))
    env.close()


def test_non_box_envs_and_bad_arguments_are_refused():
    with pytest.raises(TypeError, match="Box spaces; the action space"):
        structure_for(gym.make("CartPole-v1"))
    with pytest.raises(TypeError, match=r"gymnasium\.Env or an env id"):
        structure_for(42)  # type: ignore[arg-type]
