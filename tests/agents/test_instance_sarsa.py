"""Instance-based SARSA ``kr-q`` / ``lwr-q`` (paper §2, docs/domains.md §6.2) and the shared
Gaussian exploration noise: the SARSA backup on a hand-built memory, terminal steps,
exploration decay, determinism, checkpoints, a generic env and one learning test each."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
import pytest

import lazyrl  # noqa: F401  (registers the lazyrl envs)
from lazyrl.agents import make_agent
from lazyrl.agents.exploration import GaussianExploration, perturb_action, resolve_obs_bounds
from lazyrl.agents.instance_sarsa import InstanceSarsa
from lazyrl.agents.reference import LQRAgent
from lazyrl.memory import lwr_coefficients
from lazyrl.types import Transition

CC_A = "lazyrl/CartCenteringSmall-v0"


# -- exploration noise ------------------------------------------------------------------


def test_exploration_width_decays_per_trial_down_to_the_floor():
    noise = GaussianExploration([-2.0, 0.0], [2.0, 1.0], scale=0.1, decay=0.5, min_scale=0.02)
    np.testing.assert_allclose(noise.sigma, [0.4, 0.1])
    noise.end_trial()
    np.testing.assert_allclose(noise.sigma, [0.2, 0.05])
    for _ in range(5):
        noise.end_trial()
    np.testing.assert_allclose(noise.sigma, [0.08, 0.02])  # 0.1 · 0.5⁶ < 0.02: the floor


def test_perturbed_actions_are_clipped_and_have_the_requested_spread():
    rng = np.random.default_rng(0)
    low, high = np.array([-1.0]), np.array([1.0])
    centre = perturb_action(np.zeros((20000, 1)), np.array([0.2]), low, high, rng)
    assert abs(centre.std() - 0.2) < 0.005
    edge = perturb_action(np.ones((1000, 1)), np.array([0.5]), low, high, rng)
    assert edge.max() == 1.0 and edge.min() >= -1.0
    assert np.mean(edge == 1.0) > 0.4  # about half the draws land past the face


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"scale": -0.1}, "exploration_scale"),
        ({"decay": 0.0}, "exploration_decay"),
        ({"decay": 1.5}, "exploration_decay"),
        ({"min_scale": 0.5}, "exploration_min_scale"),
    ],
)
def test_exploration_rejects_bad_values(kwargs, name):
    with pytest.raises(ValueError, match=name):
        GaussianExploration([-1.0], [1.0], **kwargs)


def test_obs_bounds_come_from_the_env_or_the_user():
    env = gym.make(CC_A)
    low, high = resolve_obs_bounds(env, None, 2)
    np.testing.assert_array_equal(low, [-1.0, -1.0])  # CC-A's world, not its wider obs space
    np.testing.assert_array_equal(high, [1.0, 1.0])
    low, high = resolve_obs_bounds(env, ([-3, -2], [3, 2]), 2)
    np.testing.assert_array_equal(high, [3.0, 2.0])
    with pytest.raises(ValueError, match="obs_bounds"):
        resolve_obs_bounds(env, ([0.0, 0.0], [0.0, 1.0]), 2)


# -- the SARSA backup -----------------------------------------------------------------


class _AlternatingStarts(gym.Wrapper):
    """Reset at (+p0, 0), (−p0, 0), (+p0, 0), … (the Figure 1 sign rule, docs/domains.md §2.4)."""

    def __init__(self, env: gym.Env, p0: float) -> None:
        super().__init__(env)
        self.p0, self.count = p0, 0

    def reset(self, *, seed=None, options=None):
        sign = 1.0 if self.count % 2 == 0 else -1.0
        self.count += 1
        return self.env.reset(seed=seed, options={"state": (sign * self.p0, 0.0)})


def _hand_built(smoother: str, points: np.ndarray, values: np.ndarray, **params: Any):
    env = gym.make(CC_A)
    agent = InstanceSarsa(env, seed=0, smoother=smoother, **params)
    agent.memory.add_instances(points, values)
    return agent


def test_kr_backup_moves_each_neighbour_by_alpha_delta_g():
    # two instances 0.05 and 0.03 apart in unit-box units ((x + 1)/2 on CC-A's [-1, 1])
    points = np.array([[0.0, 0.0, 0.0], [0.1, 0.0, 0.0]])
    values = np.array([-1.0, -2.0])
    agent = _hand_built("kr", points, values, alpha=0.5, tau=0.1)
    s, a = np.array([0.04, 0.0]), np.array([0.0])
    d = np.array([0.02, 0.03])  # scaled distances of (s, a) to the two instances
    w = np.exp(-((d / 0.1) ** 2))
    g = w / w.sum()
    prediction = g @ values
    reward = -0.3
    result = agent.update(s, a, reward, np.array([0.05, 0.0]), True, None)
    delta = reward - prediction  # terminal: the target is the reward alone
    assert result.prediction == pytest.approx(prediction, rel=1e-12)
    assert result.td_error == pytest.approx(delta, rel=1e-12)
    np.testing.assert_allclose(agent.memory.values_[:2], values + 0.5 * delta * g, rtol=1e-12)
    # |δ| > ε, so the example joins the memory with the target as its value
    assert result.inserted and agent.memory.n_instances == 3
    assert agent.memory.values_[2] == pytest.approx(reward)


def test_lwr_backup_moves_the_prediction_by_alpha_delta_sum_g_squared():
    rng = np.random.default_rng(3)
    points = np.array([0.2, 0.1, -0.3]) + rng.uniform(-0.1, 0.1, size=(8, 3))
    values = rng.uniform(-3.0, -1.0, size=8)
    agent = _hand_built("lwr", points, values, alpha=0.8, epsilon=1e9, min_distance=3.0, ridge=0.5)
    s, a = np.array([0.2, 0.1]), np.array([-0.3])
    z = (np.concatenate([s, a]) + 1.0) / 2.0
    z_nb = (points + 1.0) / 2.0
    d2 = np.sum((z_nb - z) ** 2, axis=1)
    g = lwr_coefficients(z[None], z_nb[None], np.exp(-d2 / 0.01)[None], ridge=0.5, tau=0.1)[0]
    before = agent.memory.predict(s, a)[0]
    assert before == pytest.approx(g @ values, rel=1e-10)
    next_s, next_a = np.array([0.22, 0.08]), np.array([-0.25])
    q_next = agent.memory.predict(next_s, next_a)[0]
    result = agent.update(s, a, -0.1, next_s, False, next_a)
    delta = -0.1 + 0.99 * q_next - before
    assert result.td_error == pytest.approx(delta, rel=1e-10)
    assert not result.inserted  # ε is huge and a neighbour lies within min_distance·τ
    np.testing.assert_allclose(agent.memory.values_, values + 0.8 * delta * g, rtol=1e-10)
    after = agent.memory.predict(s, a)[0]
    assert after - before == pytest.approx(0.8 * delta * (g @ g), rel=1e-9)


def test_terminal_target_does_not_bootstrap():
    points = np.array([[0.5, 0.0, 0.5], [0.55, 0.05, 0.5]])
    agent = _hand_built("kr", points, np.array([-4.0, -6.0]))
    s_next, a_next = np.array([0.52, 0.02]), np.array([0.5])
    q_next = agent.memory.predict(s_next, a_next)[0]
    assert q_next < -3.0  # the bootstrap term is large, so the two targets differ
    s, a = np.array([0.5, 0.0]), np.array([0.5])

    def target(terminated: bool, next_action: np.ndarray | None) -> float:
        return agent.sarsa_target(Transition(s, a, -0.2, s_next, terminated), next_action)

    assert target(True, a_next) == -0.2
    assert target(False, None) == -0.2
    assert target(False, a_next) == pytest.approx(-0.2 + 0.99 * q_next)


# -- the agent loop -------------------------------------------------------------------


def test_trial_statistics_and_exploration_decay():
    env = gym.make(CC_A, max_episode_steps=10)
    agent = make_agent("kr-q", env, seed=1, exploration_decay=0.5)
    agent.learn(env, trials=3)
    np.testing.assert_allclose([r["exploration_sigma"] for r in agent.history_], [0.2, 0.1, 0.05])
    assert [r["updates"] for r in agent.history_] == [r["length"] for r in agent.history_]
    assert sum(r["inserts"] for r in agent.history_) == agent.history_[-1]["instances"]
    assert agent.history_[-1]["instances"] == agent.memory.n_instances > 0


def test_stochastic_predict_explores_deterministic_does_not():
    env = gym.make(CC_A, max_episode_steps=10)
    agent = make_agent("kr-q", env, seed=2).learn(env, trials=2)
    obs = np.array([0.3, 0.1])
    assert len({float(agent.predict(obs)[0]) for _ in range(3)}) == 1
    noisy = {float(agent.predict(obs, deterministic=False)[0]) for _ in range(10)}
    assert len(noisy) > 1 and all(-1.0 <= a <= 1.0 for a in noisy)


def _history_without_time(agent: Any) -> list[dict[str, Any]]:
    return [{k: v for k, v in r.items() if k != "wall_s"} for r in agent.history_]


@pytest.mark.parametrize("name", ["kr-q", "lwr-q"])
def test_same_seed_same_history(name):
    def run(seed: int) -> list[dict[str, Any]]:
        env = gym.make(CC_A, max_episode_steps=20)
        return _history_without_time(make_agent(name, env, seed=seed).learn(env, trials=3))

    assert run(5) == run(5)
    assert run(5) != run(6)



def _learned_on_alternating_starts(
    name: str, seed: int, trials: int
) -> tuple[InstanceSarsa, gym.Env]:
    env = _AlternatingStarts(gym.make(CC_A, max_episode_steps=20), 1.0)
    agent = make_agent(name, env, seed=seed).learn(env, trials=trials)
    assert isinstance(agent, InstanceSarsa)
    return agent, env


@pytest.mark.parametrize("name", ["kr-q", "lwr-q"])
def test_save_load_round_trip_gives_identical_predictions(tmp_path, name):
    # the start states (±1, 0), where many instances share one state, and others
    states = np.vstack([[1.0, 0.0], [-1.0, 0.0], np.random.default_rng(0).uniform(-1, 1, (4, 2))])
    for seed in (0, 1, 2):
        agent, _ = _learned_on_alternating_starts(name, seed, trials=30)
        loaded = InstanceSarsa.load(agent.save(tmp_path / f"agent{seed}.pkl"))
        np.testing.assert_array_equal(loaded.memory.values_, agent.memory.values_)
        assert loaded.history_ == agent.history_
        for obs in states:
            np.testing.assert_array_equal(
                loaded.predict(obs), agent.predict(obs), err_msg=f"seed {seed}, obs {obs}"
            )


@pytest.mark.parametrize("name", ["kr-q", "lwr-q"])
def test_runs_on_pendulum(name):
    env = gym.make("Pendulum-v1", max_episode_steps=100)
    agent = make_agent(name, env, seed=4)
    agent.learn(env, trials=3)
    assert sum(r["updates"] for r in agent.history_) == 300
    sizes = [r["instances"] for r in agent.history_]
    assert 0 < sizes[0] < sizes[-1] <= 300
    for obs in np.random.default_rng(1).uniform([-1, -1, -8], [1, 1, 8], size=(5, 3)):
        action = agent.predict(obs)
        assert action.shape == (1,) and -2.0 <= action[0] <= 2.0


def test_registered_names_fix_the_smoother():
    env = gym.make(CC_A)
    assert make_agent("kr-q", env, seed=0).memory.smoother == "kr"
    assert make_agent("lwr-q", env, seed=0).memory.smoother == "lwr"
    with pytest.raises(ValueError, match="smoother"):
        make_agent("kr-q", env, seed=0, smoother="lwr")
    with pytest.raises(ValueError, match="alpha"):
        make_agent("lwr-q", env, seed=0, alpah=0.5)


@pytest.mark.parametrize(
    ("params", "name"),
    [
        ({"smoother": "gp"}, "smoother"),
        ({"gamma": -0.1}, "gamma"),
        ({"tau": 0.0}, "tau"),
        ({"exploration_scale": -1.0}, "exploration_scale"),
        ({"obs_bounds": ([0.0, 0.0], [1.0])}, "obs_bounds"),
    ],
)
def test_bad_hyperparameters_raise_naming_them(params, name):
    with pytest.raises(ValueError, match=name):
        InstanceSarsa(gym.make(CC_A), seed=0, **params)


# -- learning (slow) --------------------------------------------------------------------


def _rollout(policy: Any, p0: float) -> float:
    """Undiscounted return of ``policy(obs)`` on CC-A from (p0, 0)."""
    env = gym.make(CC_A)
    obs, _ = env.reset(seed=0, options={"state": (p0, 0.0)})
    total = 0.0
    while True:
        obs, reward, terminated, truncated, _ = env.step(policy(obs))
        total += float(reward)
        if terminated or truncated:
            return total


@pytest.mark.slow
@pytest.mark.parametrize(("name", "seeds"), [("kr-q", (0, 1, 2)), ("lwr-q", (0, 1))])
def test_learns_cart_centering_from_plus_minus_one(name, seeds):
    r_zero = _rollout(lambda obs: np.zeros(1), 1.0)  # the cart stays at x = 1: 50 · 0.2 · 1²
    r_lqr = _rollout(LQRAgent(gym.make(CC_A)).predict, 1.0)  # ≈ −1.5177
    assert r_lqr > r_zero + 5.0
    returns = []
    for seed in seeds:
        env = _AlternatingStarts(gym.make(CC_A), 1.0)
        agent = make_agent(name, env, seed=seed).learn(env, trials=80)
        returns.extend(_rollout(agent.predict, p0) for p0 in (1.0, -1.0))
    # At least a quarter of the way from the zero action to the LQR (−7.9) from all but at
    # most one (seed, start): kr-q's greedy policy sometimes still leaves the world after 80
    # trials (measured over 16 seeds: 2 of 32 rollouts, median return about −2.5).
    bound = r_zero + 0.25 * (r_lqr - r_zero)
    assert sum(r <= bound for r in returns) <= 1, returns
    score = (np.median(returns) - r_zero) / (r_lqr - r_zero)
    assert score > 0.6, (returns, score)


@pytest.mark.parametrize("name", ["kr-q", "lwr-q"])
def test_the_fused_real_step_learns_what_act_then_observe_learns(name, monkeypatch):
    """The agents' real step is one ``InstanceQ.sarsa_step``; the separate calls it fuses
    (the greedy search with exploration, then Q̂(s′, a′) and the update) give the same run."""
    runs = []
    for fused in (True, False):
        env = gym.make("lazyrl/CartCentering-v0")
        agent = make_agent(name, env, seed=3)
        if not fused:
            monkeypatch.setattr(agent, "_step", super(InstanceSarsa, agent)._step)
        agent.learn(env, trials=3)
        runs.append((agent.memory.values_.copy(), [r["return"] for r in agent.history_],
                     agent.n_updates_, agent.n_inserts_))
    np.testing.assert_array_equal(runs[0][0], runs[1][0])
    assert runs[0][1:] == runs[1][1:]
