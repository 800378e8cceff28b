"""The neural-network SARSA baseline ``nn-q`` (paper §2, docs/domains.md §6.5): network gradients,
the semi-gradient SARSA step, exploration, determinism, checkpoints, a generic env and
one learning test on CC-A."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
import pytest

import lazyrl  # noqa: F401  (registers the lazyrl envs)
from lazyrl.agents import make_agent
from lazyrl.agents.neural_q import (
    MLPParams,
    NeuralQ,
    mlp_forward,
    mlp_init,
    mlp_input_grad,
    mlp_param_grad,
)

CC_A = "lazyrl/CartCenteringSmall-v0"


def _params(seed: int = 0, n_inputs: int = 3, n_hidden: int = 5) -> MLPParams:
    rng = np.random.default_rng(seed)
    return mlp_init(n_inputs, n_hidden, init_scale=1.5, q0=-0.3, rng=rng)


def _perturbed(params: MLPParams, field: int, index: tuple[int, ...], eps: float) -> MLPParams:
    arrays = [p.copy() for p in params]
    arrays[field][index] += eps
    return MLPParams(*arrays)


# -- network math ------------------------------------------------------------------


def test_param_grad_matches_central_differences():
    params = _params()
    x = np.random.default_rng(1).uniform(-1.0, 1.0, size=(4, 3))
    grad = mlp_param_grad(params, x)
    eps = 1e-6
    for field, value in enumerate(params):
        for index in np.ndindex(value.shape):
            up = mlp_forward(_perturbed(params, field, index, eps), x)[0]
            down = mlp_forward(_perturbed(params, field, index, -eps), x)[0]
            numeric = (up - down) / (2 * eps)
            analytic = grad[field][(slice(None), *index)]
            np.testing.assert_allclose(analytic, numeric, rtol=1e-6, atol=1e-8)


def test_input_grad_matches_central_differences():
    params = _params(seed=3)
    x = np.random.default_rng(2).uniform(-1.0, 1.0, size=(6, 3))
    analytic = mlp_input_grad(params, x)
    eps = 1e-6
    for j in range(3):
        step = np.zeros(3)
        step[j] = eps
        numeric = (mlp_forward(params, x + step)[0] - mlp_forward(params, x - step)[0]) / (2 * eps)
        np.testing.assert_allclose(analytic[:, j], numeric, rtol=1e-6, atol=1e-8)


def test_batched_forward_equals_loop():
    params = _params(seed=4)
    x = np.random.default_rng(5).normal(size=(7, 3))
    batched = mlp_forward(params, x)[0]
    looped = [mlp_forward(params, row[None, :])[0][0] for row in x]
    np.testing.assert_allclose(batched, looped, rtol=1e-12)
    assert mlp_forward(params, np.zeros((1, 3)))[0].shape == (1,)


def test_init_is_seeded_and_starts_at_q0_bias():
    a, b = _params(seed=9), _params(seed=9)
    for pa, pb in zip(a, b, strict=True):
        np.testing.assert_array_equal(pa, pb)
    assert float(a.b2) == -0.3
    assert not np.array_equal(_params(seed=9).w1, _params(seed=10).w1)


# -- the agent's Q-function and update ----------------------------------------------


def test_action_grad_matches_finite_differences_through_scaling():
    env = gym.make("Pendulum-v1")  # action range 4, so the chain-rule factor is not 1
    agent = NeuralQ(env, seed=0)
    rng = np.random.default_rng(0)
    obs = rng.uniform(-1.0, 1.0, size=(5, 3))
    act = rng.uniform(-1.5, 1.5, size=(5, 1))
    eps = 1e-6
    numeric = (agent.q_values(obs, act + eps) - agent.q_values(obs, act - eps)) / (2 * eps)
    np.testing.assert_allclose(agent.network.q_action_grad(obs, act)[:, 0], numeric, rtol=1e-6,
                               atol=1e-9)


def test_sarsa_step_moves_q_toward_target_by_alpha_delta_grad_norm():
    env = gym.make(CC_A)
    alpha = 1e-3
    agent = NeuralQ(env, seed=1, learning_rate=alpha)
    s, a = np.array([0.4, -0.2]), np.array([0.3])
    s2, a2 = np.array([0.35, -0.1]), np.array([-0.5])
    reward = -0.7
    x = agent.network._inputs(s, a)
    grad = mlp_param_grad(agent.params_, x)
    grad_sq = sum(float(np.sum(g[0] ** 2)) for g in grad)
    before = agent.q_values(s, a)[0]
    target = reward + 0.99 * agent.q_values(s2, a2)[0]
    delta = agent.update(s, a, reward, s2, False, a2).td_error
    assert delta == pytest.approx(target - before, rel=1e-12)
    after = agent.q_values(s, a)[0]
    # first order in α: ΔQ = α δ |∇_w Q|²; the step moves Q toward the target, not past it
    assert after - before == pytest.approx(alpha * delta * grad_sq, rel=1e-2)
    assert abs(target - after) < abs(target - before)
    assert agent.n_updates_ == 1


def test_terminal_transition_does_not_bootstrap():
    env = gym.make(CC_A)
    s, a, s2 = np.array([0.9, 0.5]), np.array([1.0]), np.array([1.02, 0.7])
    first = NeuralQ(env, seed=2)
    q_sa = first.q_values(s, a)[0]
    # whatever next action is passed, a terminal step's target is the reward alone
    assert first.update(s, a, -50.0, s2, True, np.array([0.8])).td_error == pytest.approx(
        -50.0 - q_sa)
    second = NeuralQ(env, seed=2)
    assert second.update(s, a, -50.0, s2, True, None).td_error == pytest.approx(-50.0 - q_sa)
    for p1, p2 in zip(first.params_, second.params_, strict=True):
        np.testing.assert_array_equal(p1, p2)
    third = NeuralQ(env, seed=2)
    q_next = third.q_values(s2, np.array([0.8]))[0]
    assert q_next != pytest.approx(0.0, abs=1e-6)  # so the comparison below can fail
    bootstrapped = third.update(s, a, -50.0, s2, False, np.array([0.8])).td_error
    assert bootstrapped == pytest.approx(-50.0 + 0.99 * q_next - q_sa)


def test_greedy_action_is_in_box_and_not_worse_than_grid():
    env = gym.make("Pendulum-v1")
    agent = NeuralQ(env, seed=3, init_scale=3.0)
    obs = np.array([0.2, -0.9, 3.0])
    action, value = agent.greedy_action(obs)
    assert action.shape == (1,) and -2.0 <= action[0] <= 2.0
    grid = np.linspace(-2.0, 2.0, 201)[:, None]
    best_grid = agent.q_values(np.repeat(obs[None], 201, axis=0), grid).max()
    assert value == pytest.approx(agent.q_values(obs, action)[0])
    assert value >= best_grid - 1e-3


# -- exploration, determinism, checkpoints, generic envs ---------------------------


def test_exploration_decays_per_trial_and_is_recorded():
    env = gym.make(CC_A, max_episode_steps=5)
    agent = NeuralQ(env, seed=4, exploration_decay=0.5)
    agent.learn(env, trials=3)
    sigmas = [r["exploration_sigma"] for r in agent.history_]
    np.testing.assert_allclose(sigmas, [0.2, 0.1, 0.05])
    assert [r["updates"] for r in agent.history_] == [r["length"] for r in agent.history_]
    assert all(r["weight_norm"] > 0 for r in agent.history_)


def test_stochastic_predict_explores_deterministic_does_not():
    env = gym.make(CC_A)
    agent = NeuralQ(env, seed=5)
    obs = np.array([0.5, 0.0])
    greedy = {float(agent.predict(obs)[0]) for _ in range(3)}
    noisy = {float(agent.predict(obs, deterministic=False)[0]) for _ in range(10)}
    assert len(greedy) == 1
    assert len(noisy) > 1
    assert all(-1.0 <= a <= 1.0 for a in noisy)


def _history_without_time(agent: Any) -> list[dict[str, Any]]:
    return [{k: v for k, v in r.items() if k != "wall_s"} for r in agent.history_]


def test_same_seed_same_history():
    def run(seed: int) -> list[dict[str, Any]]:
        env = gym.make(CC_A, max_episode_steps=20)
        return _history_without_time(NeuralQ(env, seed=seed).learn(env, trials=3))

    assert run(11) == run(11)
    assert run(11) != run(12)


def test_save_load_round_trip_gives_identical_predictions(tmp_path):
    env = gym.make(CC_A, max_episode_steps=20)
    agent = NeuralQ(env, seed=6).learn(env, trials=2)
    loaded = NeuralQ.load(agent.save(tmp_path / "nn.pkl"))
    for obs in np.random.default_rng(0).uniform(-1, 1, size=(5, 2)):
        np.testing.assert_array_equal(loaded.predict(obs), agent.predict(obs))
    assert loaded.history_ == agent.history_


def test_runs_on_pendulum():
    env = gym.make("Pendulum-v1", max_episode_steps=100)
    agent = make_agent("nn-q", env, seed=7)
    agent.learn(env, trials=3)
    assert sum(r["updates"] for r in agent.history_) == 300
    for obs in np.random.default_rng(1).uniform([-1, -1, -8], [1, 1, 8], size=(5, 3)):
        action = agent.predict(obs)
        assert action.shape == (1,) and -2.0 <= action[0] <= 2.0


@pytest.mark.parametrize(
    ("params", "name"),
    [
        ({"learning_rate": 0.0}, "learning_rate"),
        ({"gamma": 1.5}, "gamma"),
        ({"n_hidden": 0}, "n_hidden"),
        ({"init_scale": float("nan")}, "init_scale"),
        ({"exploration_decay": 0.0}, "exploration_decay"),
        ({"obs_bounds": ([0.0, 0.0], [1.0, -1.0])}, "obs_bounds"),
        ({"obs_bounds": ([0.0], [1.0])}, "obs_bounds"),
    ],
)
def test_bad_hyperparameters_raise_naming_them(params, name):
    with pytest.raises(ValueError, match=name):
        NeuralQ(gym.make(CC_A), seed=0, **params)


def test_make_agent_refuses_unknown_parameter():
    with pytest.raises(ValueError, match="learning_rate"):
        make_agent("nn-q", CC_A, seed=0, learning_rat=0.1)


# -- learning (slow) --------------------------------------------------------------------


class _AlternatingStarts(gym.Wrapper):
    """Reset at (+p0, 0), (−p0, 0), (+p0, 0), … (the Figure 1 sign rule, docs/domains.md §2.4)."""

    def __init__(self, env: gym.Env, p0: float) -> None:
        super().__init__(env)
        self.p0, self.count = p0, 0

    def reset(self, *, seed=None, options=None):
        sign = 1.0 if self.count % 2 == 0 else -1.0
        self.count += 1
        return self.env.reset(seed=seed, options={"state": (sign * self.p0, 0.0)})


def _greedy_rollout(agent: NeuralQ, p0: float) -> tuple[float, bool]:
    """Undiscounted greedy return on CC-A from (p0, 0), and whether the cart left the world."""
    env = gym.make(CC_A)
    obs, _ = env.reset(seed=0, options={"state": (p0, 0.0)})
    total = 0.0
    while True:
        obs, reward, terminated, truncated, _ = env.step(agent.predict(obs))
        total += float(reward)
        if terminated or truncated:
            return total, bool(terminated)


@pytest.mark.slow
def test_learns_to_keep_the_cart_in_the_world():
    # The easy skill the network does learn on CC-A (the module notes say what it does not).
    for seed in (0, 1, 2):
        env = _AlternatingStarts(gym.make(CC_A), 1.0)
        agent = NeuralQ(env, seed=seed).learn(env, trials=80)
        failures = [r["failure"] for r in agent.history_]
        assert sum(failures[-20:]) < sum(failures[:20]), (seed, failures)
        for p0 in (1.0, -1.0):
            total, left = _greedy_rollout(agent, p0)
            assert not left, (seed, p0, total)
