"""Tests of the priority terms (paper §4; docs/design.md §6.1–§6.4)."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from types import SimpleNamespace

import numpy as np
import pytest

from lazyrl.memory import InstanceQ
from lazyrl.model import MeanNext
from lazyrl.planning.backup import pick_actions
from lazyrl.planning.priority import (
    PriorityTerms,
    candidate_priorities,
    local_slope,
    pathwise_model_term,
    q_change_term,
    score_model_term,
    smoothed_values,
    sparse_lookup,
    termination_term,
)


def _memory(n: int = 400, seed: int = 0, kernel: str = "gaussian", **kw: object) -> InstanceQ:
    rng = np.random.default_rng(seed)
    mem = InstanceQ([-2.0, -2.0], [2.0, 2.0], [-1.0], [1.0], kernel=kernel, **kw)  # type: ignore[arg-type]
    psi = np.column_stack([rng.uniform(-2, 2, (n, 2)), rng.uniform(-1, 1, n)])
    mem.add_instances(psi, -(psi[:, 0] ** 2) - 0.5 * psi[:, 1] ** 2 + 0.1 * rng.standard_normal(n))
    return mem


class LinearModel:
    """A known linear-Gaussian model with a logistic termination: ``s' = A s + B a + c``,
    ``r = w·s² + u a²``, ``p = sigmoid(h·s'² − 4)``; parameters as one flat dict (the DPN's
    ``mean_change`` contract: the outcome now minus the outcome with ``θ − Δθ``)."""

    structure = SimpleNamespace(next_state_nodes=("next_x", "next_v"))

    def __init__(self) -> None:
        self.theta = {"A": np.array([[1.0, 0.5], [0.0, 1.0]]), "B": np.array([0.125, 0.5]),
                      "c": np.zeros(2), "w": np.array([-0.5, 0.0]), "u": np.array([-0.5]),
                      "h": np.array([0.8, 0.4])}
        self.noise_var_ = {"next_x": 0.01, "next_v": 0.02}

    @staticmethod
    def _mean(th: dict[str, np.ndarray], s: np.ndarray, a: np.ndarray) -> MeanNext:
        nxt = s @ th["A"].T + a * th["B"] + th["c"]
        r = (s**2) @ th["w"] + (a**2) @ th["u"]
        p = 1.0 / (1.0 + np.exp(-((nxt**2) @ th["h"] - 4.0)))
        return MeanNext(nxt, r, p)

    def mean_next(self, obs: np.ndarray, action: np.ndarray) -> MeanNext:
        return self._mean(self.theta, np.atleast_2d(obs), np.atleast_2d(action))

    def mean_change(self, delta: dict[str, np.ndarray], obs: np.ndarray,
                    action: np.ndarray) -> MeanNext:
        old = {k: v - delta.get(k, 0.0) for k, v in self.theta.items()}
        now, before = self.mean_next(obs, action), self._mean(old, np.atleast_2d(obs),
                                                               np.atleast_2d(action))
        return MeanNext(*(x - y for x, y in zip(now, before, strict=True)))


def _candidates(m: int = 30, seed: int = 1) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    return rng.uniform(-1.2, 1.2, (m, 2)), rng.uniform(-1, 1, (m, 1))


# -- small pieces -------------------------------------------------------------------------

def test_sparse_lookup_matches_a_dense_table() -> None:
    rng = np.random.default_rng(0)
    ids = rng.integers(-1, 50, (7, 5))
    changed = np.array([3, 9, 3, 41, 0])
    vals = np.array([1.0, 2.0, 0.5, -1.0, 4.0])
    table = np.zeros(51)
    np.add.at(table, changed, vals)
    expect = np.where(ids >= 0, table[ids], 0.0)
    np.testing.assert_allclose(sparse_lookup(ids, changed, vals), expect)
    assert np.all(sparse_lookup(ids, [], []) == 0)


def fd_gradient(fn: Callable[[np.ndarray], np.ndarray], x: np.ndarray,
                h: Sequence[float]) -> np.ndarray:
    """Central differences, exact for a quadratic ``fn``."""
    out = np.empty_like(x)
    for j, hj in enumerate(h):
        e = np.zeros(x.shape[1])
        e[j] = hj
        out[:, j] = (fn(x + e) - fn(x - e)) / (2 * hj)
    return out


def test_local_slope_recovers_a_linear_function_and_is_batched() -> None:
    rng = np.random.default_rng(0)
    m, k, d = 6, 12, 3
    q = rng.random((m, d))
    pts = q[:, None, :] + 0.1 * rng.standard_normal((m, k, d))
    c = np.array([2.0, -1.0, 0.5])
    vals = 3.0 + (pts - 0.2) @ c
    valid = np.ones((m, k), dtype=bool)
    valid[0, 5:] = False  # a row with fewer neighbours still has d + 1 of them
    slope = local_slope(q, pts, vals, valid, "gaussian", 0.1, ridge=0.0)
    np.testing.assert_allclose(slope, np.broadcast_to(c, (m, d)), rtol=1e-8)
    one = local_slope(q[2:3], pts[2:3], vals[2:3], valid[2:3], "gaussian", 0.1, ridge=0.0)
    np.testing.assert_allclose(one, slope[2:3])
    few = valid.copy()
    few[1, d:] = False  # only d neighbours: no slope
    assert np.all(local_slope(q, pts, vals, few, "gaussian", 0.1)[1] == 0)


def test_local_slope_approximates_the_gradient_of_a_smooth_function() -> None:
    mem = _memory(n=4000, tau=0.08, k=60)  # dense: values −x² − v²/2 plus noise
    obs, act = _candidates(15)
    ids, _ = mem.smooth(obs, act)
    z = mem.scaler.transform(np.column_stack([obs, act]))
    slope = local_slope(z, mem.points_[ids], mem.values_[ids], ids >= 0, "gaussian", mem.tau)
    grad = slope[:, :2] * mem.scaler.scale[:2]  # to original units
    true = np.column_stack([-2 * obs[:, 0], -obs[:, 1]])
    np.testing.assert_allclose(grad, true, atol=0.35)
    assert np.corrcoef(grad.ravel(), true.ravel())[0, 1] > 0.95


def test_terms_sum_and_abs() -> None:
    t = PriorityTerms(np.array([1.0, -2.0]), np.array([0.5, 0.5]), np.array([0.0, -1.0]),
                      np.array([0.25, 0.0]))
    np.testing.assert_allclose(t.total, [1.75, -2.5])
    np.testing.assert_allclose(t.priority, [1.75, 2.5])
    np.testing.assert_allclose(termination_term([10.0], [0.1], 0.9), [-0.9])
    np.testing.assert_allclose(pathwise_model_term([[1.0, 2.0]], [[0.5, -1.0]], 0.5), [-0.75])


# -- the Q-change term is the change of the target -----------------------------------------

def test_q_change_term_equals_the_change_of_the_backup_target() -> None:
    """γ(1−p)Σ g ΔQ equals the finite-difference change of y = r̂ + γ(1−p)Q̂(ŝ′, â) when the
    ΔQ are applied to the stored values (â held fixed, as in the term's definition)."""
    mem, model = _memory(), LinearModel()
    obs, act = _candidates()
    out = model.mean_next(obs, act)
    a_hat = pick_actions(mem, out.next_obs, "cheap")
    ids, g = mem.smooth(out.next_obs, a_hat)
    rng = np.random.default_rng(5)
    changed = rng.choice(mem.n_instances, 120, replace=False)
    dq = rng.normal(0, 1, changed.size)
    term = q_change_term(g, ids, changed, dq, 0.95 * (1 - out.p_terminated))

    def target() -> np.ndarray:
        return out.reward + 0.95 * (1 - out.p_terminated) * mem.predict(out.next_obs, a_hat)

    y0 = target()
    eps = 1e-3
    mem.values_[changed] += eps * dq
    fd = (target() - y0) / eps
    assert np.count_nonzero(term) > 5  # the test has teeth: many candidates see a change
    np.testing.assert_allclose(term, fd, rtol=1e-6, atol=1e-9)


# -- the two forms of the model term ---------------------------------------------------------

def _gaussian_case(m: int = 4, seed: int = 0) -> tuple[np.ndarray, ...]:
    rng = np.random.default_rng(seed)
    mu = rng.uniform(-1, 1, (m, 2))
    var = np.array([0.04, 0.09])
    dmu = rng.normal(0, 0.1, (m, 2))
    eps = rng.standard_normal((m, 20000, 2))
    return mu, var, dmu, mu[:, None, :] + np.sqrt(var) * eps


def test_score_term_matches_the_reparameterised_expectation_for_nonlinear_v() -> None:
    """Stein: the sampled score-function term estimates γ E[∇V̂(s′)]·Δμ (here analytic)."""
    mu, var, dmu, x = _gaussian_case()
    a, b = 2.0, 0.7

    def v(s: np.ndarray) -> np.ndarray:
        return np.sin(a * s[..., 0]) + np.exp(b * s[..., 1])

    # E[∇V] for s ~ N(μ, σ²): (a cos(aμ0) e^{-a²σ0²/2}, b e^{bμ1 + b²σ1²/2})
    e_grad = np.column_stack([a * np.cos(a * mu[:, 0]) * np.exp(-a * a * var[0] / 2),
                              b * np.exp(b * mu[:, 1] + b * b * var[1] / 2)])
    gamma = 0.9
    expect = gamma * (e_grad * dmu).sum(axis=1)
    est, se = score_model_term(v(x), x, mu, var, dmu, gamma, baseline=v(mu))
    assert np.all(se > 0)
    assert np.all(np.abs(est - expect) <= 3 * se), (est, expect, se)
    # the pathwise form at the mean differs here (∇V̂ is not affine): the test can fail
    pathwise = pathwise_model_term(np.column_stack([a * np.cos(a * mu[:, 0]),
                                                    b * np.exp(b * mu[:, 1])]), dmu, gamma)
    assert np.max(np.abs(pathwise - expect)) > 3 * np.max(se)


def test_score_term_matches_the_pathwise_term_for_quadratic_v() -> None:
    mu, var, dmu, x = _gaussian_case(seed=3)
    q = np.array([[1.5, -0.4], [-0.4, 0.8]])
    lin = np.array([0.3, -1.0])

    def v(s: np.ndarray) -> np.ndarray:
        return np.einsum("...i,ij,...j->...", s, q, s) + s @ lin

    grad = fd_gradient(lambda s: v(s), mu, [0.1, 0.1])  # exact for a quadratic
    pathwise = pathwise_model_term(grad, dmu, 0.95)
    est, se = score_model_term(v(x), x, mu, var, dmu, 0.95, baseline=v(mu))
    assert np.all(np.abs(est - pathwise) <= 3 * se)
    est_nb, se_nb = score_model_term(v(x), x, mu, var, dmu, 0.95)  # no baseline: same mean
    assert np.all(np.abs(est_nb - pathwise) <= 3 * se_nb)
    assert np.all(se < se_nb)  # ... with a larger variance


# -- the glue: all terms against a finite difference of the target -------------------------

def _target(mem: InstanceQ, model: LinearModel, obs: np.ndarray, act: np.ndarray,
            a_hat: np.ndarray, gamma: float) -> np.ndarray:
    out = model.mean_next(obs, act)
    return out.reward + gamma * (1 - out.p_terminated) * mem.predict(out.next_obs, a_hat)


def test_candidate_priorities_reward_q_and_termination_terms_are_the_change_of_the_target(
) -> None:
    """With the state nodes unchanged, reward + Q-change + termination = d y / d ε when the
    reward and termination parameters move by ε·Δθ and the values by ε·ΔQ (â held fixed)."""
    mem, model = _memory(n=1500, tau=0.2), LinearModel()
    obs, act = _candidates(25)
    gamma = 0.95
    rng = np.random.default_rng(2)
    dtheta = {"w": rng.normal(0, 0.05, 2), "u": rng.normal(0, 0.05, 1),
              "h": rng.normal(0, 0.5, 2)}
    changed = rng.choice(mem.n_instances, 200, replace=False)
    dq = rng.normal(0, 1, changed.size)
    eps = 1e-5
    scaled = {k: eps * v for k, v in dtheta.items()}
    terms = candidate_priorities(mem, model, obs, act, gamma=gamma, changed_ids=changed,
                                 delta_q=eps * dq, delta_theta=scaled)
    a_hat = pick_actions(mem, model.mean_next(obs, act).next_obs, "cheap")
    y_now = _target(mem, model, obs, act, a_hat, gamma)
    model.theta = {k: v - scaled.get(k, 0.0) for k, v in model.theta.items()}
    mem.values_[changed] -= eps * dq
    y_before = _target(mem, model, obs, act, a_hat, gamma)
    assert np.all(terms.model_state == 0)
    assert np.count_nonzero(terms.termination) > 10 and np.count_nonzero(terms.q_change) > 5
    np.testing.assert_allclose(terms.total, y_now - y_before, rtol=1e-4, atol=1e-12)


def test_candidate_priorities_pathwise_state_term_uses_the_local_slope() -> None:
    """Values linear in the scaled state, ``Q = c·z_s``: ∇V̂ is c in scaled units, so the
    state term is γ (1 − p) Σ_i c_i Δμ_i / range_i."""
    rng = np.random.default_rng(4)
    mem = InstanceQ([-2.0, -2.0], [2.0, 2.0], [-1.0], [1.0], tau=0.15, k=40, ridge=0.0)
    psi = np.column_stack([rng.uniform(-2, 2, (3000, 2)), rng.uniform(-1, 1, 3000)])
    c = np.array([3.0, -2.0])
    mem.add_instances(psi, mem.scaler.transform(psi)[:, :2] @ c)
    model = LinearModel()
    obs, act = _candidates(12)
    dtheta = {"c": np.array([0.02, -0.01])}
    t = candidate_priorities(mem, model, obs, act, gamma=0.9, changed_ids=[], delta_q=[],
                             delta_theta=dtheta)
    p = model.mean_next(obs, act).p_terminated
    expect = 0.9 * (1 - p) * ((c / 4.0) @ dtheta["c"])
    np.testing.assert_allclose(t.model_state, expect, rtol=1e-6)


def test_candidate_priorities_score_form_agrees_with_pathwise_on_a_smooth_memory() -> None:
    mem = _memory(n=4000, tau=0.08, k=60)
    model = LinearModel()
    obs, act = _candidates(10)
    dtheta = {"c": np.array([0.05, -0.03])}
    kw = {"gamma": 0.9, "changed_ids": [], "delta_q": [], "delta_theta": dtheta}
    path = candidate_priorities(mem, model, obs, act, **kw)  # type: ignore[arg-type]
    score = candidate_priorities(mem, model, obs, act, model_term="score",
                                 rng=np.random.default_rng(0), n_samples=4000,
                                 **kw)  # type: ignore[arg-type]
    np.testing.assert_allclose(score.reward, path.reward)
    np.testing.assert_allclose(score.termination, path.termination)
    assert np.corrcoef(score.model_state, path.model_state)[0, 1] > 0.8
    np.testing.assert_allclose(score.model_state, path.model_state,
                               atol=0.3 * np.max(np.abs(path.model_state)))


def test_no_model_change_gives_only_the_q_term() -> None:
    mem, model = _memory(), LinearModel()
    obs, act = _candidates(8)
    t = candidate_priorities(mem, model, obs, act, gamma=0.9, changed_ids=[0, 1],
                             delta_q=[1.0, 1.0], delta_theta={"A": np.zeros((2, 2))})
    assert np.all(t.reward == 0) and np.all(t.model_state == 0) and np.all(t.termination == 0)
    out = model.mean_next(obs, act)
    ids, g = mem.smooth(out.next_obs, pick_actions(mem, out.next_obs, "cheap"))
    np.testing.assert_allclose(smoothed_values(mem, ids, g),
                               mem.predict(out.next_obs, pick_actions(mem, out.next_obs,
                                                                      "cheap")))


def test_bad_options_raise() -> None:
    mem, model = _memory(n=50), LinearModel()
    obs, act = _candidates(3)
    with pytest.raises(ValueError, match="model_term"):
        candidate_priorities(mem, model, obs, act, gamma=0.9, changed_ids=[], delta_q=[],
                             delta_theta={"c": np.ones(2)}, model_term="exact")
    with pytest.raises(ValueError, match="next_action"):
        candidate_priorities(mem, model, obs, act, gamma=0.9, changed_ids=[], delta_q=[],
                             next_action="best")
    with pytest.raises(ValueError, match="rng"):
        candidate_priorities(mem, model, obs, act, gamma=0.9, changed_ids=[], delta_q=[],
                             delta_theta={"c": np.ones(2)}, model_term="score")
    with pytest.raises(ValueError, match="match"):
        sparse_lookup([[0]], [1, 2], [1.0])
