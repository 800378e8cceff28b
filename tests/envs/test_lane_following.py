"""Tests of the lane-following env, its pure dynamics, road and LQR (docs/domains.md §4)."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import lazyrl
from lazyrl.agents.reference import LQRAgent
from lazyrl.envs.lane_following import (
    LaneFollowingConstants,
    LaneFollowingEnv,
    LaneKeepingLaw,
    Road,
    lqr_controller,
    lqr_gain,
    reward,
    terminal,
    transition,
)

ENV_ID = "lazyrl/LaneFollowing-v0"


def _rollout(env: gym.Env, seed: int, actions: np.ndarray) -> list[tuple]:
    obs, info = env.reset(seed=seed)
    out = [(obs, 0.0, False, info)]
    for a in actions:
        obs, r, term, trunc, info = env.step(a)
        out.append((obs, r, term, info))
        if term or trunc:
            break
    return out


@pytest.mark.parametrize("lag", [False, True])
def test_check_env_without_unexpected_warnings(lag: bool) -> None:
    env = gym.make(ENV_ID, steering_lag=lag)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env.unwrapped)
    # finite observation bounds and a symmetric action box inside [-1, 1]: nothing may warn
    assert [str(w.message) for w in caught] == []


@pytest.mark.parametrize("kwargs", [{}, {"steering_lag": True, "measurement_noise": 0.05}])
def test_same_seed_same_rollout_and_road(kwargs: dict) -> None:
    actions = np.random.default_rng(1).uniform(-0.01, 0.01, size=(300, 1))
    env1, env2 = gym.make(ENV_ID, **kwargs), gym.make(ENV_ID, **kwargs)
    first, second = _rollout(env1, 7, actions), _rollout(env2, 7, actions)
    assert len(first) == len(second)
    for (o1, r1, t1, i1), (o2, r2, t2, i2) in zip(first, second, strict=True):
        assert env1.observation_space.contains(o1)
        np.testing.assert_array_equal(o1, o2)
        assert (r1, t1, i1) == (r2, t2, i2)
    grid = np.linspace(0.0, 3000.0, 301)
    road = env1.unwrapped._road.curvature(grid)
    np.testing.assert_array_equal(road, env2.unwrapped._road.curvature(grid))
    env2.reset(seed=8)  # another seed, another road
    assert not np.array_equal(road, env2.unwrapped._road.curvature(grid))


def test_straight_road_zero_heading_keeps_lateral_offset() -> None:
    env = gym.make(ENV_ID, road="straight", noise=False)
    obs, _ = env.reset(seed=3, options={"state": (0.7, 0.0, 0.0, 0.0)})
    for _ in range(600):
        obs, r, term, trunc, info = env.step(np.zeros(1))
        assert obs[0] == np.float32(0.7) and obs[1] == 0.0 and obs[2] == obs[3] == 0.0
        assert r == pytest.approx(-(0.7**2) * 0.1)
        assert not term and not info["lane_departure"]
    assert trunc  # the registration's 600-step limit, not the env


def test_events_in_info_every_step_and_departure_terminates() -> None:
    env = gym.make(ENV_ID)
    _, info = env.reset(seed=0)
    assert info["lane_departure"] is False
    steps = 0
    while True:  # a hard constant steer leaves the lane well before the time limit
        obs, r, term, trunc, info = env.step(np.array([0.03]))
        steps += 1
        assert env.observation_space.contains(obs)
        assert isinstance(info["lane_departure"], bool)
        assert term == info["lane_departure"] == (abs(info["e_y_true"]) > 1.83)
        if term or trunc:
            break
    assert term and not trunc and r < -50


def test_step_matches_pure_transition_and_reward() -> None:
    env = LaneFollowingEnv(noise=False)
    obs, info = env.reset(seed=5)
    rng = np.random.default_rng(0)
    for _ in range(100):
        u = rng.uniform(-0.03, 0.03, size=1)
        state = env._x.copy()  # the float64 state behind the float32 observation
        kappa = env._road.curvature(info["s"])
        expected, ds = transition(state, u, kappa, LaneFollowingConstants())
        s_before = info["s"]
        obs, r, term, _, info = env.step(u)
        np.testing.assert_allclose(env._x, expected, rtol=0, atol=1e-15)
        assert obs[1] == np.float32(expected[1])
        assert info["s"] == pytest.approx(s_before + ds)
        assert r == pytest.approx(reward(state, u, terminal(expected)))
        assert obs[3] == pytest.approx(env._road.curvature(info["s"] + 25.0), abs=1e-9)
        if term:
            break


def test_env_constants_are_its_arguments_and_default_to_the_domains() -> None:
    assert LaneFollowingEnv().constants == LaneFollowingConstants()
    env = LaneFollowingEnv(dt=0.05, speed=20.0, steering_lag=True, tau_delta=0.3)
    assert env.constants == LaneFollowingConstants(dt=0.05, speed=20.0, tau_delta=0.3)


def test_transition_batched_equals_looped() -> None:
    rng = np.random.default_rng(2)
    for n, tau in ((2, None), (3, 0.2)):
        states = rng.normal(0, [0.5, 0.05, 0.02][:n], size=(20, n))
        actions = rng.uniform(-0.03, 0.03, size=(20, 1))
        kappas = rng.uniform(-1 / 300, 1 / 300, size=20)
        constants = LaneFollowingConstants(tau_delta=tau)
        batch, ds = transition(states, actions, kappas, constants)
        for i in range(20):
            one, ds_one = transition(states[i], actions[i], kappas[i], constants)
            np.testing.assert_allclose(batch[i], one, rtol=1e-15)
            assert ds[i] == pytest.approx(ds_one)
    with pytest.raises(ValueError, match="tau_delta"):
        transition(np.zeros(3), np.zeros(1), 0.0)


def test_steering_lag_is_first_order() -> None:
    env = gym.make(ENV_ID, steering_lag=True, road="straight", noise=False)
    obs, _ = env.reset(seed=0, options={"state": (0.0, 0.0, 0.0, 0.0, 0.01)})
    assert obs.shape == (5,) and obs[4] == np.float32(0.01)
    obs, *_ = env.step(np.array([0.03]))
    assert obs[4] == pytest.approx(0.01 + 0.1 / 0.2 * (0.03 - 0.01))
    assert env.unwrapped.state_names[-1] == "delta"
    assert LaneFollowingEnv.state_names == ("e_y", "e_psi", "kappa", "kappa_ahead")


def test_noise_switches() -> None:
    quiet = LaneFollowingEnv(road="straight", noise=True, noise_e_y=0.0, noise_e_psi=0.0)
    quiet.reset(seed=0, options={"state": (0.2, 0.0, 0.0, 0.0)})
    obs, *_, info = quiet.step(np.zeros(1))
    assert obs[0] == np.float32(0.2) and info["e_y_true"] == 0.2
    noisy = LaneFollowingEnv(road="straight", noise=False, measurement_noise=0.05)
    noisy.reset(seed=0, options={"state": (0.2, 0.0, 0.0, 0.0)})
    errors = [noisy.step(np.zeros(1))[0][0] - 0.2 for _ in range(400)]
    assert noisy._x[0] == 0.2  # the true state is untouched
    assert 0.04 < np.std(errors) < 0.06


def test_action_validation_and_clipping() -> None:
    env = LaneFollowingEnv(noise=False)
    env.reset(seed=0)
    for bad in ([np.nan], [np.inf], [0.0, 0.0]):
        with pytest.raises(ValueError):
            env.step(np.array(bad))
    a, b = LaneFollowingEnv(noise=False), LaneFollowingEnv(noise=False)
    a.reset(seed=4)
    b.reset(seed=4)
    np.testing.assert_array_equal(a.step(np.array([5.0]))[0], b.step(np.array([0.03]))[0])


@pytest.mark.parametrize(
    "options",
    [
        {"state": (0.0, 0.0, 0.0)},  # too few values
        {"state": (np.nan, 0.0, 0.0, 0.0)},
        {"state": (2.0, 0.0, 0.0, 0.0)},  # outside the lane
        {"state": (0.0, 2.0, 0.0, 0.0)},  # facing across the road
        {"start": (0.0, 0.0, 0.0, 0.0)},  # unknown key
    ],
)
def test_bad_options_raise(options: dict) -> None:
    with pytest.raises(ValueError):
        gym.make(ENV_ID).reset(seed=0, options=options)


def test_bad_constructor_arguments_raise() -> None:
    for kwargs in ({"road": "bumpy"}, {"dt": 0.0}, {"radius": (500.0, 300.0)}, {"u_max": -1}):
        with pytest.raises(ValueError):
            LaneFollowingEnv(**kwargs)
    with pytest.raises(ValueError, match="delta"):
        LaneFollowingEnv(steering_lag=True).reset(options={"state": (0, 0, 0, 0, 0.1)})


def test_options_set_errors_and_take_curvature_from_road() -> None:
    env = LaneFollowingEnv()
    obs, info = env.reset(seed=11, options={"state": (-0.4, 0.02, 99.0, -99.0)})
    assert obs[0] == np.float32(-0.4) and obs[1] == np.float32(0.02)
    assert obs[2] == pytest.approx(env._road.curvature(info["s"]), abs=1e-9)


def test_start_distribution() -> None:
    env = LaneFollowingEnv()
    starts = np.array([env.reset(seed=s)[0] for s in range(200)])
    assert np.all(np.abs(starts[:, 0]) <= 0.5) and np.all(np.abs(starts[:, 1]) <= 0.01)
    assert starts[:, 0].std() > 0.2 and np.any(starts[:, 2] != 0)


def test_road_shape_and_lazy_determinism() -> None:
    road = Road(3)
    s = np.linspace(0, 20_000, 200_001)
    kappa = road.curvature(s)
    assert np.max(np.abs(kappa)) <= 1 / 300 + 1e-15
    assert np.max(np.abs(kappa)) >= 1 / 1500
    # clothoids: κ is continuous, with slope at most κ_max / 50 m
    assert np.max(np.abs(np.diff(kappa))) <= (1 / 300) / 50 * 0.1 + 1e-12
    straight = kappa == 0
    assert straight.mean() > 0.15 and (~straight).mean() > 0.4
    # queried piecewise and out of order, a road from the same seed is the same road
    other = Road(3)
    pieces = [other.curvature(s[i : i + 1000]) for i in range(199_000, -1, -1000)][::-1]
    np.testing.assert_array_equal(np.concatenate(pieces), kappa[:200_000])
    assert not np.array_equal(Road(4).curvature(s), kappa)
    np.testing.assert_array_equal(Road(3, curved=False).curvature(s), 0.0)


def test_lqr_gain_matches_riccati_iteration_and_spec() -> None:
    a = np.array([[1.0, 2.5], [0.0, 1.0]])
    b = np.array([[0.0], [2.5 / 2.7]])
    q, r = np.diag([0.1, 0.0]), np.array([[0.1 * 0.1 / 0.03**2]])
    p = np.eye(2)
    for _ in range(5000):  # value iteration of the finite-horizon Riccati recursion
        k = np.linalg.solve(r + b.T @ p @ b, b.T @ p @ a)
        p = q + a.T @ p @ (a - b @ k)
    np.testing.assert_allclose(lqr_gain(), k[0], rtol=1e-8)
    np.testing.assert_allclose(lqr_gain(), [0.068, 0.696], atol=1e-3)  # docs/domains.md §4.7
    k3 = lqr_gain(LaneFollowingConstants(tau_delta=0.2))
    a3 = np.array([[1, 2.5, 0], [0, 1, 2.5 / 2.7], [0, 0, 0.5]]) - np.array([[0], [0], [0.5]]) * k3
    assert np.max(np.abs(np.linalg.eigvals(a3))) < 1


@pytest.mark.parametrize("lag", [False, True])
def test_lqr_never_departs(lag: bool) -> None:
    env = gym.make(ENV_ID, steering_lag=lag)
    agent = lazyrl.make_agent("lqr", env, seed=0)
    assert isinstance(agent, LQRAgent) and isinstance(agent.law, LaneKeepingLaw)
    assert agent.law.steering_lag is lag
    agent.learn(env, trials=5)
    assert [h["failure"] for h in agent.history_] == [0] * 5
    assert [h["lane_departure"] for h in agent.history_] == [0] * 5
    assert [h["length"] for h in agent.history_] == [600] * 5
    rand = lazyrl.make_agent("random", env, seed=0).learn(env, trials=5)
    assert np.mean([h["return"] for h in agent.history_]) > max(h["return"] for h in rand.history_)


@pytest.mark.parametrize("lag", [False, True])
def test_lqr_feed_forward_holds_the_centre_of_a_long_arc(lag: bool) -> None:
    # 100 m straight, 50 m clothoid, then a 5 km arc of radius 500 m; no noise. Without
    # the feed-forward the feedback alone would settle at e_y = -atan(L/500)/K_0 ≈ -8 cm.
    env = gym.make(
        ENV_ID,
        steering_lag=lag,
        noise=False,
        straight_length=(100.0, 100.0),
        arc_length=(5000.0, 5000.0),
        radius=(500.0, 500.0),
        start_s_range=0.0,
    )
    agent = LQRAgent(env)
    obs, _ = env.reset(seed=0, options={"state": (0.3, 0.0, 0.0, 0.0, 0.0)[: 5 if lag else 4]})
    late = []
    for t in range(600):
        obs, _, term, _, info = env.step(agent.predict(obs))
        assert not term
        if t >= 500:
            late.append(info["e_y_true"])
    assert abs(obs[2]) == pytest.approx(1 / 500)
    assert np.max(np.abs(late)) < 1e-3
    np.testing.assert_allclose(
        agent.predict([0, 0, 0.002, 0.002, np.arctan(0.0054)][: len(obs)]),
        [np.arctan(2.7 * 0.002)],
        rtol=1e-12,
    )


def test_lqr_refuses_other_envs() -> None:
    with pytest.raises(TypeError, match="LaneFollowingEnv"):
        lqr_controller(gym.make("lazyrl/Tailgating-v0"))
    with pytest.raises(ValueError, match="no controller for TailgatingEnv"):
        LQRAgent(gym.make("lazyrl/Tailgating-v0"))


def test_render_frame() -> None:
    env = gym.make(ENV_ID, render_mode="rgb_array")
    env.reset(seed=0)
    frame = env.render()
    assert isinstance(frame, np.ndarray) and frame.dtype == np.uint8 and frame.shape[2] == 3
    assert len(np.unique(frame.reshape(-1, 3), axis=0)) >= 4  # grass, road, lines, car
