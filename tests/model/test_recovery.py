"""The shipped structures against the true dynamics (docs/domains.md §3.4, §6.6).

Coefficient recovery on the float64 pure transition functions (no process noise), and,
for the noisy, partly hidden driving domains, the online model's one-step error against
batch least squares on the same features and data.
"""

from __future__ import annotations

import numpy as np
import pytest

from lazyrl.agents.reference import LQRAgent, TimeGapAgent
from lazyrl.envs import cart_centering as cc
from lazyrl.envs import cart_pole as cp
from lazyrl.envs import structure_for
from lazyrl.envs.lane_following import LaneFollowingEnv
from lazyrl.envs.tailgating import TailgatingEnv
from lazyrl.model import DPN

N_TRAIN = 2000


def true_cart_pole_coefficients(env: cp.ContinuousCartPoleEnv) -> dict[str, np.ndarray]:
    """docs/domains.md §3.4's coefficients for this env's constants (bias first)."""
    tau, g, l, mp = env.tau, env.gravity, env.length, env.masspole
    m = env.masscart + env.masspole
    w = env.cost_weights
    return {
        "next_x": np.array([0, 1, tau]),
        "next_x_dot": np.array([0, 1, tau / m, tau * mp * l / m, -tau * mp * g / m,
                                tau * mp / m**2, tau * mp**2 * l / m**2]),
        "next_theta": np.array([0, 1, tau]),
        "next_theta_dot": np.array([0, 1, tau * g / l, -tau / (l * m), -tau * mp / m]),
        "reward": np.array([0, -env.failure_penalty, -w[0], -w[1], -w[2], -w[3],
                            -w[4] / env.force_max**2]),
    }


@pytest.mark.parametrize("env_cls", [cc.CartCenteringSmallEnv, cc.CartCenteringEnv])
def test_cart_centering_coefficients_are_recovered(env_cls):
    env = env_cls()
    rng = np.random.default_rng(0)
    # states over the world and a little beyond, so that exits occur
    state = rng.uniform(-1.5, 1.5, (N_TRAIN, 2)) * env.bounds
    action = rng.uniform(-env.a_max, env.a_max, (N_TRAIN, 1))
    nxt = cc.transition(state, action, env.dt)
    reward = cc.reward(state, action, nxt, env.bounds, env.dt, env.exit_penalty)
    term = cc.terminal(nxt, env.bounds)
    assert 0.05 < term.mean() < 0.95
    model = DPN(structure_for(env))
    model.partial_fit(state, action, reward, nxt, term)
    dt = env.dt
    np.testing.assert_allclose(model.coef_["next_x"], [0, 1, dt, dt**2 / 2], atol=1e-6)
    np.testing.assert_allclose(model.coef_["next_v"], [0, 1, dt], atol=1e-6)
    np.testing.assert_allclose(model.coef_["reward"], [0, -env.exit_penalty, -dt, -dt], atol=1e-6)
    # terminated = 1 − inWorld': the logistic on squares draws an ellipse inside the box's
    # corners; away from them it classifies every outcome
    p = model.mean_next(state, action).p_terminated
    rel = np.abs(nxt) / env.bounds
    far_in, far_out = np.all(rel < 0.6, axis=1), np.any(rel > 1.3, axis=1)
    assert far_in.sum() > 100 and far_out.sum() > 100
    assert np.all(p[far_in] < 0.5) and np.all(p[far_out] > 0.5)


def test_cart_pole_coefficients_are_recovered_over_a_wide_angle_range():
    env = cp.ContinuousCartPoleEnv()
    rng = np.random.default_rng(0)
    high = np.array([2.4, 3.0, 1.0, 3.5])  # θ within ±1 rad: inside ±12° features collinear
    state = rng.uniform(-high, high, (N_TRAIN, 4))
    force = rng.uniform(-env.force_max, env.force_max, (N_TRAIN, 1))
    nxt = cp.transition(state, force, **env.physics())
    reward = cp.reward(state, force, nxt, weights=env.cost_weights, force_max=env.force_max,
                       penalty=env.failure_penalty)
    model = DPN(structure_for(env))
    for k in range(N_TRAIN):  # online, one transition at a time
        model.partial_fit(state[k], force[k], reward[k], nxt[k], cp.terminal(nxt[k]))
    for name, theta in true_cart_pole_coefficients(env).items():
        np.testing.assert_allclose(model.coef_[name], theta, atol=1e-6, err_msg=name)


def test_cart_pole_structure_uses_the_env_masses():
    env = cp.ContinuousCartPoleEnv(masspole=0.3, masscart=2.0, length=0.7, tau=0.01)
    rng = np.random.default_rng(1)
    state = rng.uniform(-1, 1, (500, 4))
    force = rng.uniform(-10, 10, (500, 1))
    nxt = cp.transition(state, force, **env.physics())
    reward = cp.reward(state, force, nxt, weights=env.cost_weights, force_max=env.force_max,
                       penalty=env.failure_penalty)
    model = DPN(structure_for(env))
    model.partial_fit(state, force, reward, nxt, cp.terminal(nxt))
    for name in ("next_x_dot", "next_theta_dot"):
        np.testing.assert_allclose(model.coef_[name], true_cart_pole_coefficients(env)[name],
                                   atol=1e-6)
    wrong = DPN(structure_for("lazyrl/CartPole-v0"))  # default masses: 1/d is off
    wrong.partial_fit(state, force, reward, nxt, cp.terminal(nxt))
    for m, bound in ((model, lambda e: e < 1e-8), (wrong, lambda e: e > 1e-5)):
        err = m.mean_next(state, force).next_obs[:, 3] - nxt[:, 3]
        assert bound(np.sqrt(np.mean(err**2)))


def _rollouts(env, policy, noise_sd, n, rng):
    obs, act, rew, nxt, term = [], [], [], [], []
    o, _ = env.reset(seed=int(rng.integers(1 << 31)))
    while len(obs) < n:
        a = np.clip(policy(o) + rng.normal(0, noise_sd, 1), env.action_space.low,
                    env.action_space.high)
        o2, r, terminated, _, _ = env.step(a)
        obs.append(o), act.append(a), rew.append(r), nxt.append(o2), term.append(terminated)
        o = o2
        if terminated or len(obs) % 500 == 0:
            o, _ = env.reset(seed=int(rng.integers(1 << 31)))
    return tuple(np.asarray(x, dtype=np.float64) for x in (obs, act, rew, nxt, term))


def _rmse_ratios(model, train, test) -> dict[str, float]:
    """Held-out one-step RMSE of the online model over that of lstsq, per Gaussian node.

    The lstsq error gets an absolute slack of 10⁻⁹ of the target's spread: for a node that
    the features make exact (up to float32 observations), both errors are rounding noise.
    """
    st = model.structure
    ratios = {}
    for data in (train,):
        model.partial_fit(*data)
    for name in st.order:
        if st.node(name).kind != "gaussian":
            continue

        def phi(d, name=name):
            obs, act, rew, nxt, term = d
            observed = dict(zip(st.next_state_nodes, nxt.T, strict=True))
            observed.update(reward=rew, terminated=term)
            return model.features(name, obs, act, parents_values=observed)

        def target(d, name=name):
            _, _, rew, nxt, _ = d
            return rew if name == "reward" else nxt[:, st.next_state_nodes.index(name)]

        theta_ls = np.linalg.lstsq(phi(train), target(train), rcond=None)[0]
        err_online = np.sqrt(np.mean((phi(test) @ model.coef_[name] - target(test)) ** 2))
        err_ls = np.sqrt(np.mean((phi(test) @ theta_ls - target(test)) ** 2))
        err_ls += 1e-9 * np.std(target(test))
        ratios[name] = err_online / err_ls
    return ratios


def test_lane_following_online_model_matches_least_squares():
    env = LaneFollowingEnv()
    lqr = LQRAgent(env)
    rng = np.random.default_rng(0)
    train = _rollouts(env, lqr.predict, 0.01, N_TRAIN, rng)
    test = _rollouts(env, lqr.predict, 0.01, 1000, rng)
    ratios = _rmse_ratios(DPN(structure_for(env)), train, test)
    assert set(ratios) == {"next_e_y", "next_e_psi", "next_kappa", "next_kappa_ahead", "reward"}
    assert all(r <= 1.01 for r in ratios.values()), ratios


def test_tailgating_online_model_matches_least_squares():
    env = TailgatingEnv()
    acc = TimeGapAgent(env)
    rng = np.random.default_rng(0)
    train = _rollouts(env, acc.predict, 1.0, N_TRAIN, rng)
    test = _rollouts(env, acc.predict, 1.0, 1000, rng)
    ratios = _rmse_ratios(DPN(structure_for(env)), train, test)
    assert set(ratios) == {"next_g", "next_v", "next_dv", "reward"}
    assert all(r <= 1.01 for r in ratios.values()), ratios
