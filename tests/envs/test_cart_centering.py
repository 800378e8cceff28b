"""Cart-centering envs CC-A / CC-B and their LQR reference (docs/domains.md §2)."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import lazyrl
from lazyrl.agents.reference import LQRAgent
from lazyrl.envs.cart_centering import (
    CartCenteringEnv,
    CartCenteringSmallEnv,
    in_world,
    lqr_controller,
    reward,
    terminal,
    transition,
    zoh_matrices,
)
from lazyrl.envs.control import LinearFeedback, discrete_lqr

IDS = ("lazyrl/CartCenteringSmall-v0", "lazyrl/CartCentering-v0")
HORIZON = {"lazyrl/CartCenteringSmall-v0": 50, "lazyrl/CartCentering-v0": 40}
WRAPPER_WARNING = "is different from the unwrapped version"


def _checker_warnings(env: gym.Env) -> list[str]:
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env)
    return [str(w.message) for w in caught]


@pytest.mark.parametrize("env_id", IDS)
def test_check_env_without_warnings(env_id: str) -> None:
    env = gym.make(env_id)
    assert _checker_warnings(env.unwrapped) == []
    # on the wrapped env the only warning is the checker's advice to pass the raw env
    assert [m for m in _checker_warnings(env) if WRAPPER_WARNING not in m] == []


def test_variants_have_the_documented_constants() -> None:
    small = gym.make(IDS[0]).unwrapped
    big = gym.make(IDS[1]).unwrapped
    assert isinstance(small, CartCenteringSmallEnv) and isinstance(big, CartCenteringEnv)
    assert (small.dt, small.p_max, small.v_max, small.a_max) == (0.2, 1.0, 1.0, 1.0)
    assert (big.dt, big.p_max, big.v_max, big.a_max) == (0.5, 2.0, 2.0, 1.0)
    assert small.exit_penalty == big.exit_penalty == 50.0
    assert small.state_names == ("x", "v") and small.action_names == ("a",)
    assert small.events == small.failure_events == ("out_of_world",)
    low, high = big.scale_bounds
    np.testing.assert_array_equal(high, [2.0, 2.0])
    np.testing.assert_array_equal(low, [-2.0, -2.0])
    # the observation box is strictly wider than the world
    assert np.all(big.observation_space.high > high) and np.all(big.observation_space.low < low)


@pytest.mark.parametrize("env_id", IDS)
def test_same_seed_same_rollout(env_id: str) -> None:
    actions = np.random.default_rng(7).uniform(-1.5, 1.5, size=(HORIZON[env_id], 1))
    runs = []
    for _ in range(2):
        env = gym.make(env_id)
        obs, info = env.reset(seed=123)
        trace = [(obs.tolist(), info)]
        for a in actions:
            obs, r, term, trunc, info = env.step(a)
            trace.append((obs.tolist(), r, term, trunc, info))
            if term or trunc:
                break
        runs.append(trace)
    assert runs[0] == runs[1]
    other = gym.make(env_id).reset(seed=124)[0]
    assert other.tolist() != runs[0][0][0]


@pytest.mark.parametrize("env_id", IDS)
def test_step_equals_closed_form_zoh(env_id: str) -> None:
    env = gym.make(env_id)
    base = env.unwrapped
    rng = np.random.default_rng(0)
    dt = base.dt
    for _ in range(200):
        p, v = rng.uniform(-1, 1, size=2) * base.bounds
        a = rng.uniform(-base.a_max, base.a_max)
        env.reset(options={"state": (p, v)})
        obs, r, term, _, info = env.step(np.array([a], dtype=np.float32))
        a32 = float(np.float32(a))  # the env receives the float32 action
        p_next, v_next = p + dt * v + 0.5 * dt**2 * a32, v + dt * a32
        np.testing.assert_allclose(base.state, [p_next, v_next], rtol=0, atol=1e-12)
        np.testing.assert_array_equal(obs, np.float32([p_next, v_next]))
        out = not (abs(p_next) <= base.p_max and abs(v_next) <= base.v_max)
        assert term is out and info["out_of_world"] is out
        assert r == pytest.approx(-(p * p + a32 * a32) * dt - 50.0 * out, abs=1e-12)


@pytest.mark.parametrize("dt", [0.05, 0.2, 0.5])
def test_zoh_matrices_and_batched_functions(dt: float) -> None:
    A, B = zoh_matrices(dt)
    np.testing.assert_allclose(A, [[1.0, dt], [0.0, 1.0]], atol=1e-14)
    np.testing.assert_allclose(B, [[0.5 * dt * dt], [dt]], atol=1e-14)
    rng = np.random.default_rng(1)
    states = rng.uniform(-3, 3, size=(64, 2))
    actions = rng.uniform(-1, 1, size=(64, 1))
    batched = transition(states, actions, dt)
    np.testing.assert_allclose(batched, states @ A.T + actions @ B.T, atol=1e-12)
    bounds = np.array([2.0, 2.0])
    rewards = reward(states, actions, batched, bounds, dt, 50.0)
    for i in range(64):
        np.testing.assert_array_equal(transition(states[i], actions[i], dt), batched[i])
        assert rewards[i] == reward(states[i], actions[i], batched[i], bounds, dt, 50.0)
    assert rewards.shape == (64,) and terminal(batched, bounds).shape == (64,)


def test_world_bounds_are_inclusive_and_penalty_is_additive() -> None:
    bounds = np.array([1.0, 1.0])
    edge = np.array([[1.0, -1.0], [-1.0, 1.0], [1.0 + 1e-9, 0.0], [0.0, -1.0 - 1e-9]])
    np.testing.assert_array_equal(in_world(edge, bounds), [True, True, False, False])
    np.testing.assert_array_equal(terminal(edge, bounds), [False, False, True, True])
    s, a = np.array([0.5, 0.0]), np.array([0.25])
    r_in = reward(s, a, edge[0], bounds, 0.2, 50.0)
    r_out = reward(s, a, edge[2], bounds, 0.2, 50.0)
    assert r_in == pytest.approx(-(0.25 + 0.0625) * 0.2)
    assert r_out == pytest.approx(r_in - 50.0)


def test_exit_step_reports_the_event_and_terminates() -> None:
    env = gym.make(IDS[0])
    obs, info = env.reset(seed=0, options={"state": (0.99, 0.9)})
    assert info == {"out_of_world": False}
    obs, r, term, trunc, info = env.step([1.0])
    assert term and not trunc and info["out_of_world"]
    assert obs in env.observation_space  # the state past the boundary is a valid observation
    assert r < -50.0
    with pytest.raises(RuntimeError, match="reset"):
        env.unwrapped.step([0.0])


@pytest.mark.parametrize("env_id", IDS)
def test_events_in_info_on_reset_and_every_step(env_id: str) -> None:
    env = gym.make(env_id)
    _, info = env.reset(seed=5)
    assert set(env.unwrapped.events) <= set(info)
    rng = np.random.default_rng(5)
    for _ in range(HORIZON[env_id]):
        obs, _, term, trunc, info = env.step(rng.uniform(-1, 1, size=1))
        assert obs in env.observation_space
        assert isinstance(info["out_of_world"], bool) and info["out_of_world"] is term
        if term or trunc:
            break


def test_bad_actions_raise_and_out_of_box_actions_clip() -> None:
    env = gym.make(IDS[1]).unwrapped
    env.reset(seed=0)
    for bad in ([np.nan], [np.inf], [0.1, 0.2], "fast"):
        with pytest.raises((TypeError, ValueError), match="action"):
            env.step(bad)
    env.reset(options={"state": (0.5, 0.0)})
    clipped = env.step([7.0])
    env.reset(options={"state": (0.5, 0.0)})
    at_edge = env.step([1.0])
    np.testing.assert_array_equal(clipped[0], at_edge[0])
    assert clipped[1] == at_edge[1]


def test_bad_reset_options_raise() -> None:
    env = gym.make(IDS[0]).unwrapped
    for state in ((0.1,), (0.1, 0.2, 0.3), (np.nan, 0.0), (1.5, 0.0), (0.0, -1.01)):
        with pytest.raises(ValueError, match="options"):
            env.reset(options={"state": state})
    with pytest.raises(ValueError, match="unknown reset option"):
        env.reset(options={"start": (0.0, 0.0)})
    obs, _ = env.reset(options={"state": [-1.0, 1.0]})  # the boundary itself is allowed
    np.testing.assert_array_equal(obs, [-1.0, 1.0])


def test_default_start_distributions() -> None:
    for env_id, half in zip(IDS, (1.0, 1.5), strict=True):
        env = gym.make(env_id)
        starts = np.array([env.reset(seed=s)[0] for s in range(200)])
        assert np.all(starts[:, 1] == 0.0)
        assert np.all(np.abs(starts[:, 0]) <= half)
        assert np.abs(starts[:, 0]).max() > 0.9 * half  # spread over the whole interval


def test_constructor_validation_and_variants() -> None:
    for kwargs in (
        {"dt": 0.0},
        {"p_max": -1.0},
        {"a_max": np.nan},
        {"exit_penalty": -1.0},
        {"start_p_max": 3.0},
        {"render_mode": "human"},
    ):
        with pytest.raises(ValueError):
            CartCenteringEnv(**kwargs)
    env = gym.make(IDS[0], dt=0.05, max_episode_steps=200)
    assert env.unwrapped.dt == 0.05 and env.spec is not None
    assert env.spec.max_episode_steps == 200


def test_render_rgb_array() -> None:
    env = gym.make(IDS[1], render_mode="rgb_array")
    env.reset(seed=0)
    frame = env.render()
    assert isinstance(frame, np.ndarray) and frame.dtype == np.uint8
    assert frame.ndim == 3 and frame.shape[2] == 3
    env.unwrapped.reset(options={"state": (-1.9, 0.0)})
    assert not np.array_equal(env.render(), frame)  # the cart moved


# -- LQR reference ------------------------------------------------------------------


@pytest.mark.parametrize(
    ("env_id", "gain"),
    [
        ("lazyrl/CartCenteringSmall-v0", [0.8682, 1.3177]),
        ("lazyrl/CartCentering-v0", [0.7035, 1.1861]),
    ],
)
def test_lqr_gain_is_the_riccati_solution(env_id: str, gain: list[float]) -> None:
    env = gym.make(env_id)
    agent = lazyrl.make_agent("lqr", env)
    assert isinstance(agent, LQRAgent) and isinstance(agent.law, LinearFeedback)
    np.testing.assert_allclose(agent.law.K, [gain], atol=5e-5)
    # independently: the fixed point of the Riccati recursion from P = Q
    A, B = zoh_matrices(env.unwrapped.dt)
    Q, R = np.diag([1.0, 0.0]), np.eye(1)
    P = Q.copy()
    for _ in range(2000):
        K = np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)
        P = Q + A.T @ P @ (A - B @ K)
    np.testing.assert_allclose(agent.law.P, P, rtol=1e-8)
    np.testing.assert_allclose(agent.law.K, K, rtol=1e-8)


def test_discounted_gain_matches_discounted_recursion() -> None:
    gamma = 0.95
    A, B = zoh_matrices(0.2)
    Q, R = np.diag([1.0, 0.0]), np.eye(1)
    K, P = discrete_lqr(A, B, Q, R, gamma)
    P_it = Q.copy()
    for _ in range(3000):
        K_it = gamma * np.linalg.solve(R + gamma * B.T @ P_it @ B, B.T @ P_it @ A)
        P_it = Q + gamma * A.T @ P_it @ A - gamma * A.T @ P_it @ B @ K_it
    np.testing.assert_allclose(P, P_it, rtol=1e-8)
    np.testing.assert_allclose(K, K_it, rtol=1e-8)
    env = gym.make(IDS[0])
    assert lazyrl.make_agent("lqr", env, gamma=gamma).law.K == pytest.approx(K)
    assert lqr_controller(env, gamma=gamma).K == pytest.approx(K)
    with pytest.raises(ValueError, match="gamma"):
        LQRAgent(env, gamma=1.5)


def _rollout(env: gym.Env, agent: LQRAgent, state: tuple[float, float]) -> float:
    obs, _ = env.reset(options={"state": state})
    total = 0.0
    while True:
        obs, r, term, trunc, _ = env.step(agent.predict(obs))
        total += float(r)
        if term or trunc:
            return total


@pytest.mark.parametrize(
    ("env_id", "expected"),
    [("lazyrl/CartCenteringSmall-v0", -1.5177), ("lazyrl/CartCentering-v0", -1.6861)],
)
def test_lqr_return_from_one(env_id: str, expected: float) -> None:
    env = gym.make(env_id)
    agent = lazyrl.make_agent("lqr", env)
    total = _rollout(env, agent, (1.0, 0.0))
    assert total == pytest.approx(expected, abs=1e-3)
    assert total == pytest.approx(agent.law.predicted_return([1.0, 0.0]), abs=1e-3)


def test_lqr_return_scales_with_the_start_on_cc_a() -> None:
    env = gym.make(IDS[0])
    agent = lazyrl.make_agent("lqr", env)
    for p0 in (-1.0, 0.5, -0.25, 0.125):
        assert _rollout(env, agent, (p0, 0.0)) == pytest.approx(-1.5177 * p0**2, rel=1e-3)


@pytest.mark.parametrize("env_id", IDS)
def test_lqr_never_fails_over_full_episodes(env_id: str) -> None:
    env = gym.make(env_id)
    agent = lazyrl.make_agent("lqr", env, seed=3)
    agent.learn(env, trials=5)
    assert len(agent.history_) == 5
    assert all(h["failure"] == 0 and h["out_of_world"] == 0 for h in agent.history_)
    assert all(h["length"] == HORIZON[env_id] for h in agent.history_)
    # the random agent fails at least sometimes on the coarse problem: the test can fail
    if env_id == IDS[1]:
        rnd = lazyrl.make_agent("random", env, seed=3).learn(env, trials=5)
        assert np.mean([h["return"] for h in rnd.history_]) < np.mean(
            [h["return"] for h in agent.history_]
        )


def test_lqr_action_is_clipped_and_rejects_other_envs() -> None:
    env = gym.make(IDS[1])
    agent = lazyrl.make_agent("lqr", env)
    np.testing.assert_array_equal(agent.predict([2.0, 2.0]), [-1.0])
    np.testing.assert_allclose(agent.predict([0.1, 0.0]), -agent.law.K @ [0.1, 0.0])
    with pytest.raises(TypeError, match="cart-centering"):
        lqr_controller(gym.make("MountainCarContinuous-v0"))
    with pytest.raises(ValueError, match="no controller for Continuous_MountainCarEnv"):
        LQRAgent(gym.make("MountainCarContinuous-v0"))
