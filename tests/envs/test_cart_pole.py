"""Continuous-force cart-pole and its LQR reference (docs/domains.md §3)."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.envs.classic_control import CartPoleEnv
from gymnasium.utils.env_checker import check_env

import lazyrl
from lazyrl.agents.reference import LQRAgent
from lazyrl.envs.cart_pole import (
    THETA_THRESHOLD,
    ContinuousCartPoleEnv,
    linearize,
    lqr_controller,
    reward,
    running_cost,
    terminal,
    transition,
)

ENV_ID = "lazyrl/CartPole-v0"
WRAPPER_WARNING = "is different from the unwrapped version"
# The force is in newtons, F ∈ [−10, 10] (docs/domains.md §3.2), so check_env's advice to use a
# normalized action box is expected; every other warning is a failure.
NORMALIZE_WARNING = "we recommend using a symmetric and normalized space"


def _unexpected_warnings(env: gym.Env) -> list[str]:
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env)
    messages = [str(w.message) for w in caught]
    return [m for m in messages if WRAPPER_WARNING not in m and NORMALIZE_WARNING not in m]


def test_check_env_without_unexpected_warnings() -> None:
    env = gym.make(ENV_ID)
    assert _unexpected_warnings(env.unwrapped) == []
    assert _unexpected_warnings(env) == []


def test_names_spaces_and_constants() -> None:
    env = gym.make(ENV_ID).unwrapped
    assert isinstance(env, ContinuousCartPoleEnv)
    assert env.state_names == ("x", "x_dot", "theta", "theta_dot")
    assert env.action_names == ("F",)
    assert env.events == env.failure_events == ("out_of_world", "pole_down")
    assert (env.gravity, env.masscart, env.masspole, env.length) == (9.8, 1.0, 0.1, 0.5)
    assert env.tau == env.dt == 0.02 and env.force_max == 10.0
    assert env.x_threshold == 2.4 and env.theta_threshold == pytest.approx(0.2094, abs=1e-4)
    np.testing.assert_array_equal(env.action_space.high, [10.0])
    low, high = env.scale_bounds
    assert np.all(np.isfinite(low)) and np.all(np.isfinite(high))
    assert np.all(env.observation_space.high > high) and np.all(env.observation_space.low < low)


def test_same_seed_same_rollout() -> None:
    actions = np.random.default_rng(3).uniform(-10, 10, size=(200, 1))
    runs = []
    for _ in range(2):
        env = gym.make(ENV_ID)
        obs, info = env.reset(seed=99)
        trace = [(obs.tolist(), info)]
        for a in actions:
            obs, r, term, trunc, info = env.step(a)
            trace.append((obs.tolist(), r, term, trunc, info))
            if term or trunc:
                break
        runs.append(trace)
    assert runs[0] == runs[1]
    assert gym.make(ENV_ID).reset(seed=100)[0].tolist() != runs[0][0][0]


def test_transition_equals_gymnasium_cartpole() -> None:
    gym_env = CartPoleEnv()
    gym_env.reset(seed=0)
    rng = np.random.default_rng(0)
    states = rng.uniform([-2.4, -2.0, -0.3, -3.0], [2.4, 2.0, 0.3, 3.0], size=(300, 4))
    forces = rng.uniform(-10, 10, size=300)
    forces[:5] = 0.0
    ours = transition(states, forces[:, None])
    env = gym.make(ENV_ID).unwrapped
    for state, force, mine in zip(states, forces, ours, strict=True):
        gym_env.state = state.copy()
        gym_env.steps_beyond_terminated = None
        gym_env.force_mag = abs(force)
        _, _, gym_terminated, _, _ = gym_env.step(1 if force > 0 else 0)
        np.testing.assert_allclose(mine, gym_env.state, rtol=1e-6, atol=1e-12)
        assert bool(terminal(mine)) is gym_terminated
        # the env itself (float32 observation) agrees with Gymnasium's float64 state
        if np.all(np.abs(state) <= env.scale_bounds[1]):
            env.reset(options={"state": state})
            obs, _, term, _, _ = env.step(np.array([force], dtype=np.float32))
            gym_env.state = state.copy()
            gym_env.force_mag = abs(float(np.float32(force)))
            gym_env.steps_beyond_terminated = None
            gym_env.step(1 if force > 0 else 0)
            np.testing.assert_allclose(obs, gym_env.state, rtol=1e-6, atol=1e-6)
            assert term is bool(terminal(gym_env.state))


def test_batched_equals_looped_and_reward_formula() -> None:
    rng = np.random.default_rng(1)
    states = rng.uniform(-0.3, 0.3, size=(50, 4))
    forces = rng.uniform(-10, 10, size=(50, 1))
    nxt = transition(states, forces)
    rewards = reward(states, forces, nxt)
    for i in range(50):
        np.testing.assert_array_equal(transition(states[i], forces[i]), nxt[i])
        x, xd, th, thd = states[i]
        cost = th**2 + 0.1 * thd**2 + 0.01 * xd**2 + 0.01 * x**2 + 0.001 * (forces[i, 0] / 10) ** 2
        assert running_cost(states[i], forces[i]) == pytest.approx(cost, rel=1e-12)
        failed = abs(nxt[i, 0]) > 2.4 or abs(nxt[i, 2]) > THETA_THRESHOLD
        assert rewards[i] == pytest.approx(-cost - 100.0 * failed, rel=1e-12)


def test_linearization_matches_finite_differences() -> None:
    A, B = linearize()
    h = 1e-6
    zero, f0 = np.zeros(4), np.zeros(1)
    A_fd = np.column_stack(
        [(transition(zero + h * e, f0) - transition(zero - h * e, f0)) / (2 * h) for e in np.eye(4)]
    )
    B_fd = ((transition(zero, f0 + h) - transition(zero, f0 - h)) / (2 * h))[:, None]
    np.testing.assert_allclose(A, A_fd, atol=1e-8)
    np.testing.assert_allclose(B, B_fd, atol=1e-8)


def test_failure_events_penalty_and_balance_time() -> None:
    env = gym.make(ENV_ID)
    _, info = env.reset(seed=0, options={"state": (0.0, 0.0, 0.0, 0.0)})
    assert info == {
        "out_of_world": False,
        "pole_down": False,
        "balance_steps": 0,
        "balance_time": 0.0,
    }
    for k in range(1, 4):
        _, _, term, _, info = env.step([0.0])
        assert not term and info["balance_steps"] == k
        assert info["balance_time"] == pytest.approx(0.02 * k)
    # the pole just inside 12° and falling: the next step fails with pole_down
    env.reset(options={"state": (0.0, 0.0, 0.2094, 3.0)})
    _, r, term, trunc, info = env.step([0.0])
    assert term and not trunc and info["pole_down"] and not info["out_of_world"]
    assert info["balance_steps"] == 0
    assert r == pytest.approx(-(0.2094**2 + 0.1 * 9.0) - 100.0)
    # the cart at the edge and moving out: out_of_world
    env.reset(options={"state": (2.39, 2.0, 0.0, 0.0)})
    _, r, term, _, info = env.step([10.0])
    assert term and info["out_of_world"] and not info["pole_down"]
    assert r < -100.0
    with pytest.raises(RuntimeError, match="reset"):
        env.unwrapped.step([0.0])


def test_observations_stay_in_the_box_under_extreme_forces() -> None:
    """Constant and bang-bang forces from anywhere in the start box: every emitted state,
    including the failing one, lies in the observation space."""
    env = gym.make(ENV_ID).unwrapped
    space = env.observation_space
    low, high = env.scale_bounds
    rng = np.random.default_rng(2)
    s = rng.uniform(low, high, size=(4000, 4))
    kind = rng.integers(0, 4, size=4000)
    alive = np.ones(4000, dtype=bool)
    for _ in range(500):
        push = np.sign(s[:, 2] + 1e-12) * 10.0  # pushes the pole over
        f = np.select(
            [kind == 0, kind == 1, kind == 2], [10.0, -10.0, push], rng.uniform(-10, 10, 4000)
        )
        s[alive] = transition(s[alive], f[alive, None])
        obs = s[alive].astype(np.float32)
        assert np.all(obs >= space.low) and np.all(obs <= space.high)
        alive &= ~terminal(s)
        if not alive.any():
            break


def test_events_in_info_every_step() -> None:
    env = gym.make(ENV_ID)
    _, info = env.reset(seed=4)
    assert {"out_of_world", "pole_down"} <= set(info)
    rng = np.random.default_rng(4)
    while True:
        obs, _, term, trunc, info = env.step(rng.uniform(-10, 10, size=1))
        assert obs in env.observation_space
        assert isinstance(info["out_of_world"], bool) and isinstance(info["pole_down"], bool)
        assert term is (info["out_of_world"] or info["pole_down"])
        if term or trunc:
            break


def test_bad_actions_bad_options_and_clipping() -> None:
    env = gym.make(ENV_ID).unwrapped
    env.reset(seed=0)
    for bad in ([np.nan], [-np.inf], [1.0, 2.0]):
        with pytest.raises(ValueError, match="action"):
            env.step(bad)
    for state in (
        (0.0, 0.0, 0.0),
        (0.0, 0.0, np.nan, 0.0),
        (0.0, 0.0, 0.3, 0.0),
        (3.0, 0.0, 0.0, 0.0),
    ):
        with pytest.raises(ValueError, match="options"):
            env.reset(options={"state": state})
    start = (0.1, -0.2, 0.05, 0.3)
    env.reset(options={"state": start})
    big = env.step([1000.0])
    env.reset(options={"state": start})
    edge = env.step([10.0])
    np.testing.assert_array_equal(big[0], edge[0])
    assert big[1] == edge[1]


def test_default_start_and_constructor_validation() -> None:
    env = gym.make(ENV_ID)
    starts = np.array([env.reset(seed=s)[0] for s in range(100)])
    assert np.all(np.abs(starts) <= 0.05) and np.abs(starts).max() > 0.045
    for kwargs in (
        {"tau": 0.0},
        {"masspole": -0.1},
        {"force_max": np.inf},
        {"cost_weights": (1.0, 2.0)},
        {"failure_penalty": -1.0},
        {"render_mode": "human"},
    ):
        with pytest.raises(ValueError):
            ContinuousCartPoleEnv(**kwargs)


def test_render_rgb_array() -> None:
    env = gym.make(ENV_ID, render_mode="rgb_array")
    env.reset(seed=0, options={"state": (0.0, 0.0, 0.0, 0.0)})
    upright = env.render()
    assert isinstance(upright, np.ndarray) and upright.dtype == np.uint8
    assert upright.ndim == 3 and upright.shape[2] == 3
    env.unwrapped.reset(options={"state": (0.0, 0.0, 0.2, 0.0)})
    assert not np.array_equal(env.render(), upright)  # the pole is drawn at its angle


# -- LQR reference ------------------------------------------------------------------


def test_lqr_gain_solves_the_riccati_equation() -> None:
    agent = lazyrl.make_agent("lqr", gym.make(ENV_ID))
    assert isinstance(agent, LQRAgent)
    A, B = linearize()
    Q, R = np.diag([0.01, 0.01, 1.0, 0.1]), np.array([[0.001 / 100]])
    P, K = agent.law.P, agent.law.K
    residual = A.T @ P @ A - P - A.T @ P @ B @ np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A) + Q
    np.testing.assert_allclose(residual, 0.0, atol=1e-8 * np.abs(P).max())
    np.testing.assert_allclose(K, np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A), rtol=1e-10)
    assert np.all(np.abs(np.linalg.eigvals(A - B @ K)) < 1.0)  # the closed loop is stable
    # pushes towards the side the pole leans to
    assert agent.predict([0.0, 0.0, 0.01, 0.0])[0] > 0.0


def test_lqr_balances_every_seeded_episode() -> None:
    env = gym.make(ENV_ID)
    agent = lazyrl.make_agent("lqr", env, seed=11)
    agent.learn(env, trials=5)
    assert [h["failure"] for h in agent.history_] == [0] * 5
    assert [h["length"] for h in agent.history_] == [500] * 5
    assert all(h["pole_down"] == 0 and h["out_of_world"] == 0 for h in agent.history_)
    rnd = lazyrl.make_agent("random", env, seed=11).learn(env, trials=5)
    assert sum(h["failure"] for h in rnd.history_) == 5  # random forces drop the pole
    assert max(h["return"] for h in rnd.history_) < min(h["return"] for h in agent.history_)


def test_lqr_clips_and_rejects_other_envs() -> None:
    agent = LQRAgent(gym.make(ENV_ID))
    np.testing.assert_array_equal(agent.predict([0.0, 0.0, 0.2, 3.0]), [10.0])
    with pytest.raises(TypeError, match="ContinuousCartPoleEnv"):
        lqr_controller(gym.make("lazyrl/CartCentering-v0"))
