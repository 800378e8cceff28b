"""Kernels, smoothers and scaling: properties and oracles (docs/design.md §8.6)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from lazyrl.memory import kernels
from lazyrl.memory.scaling import (
    RunningBoxEstimate,
    UnitBoxScaler,
    action_bounds_for,
    scale_bounds_for,
)
from lazyrl.memory.smoothers import (
    blend_prior,
    dense_select,
    kr_coefficients,
    lwr_coefficients,
    predict_linear,
    smoother_coefficients,
)


def test_kernels_match_their_formulas_and_squared_forms():
    d = np.linspace(0.0, 0.5, 11)
    tau = 0.1
    np.testing.assert_allclose(kernels.gaussian(d, tau), np.exp(-((d / tau) ** 2)))
    np.testing.assert_allclose(kernels.exponential(d, tau), np.exp(-d / tau))
    ep = kernels.epanechnikov(d, tau)
    np.testing.assert_allclose(ep[d < tau], 0.75 * (1 - (d[d < tau] / tau) ** 2))
    assert np.all(ep[d >= tau] == 0)
    for name in kernels.KERNELS:
        np.testing.assert_allclose(
            kernels.get_kernel(name, squared=True)(d**2, tau), kernels.get_kernel(name)(d, tau),
            rtol=1e-12, atol=1e-15,
        )
        assert kernels.get_kernel(name, squared=True)(np.array([np.inf]), tau)[0] == 0
    with pytest.raises(ValueError, match="kernel must be one of"):
        kernels.get_kernel("cosine")
    with pytest.raises(ValueError, match="tau"):
        kernels.gaussian(d, 0.0)


weights = arrays(np.float64, (4, 6), elements=st.floats(0.0, 10.0))


@given(w=weights)
def test_kr_coefficients_are_a_convex_combination(w):
    g = kr_coefficients(w)
    assert np.all(g >= 0)
    sums = g.sum(axis=1)
    has = w.sum(axis=1) > 0
    np.testing.assert_allclose(sums[has], 1.0, rtol=1e-12)
    assert np.all(sums[~has] == 0)
    # so the prior enters exactly where no weight is positive
    q = np.arange(6.0)
    pred = predict_linear(g, np.broadcast_to(q, g.shape), q0=-7.0)
    assert np.all(pred[~has] == -7.0)
    assert np.all((pred[has] >= -1e-9) & (pred[has] <= 5 + 1e-9))


@settings(max_examples=60, deadline=None)
@given(
    seed=st.integers(0, 10_000),
    dim=st.integers(1, 4),
    k=st.integers(6, 15),
)
def test_lwr_without_ridge_reproduces_linear_functions(seed, dim, k):
    rng = np.random.default_rng(seed)
    m = 5
    zq = rng.random((m, dim))
    z_nb = zq[:, None, :] + rng.normal(scale=0.1, size=(m, k, dim))
    w = kernels.gaussian(np.linalg.norm(z_nb - zq[:, None, :], axis=2), 0.1)
    beta0, beta = rng.normal(), rng.normal(size=dim)
    q = beta0 + z_nb @ beta
    g = lwr_coefficients(zq, z_nb, w, ridge=0.0, tau=0.1)
    np.testing.assert_allclose((g * q).sum(axis=1), beta0 + zq @ beta, rtol=1e-7, atol=1e-7)
    np.testing.assert_allclose(g.sum(axis=1), 1.0, rtol=1e-9)
    # kernel regression generally does not (the query is not at the neighbours' centroid)
    g_kr = kr_coefficients(w)
    assert np.max(np.abs((g_kr * q).sum(axis=1) - (beta0 + zq @ beta))) > 1e-6


def test_lwr_ridge_shrinks_slopes_only_and_keeps_constants():
    rng = np.random.default_rng(0)
    zq = rng.random((3, 2))
    z_nb = zq[:, None, :] + rng.normal(scale=0.1, size=(3, 8, 2))
    w = rng.random((3, 8)) + 0.1
    g = lwr_coefficients(zq, z_nb, w, ridge=1e-3, tau=0.1)
    np.testing.assert_allclose(g.sum(axis=1), 1.0, rtol=1e-12)  # constants reproduced
    big = lwr_coefficients(zq, z_nb, w, ridge=1e9, tau=0.1)
    np.testing.assert_allclose(big, kr_coefficients(w), atol=1e-6)  # infinite ridge → KR


def test_lwr_falls_back_to_kr_with_too_few_neighbours():
    zq = np.zeros((2, 3))
    z_nb = np.array([[[0.1, 0, 0], [0, 0.1, 0], [0, 0, 0.1], [0.1, 0.1, 0]]] * 2)
    w = np.array([[1.0, 0.5, 0.2, 0.0], [1.0, 0.5, 0.2, 0.3]])  # row 0: 3 < 4 columns
    g = lwr_coefficients(zq, z_nb, w, ridge=0.0, tau=0.1)
    np.testing.assert_allclose(g[0], kr_coefficients(w[:1])[0])
    assert not np.allclose(g[1], kr_coefficients(w[1:])[0])
    # a singular design (all neighbours on a line in 2-D) with ridge 0 falls back as well
    zl = np.zeros((1, 2))
    line = np.column_stack([np.linspace(-0.1, 0.1, 5), np.zeros(5)])[None]
    gl = lwr_coefficients(zl, line, np.ones((1, 5)), ridge=0.0, tau=0.1)
    np.testing.assert_allclose(gl, kr_coefficients(np.ones((1, 5))))


def test_prior_weight_blends_toward_q0():
    w = np.array([[0.5, 0.5, 0.0]])
    g = blend_prior(kr_coefficients(w), w, prior_weight=1.0)
    pred = predict_linear(g, np.array([[2.0, 4.0, 100.0]]), q0=0.0)
    np.testing.assert_allclose(pred, [(0.5 * 2 + 0.5 * 4 + 1.0 * 0) / 2.0])
    with pytest.raises(ValueError, match="smoother must be"):
        smoother_coefficients("knn", np.zeros((1, 1)), np.zeros((1, 3, 1)), w)


def test_smoothers_batched_equal_looped():
    rng = np.random.default_rng(4)
    m, k, dim = 6, 9, 3
    zq = rng.random((m, dim))
    z_nb = zq[:, None, :] + rng.normal(scale=0.1, size=(m, k, dim))
    d2 = ((z_nb - zq[:, None, :]) ** 2).sum(axis=2)
    d2[0, 5:] = np.inf  # padding slots
    for kind in ("kr", "lwr"):
        batched = smoother_coefficients(kind, zq, z_nb, d2, tau=0.1)
        for i in range(m):
            single = smoother_coefficients(kind, zq[i : i + 1], z_nb[i : i + 1], d2[i : i + 1],
                                           tau=0.1)
            np.testing.assert_allclose(single[0], batched[i], rtol=1e-12, atol=1e-15)
        assert np.all(batched[0, 5:] == 0)


def test_unit_box_scaler_round_trip_and_errors():
    sc = UnitBoxScaler([-1.0, 0.0], [1.0, 10.0])
    x = np.array([[0.0, 5.0], [1.0, 10.0], [-3.0, 0.0]])
    z = sc.transform(x)
    np.testing.assert_allclose(z, [[0.5, 0.5], [1.0, 1.0], [-1.0, 0.0]])
    np.testing.assert_allclose(sc.inverse_transform(z), x)
    with pytest.raises(ValueError, match="finite"):
        UnitBoxScaler([0.0], [np.inf])
    with pytest.raises(ValueError, match="high > low"):
        UnitBoxScaler([0.0, 1.0], [1.0, 1.0])


class _Box:
    def __init__(self, low, high):
        self.low, self.high = np.asarray(low, float), np.asarray(high, float)


class _Env:
    def __init__(self, obs_space, act_space=None, scale_bounds=None):
        self.observation_space = obs_space
        self.action_space = act_space
        if scale_bounds is not None:
            self.scale_bounds = scale_bounds

    @property
    def unwrapped(self):
        return self


def test_scale_bounds_for_prefers_env_bounds_then_spaces_then_raises():
    env = _Env(_Box([-np.inf], [np.inf]), scale_bounds=(np.array([-2.0]), np.array([2.0])))
    lo, hi = scale_bounds_for(env)
    assert lo.tolist() == [-2.0] and hi.tolist() == [2.0]
    lo, hi = scale_bounds_for(_Env(_Box([-1.0, 0.0], [1.0, 3.0])))
    assert hi.tolist() == [1.0, 3.0]
    with pytest.raises(ValueError, match="pass obs_low/obs_high"):
        scale_bounds_for(_Env(_Box([-np.inf], [np.inf])))
    assert action_bounds_for(_Env(None, _Box([-1.0], [1.0])))[1].tolist() == [1.0]
    with pytest.raises(ValueError, match="finite Box"):
        action_bounds_for(_Env(None, _Box([-np.inf], [1.0])))


def test_scale_bounds_for_real_lazyrl_env():
    import gymnasium as gym

    import lazyrl  # noqa: F401  (registers the envs)

    env = gym.make("lazyrl/CartCentering-v0")
    lo, hi = scale_bounds_for(env)
    np.testing.assert_array_equal(lo, env.unwrapped.scale_bounds[0])
    assert np.all(np.isfinite(lo)) and np.all(hi > lo)


def test_running_box_estimate_matches_numpy():
    rng = np.random.default_rng(6)
    x = rng.normal(loc=[1.0, -2.0], scale=[0.5, 3.0], size=(500, 2))
    est = RunningBoxEstimate(2)
    for chunk in np.array_split(x, 7):
        est.update(chunk)
    np.testing.assert_allclose(est.mean_, x.mean(axis=0))
    np.testing.assert_allclose(est.std_, x.std(axis=0))
    lo, hi = est.bounds()
    np.testing.assert_allclose(hi - lo, 6 * x.std(axis=0))
    with pytest.raises(ValueError, match="at least one"):
        RunningBoxEstimate(2).bounds()


def test_dense_select_flags_ties_and_uncovered_rows():
    d2 = np.array([[0.1, 0.2, 0.3, 0.3, 0.5], [0.1, 0.3, 0.2, 0.25, 0.5]])
    out, exact = dense_select(d2.copy(), 3, r2=1.0, bound2=np.array([1.0, 1.0]))
    assert exact.tolist() == [False, True]  # row 0: a tie (0.3, 0.3) straddles 3rd place
    np.testing.assert_array_equal(np.isfinite(out[1]), [True, False, True, True, False])
    _, exact = dense_select(d2.copy(), 3, r2=1.0, bound2=np.array([0.05, 0.05]))
    assert not exact.any()
