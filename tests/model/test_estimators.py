"""Node estimators: QR ridge least squares and online Laplace logistic regression."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import minimize

from lazyrl.model.estimators import (
    GaussianBank,
    LogisticNode,
    bernoulli_log_pmf,
    gaussian_log_density,
    laplace_logit_mode,
)


def _rows(bank: GaussianBank, blocks: list[tuple[np.ndarray, np.ndarray]]) -> np.ndarray:
    n = blocks[0][0].shape[0]
    rows = bank.rows_buffer(n)
    for i, (phi, y) in enumerate(blocks):
        rows[i, :, : phi.shape[1]] = phi
        rows[i, :, -1] = y
    return rows


def test_bank_equals_scaled_ridge_normal_equations_batched_and_sequential():
    rng = np.random.default_rng(0)
    n, ridge = 300, 1e-3
    blocks = []
    for p in (2, 5, 3):
        phi = np.column_stack([np.ones(n), rng.normal(size=(n, p - 1))])
        blocks.append((phi, phi @ rng.normal(size=p) + 0.1 * rng.normal(size=n)))
    batch = GaussianBank([2, 5, 3], ridge)
    delta = batch.update(_rows(batch, blocks))
    seq = GaussianBank([2, 5, 3], ridge)
    total = np.zeros_like(delta)
    for k in range(n):
        total += seq.update(_rows(seq, [(phi[k:k + 1], y[k:k + 1]) for phi, y in blocks]))
    for i, (phi, y) in enumerate(blocks):
        p = phi.shape[1]
        # A = λ·diag(mean φ²) + ΦᵀΦ: the ridge relative to each feature's scale
        a = ridge * np.diag(np.mean(phi**2, axis=0)) + phi.T @ phi
        theta = np.linalg.solve(a, phi.T @ y)
        np.testing.assert_allclose(batch.coef_[i, :p], theta, rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(seq.coef_[i, :p], theta, rtol=1e-9, atol=1e-12)
        assert np.all(batch.coef_[i, p:] == 0.0)  # padding stays decoupled
        rss = np.sum((phi @ theta - y) ** 2)
        assert batch.rss_[i] == pytest.approx(rss, rel=1e-9)
    np.testing.assert_allclose(delta, batch.coef_)  # from the zero prior
    np.testing.assert_allclose(total, seq.coef_, atol=1e-12)


def test_bank_ridge_is_unit_free():
    # rescaling a feature by 10⁻⁴ rescales its coefficient by 10⁴ and changes nothing else
    rng = np.random.default_rng(5)
    phi = np.column_stack([np.ones(200), rng.normal(size=200), rng.normal(size=200)])
    y = phi @ [0.3, -1.0, 2.0] + 0.01 * rng.normal(size=200)
    small = phi * [1.0, 1.0, 1e-4]
    a, b = GaussianBank([3], 1e-2), GaussianBank([3], 1e-2)
    a.update(_rows(a, [(phi, y)]))
    b.update(_rows(b, [(small, y)]))
    np.testing.assert_allclose(b.coef_[0], a.coef_[0] * [1.0, 1.0, 1e4], rtol=1e-9)


def test_bank_rss_has_no_cancellation_on_exact_data():
    # y exactly linear with a large offset: Σy² − θᵀb would lose everything to rounding
    rng = np.random.default_rng(1)
    x = rng.uniform(-1, 1, 500)
    phi = np.column_stack([np.ones(500), x])
    bank = GaussianBank([2], 1e-12)
    bank.update(_rows(bank, [(phi, 1e4 + 3.0 * x)]))
    assert bank.rss_[0] < 1e-12


@settings(max_examples=200, deadline=None)
@given(
    z0=st.floats(-200, 200),
    s=st.floats(1e-8, 1e9),
    y=st.sampled_from([0.0, 1.0]),
)
def test_laplace_mode_solves_its_equation(z0, s, y):
    z = laplace_logit_mode(z0, s, y)
    sig = 1.0 / (1.0 + np.exp(-z))
    slope = 1.0 + s * sig * (1.0 - sig)  # g'(z): the residual's error is z's error × slope
    assert abs(z - z0 + s * (sig - y)) <= 1e-9 * (1.0 + abs(z)) * slope + 1e-15 * s
    assert (z >= z0) if y == 1.0 else (z <= z0)


def test_logistic_single_update_is_the_exact_posterior_mode():
    rng = np.random.default_rng(2)
    node = LogisticNode(3, l2=0.5)
    node.update(rng.normal(size=(20, 3)), (rng.random(20) < 0.4).astype(float))
    m0, h0 = node.coef_.copy(), node.precision_.copy()
    phi, y = rng.normal(size=3), 1.0

    def objective(w):
        z = phi @ w
        return 0.5 * (w - m0) @ h0 @ (w - m0) + np.logaddexp(0, z) - y * z

    best = minimize(objective, m0, method="BFGS", options={"gtol": 1e-12}).x
    node.update(phi[None, :], np.array([y]))
    np.testing.assert_allclose(node.coef_, best, atol=1e-6)


def test_logistic_batch_equals_sequential():
    rng = np.random.default_rng(3)
    phi = rng.normal(size=(50, 2))
    y = (phi[:, 0] > 0).astype(float)
    a, b = LogisticNode(2, 1e-3), LogisticNode(2, 1e-3)
    a.update(phi, y)
    for k in range(50):
        b.update(phi[k:k + 1], y[k:k + 1])
    np.testing.assert_array_equal(a.coef_, b.coef_)
    np.testing.assert_array_equal(a.precision_, b.precision_)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_logistic_separates_a_box_failure_region_from_squared_features(seed):
    # docs/domains.md §1.8: failure when |x| > 2 (the "box" along x), learned on {1, x²}, x mostly
    # inside as in an RL run; online, one transition at a time.
    rng = np.random.default_rng(seed)
    x = rng.normal(0.0, 1.0, 3000)
    y = (np.abs(x) > 2.0).astype(float)
    node = LogisticNode(2, 1e-6)
    for k in range(x.size):
        node.update(np.array([[1.0, x[k] ** 2]]), y[k:k + 1])
    grid = np.linspace(-3.0, 3.0, 601)
    p = 1.0 / (1.0 + np.exp(-(node.coef_[0] + node.coef_[1] * grid**2)))
    inside, outside = np.abs(grid) < 1.8, np.abs(grid) > 2.2
    assert np.all(p[inside] < 0.05) and np.all(p[outside] > 0.95)
    boundary = np.sqrt(-node.coef_[0] / node.coef_[1])
    assert abs(boundary - 2.0) < 0.05


def test_logistic_on_a_two_dimensional_box_matches_the_batch_map():
    # a 2-D box on {1, x², v²}: the ellipse the logistic can draw; online ≈ batch MAP
    rng = np.random.default_rng(4)
    pts = rng.uniform(-2.5, 2.5, (2000, 2))
    y = np.any(np.abs(pts) > 2.0, axis=1).astype(float)
    phi = np.column_stack([np.ones(2000), pts**2])
    node = LogisticNode(3, 1e-6)
    node.update(phi, y)

    def nll(w):
        z = phi @ w
        return np.sum(np.logaddexp(0, z) - y * z) + 0.5e-6 * w @ w

    batch = minimize(nll, np.zeros(3), method="BFGS").x
    test = rng.uniform(-2.5, 2.5, (20000, 2))
    truth = np.any(np.abs(test) > 2.0, axis=1)
    tphi = np.column_stack([np.ones(20000), test**2])
    acc_online = np.mean((tphi @ node.coef_ > 0) == truth)
    acc_batch = np.mean((tphi @ batch > 0) == truth)
    assert acc_online >= acc_batch - 0.01
    assert acc_online > 0.85  # an ellipse cannot reach the corners of the box
    far_in, far_out = np.all(np.abs(test) < 1.2, axis=1), np.any(np.abs(test) > 2.4, axis=1)
    assert np.all(tphi[far_in] @ node.coef_ < 0) and np.all(tphi[far_out] @ node.coef_ > 0)


def test_log_densities_match_closed_forms():
    from scipy import stats

    y, mu, var = np.array([0.3, -1.0]), np.array([0.0, 0.5]), 0.7
    np.testing.assert_allclose(gaussian_log_density(y, mu, var),
                               stats.norm.logpdf(y, mu, np.sqrt(var)))
    z = np.array([-800.0, -2.0, 0.0, 3.0, 800.0])
    for label in (0.0, 1.0):
        got = bernoulli_log_pmf(np.full(5, label), z)
        assert np.all(np.isfinite(got))
        p = 1 / (1 + np.exp(-z[1:4]))
        np.testing.assert_allclose(got[1:4], stats.bernoulli.logpmf(label, p))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_the_compiled_factor_kernels_equal_the_numpy_oracles(seed):
    """Givens updates and the compiled ridge solve against numpy's QR and solve: the same
    Gram matrix RᵀR, θ and residual sum of squares up to rounding, across many updates and
    features of very different scales."""
    from lazyrl.model.estimators import (
        qr_update,
        qr_update_compiled,
        solve_factor,
        solve_factor_compiled,
    )

    rng = np.random.default_rng(seed)
    k, q = 3, 6
    scales = np.array([1.0, 1e-3, 10.0, 1.0, 1e3, 1.0])
    r_np = r_nb = np.zeros((k, q, q))
    n = 0
    for m in (1, 1, 3, 1, 7, 1, 1, 20):
        rows = rng.normal(size=(k, m, q)) * scales
        rows[..., 0] = 1.0
        r_np, r_nb = qr_update(r_np, rows), qr_update_compiled(r_nb, rows)
        n += m
        gram_np = np.einsum("kij,kil->kjl", r_np, r_np)
        gram_nb = np.einsum("kij,kil->kjl", r_nb, r_nb)
        np.testing.assert_allclose(gram_nb, gram_np, rtol=1e-10, atol=1e-10 * np.abs(gram_np).max())
        assert np.allclose(np.tril(r_nb, -1), 0.0)
        for ridge in (1e-6, 0.1):
            th_np, rss_np = solve_factor(r_np, ridge, n)
            th_nb, rss_nb = solve_factor_compiled(r_nb, ridge, n)
            np.testing.assert_allclose(th_nb, th_np, rtol=1e-8, atol=1e-9)
            np.testing.assert_allclose(rss_nb, rss_np, rtol=1e-8, atol=1e-9 * (1 + rss_np.max()))
