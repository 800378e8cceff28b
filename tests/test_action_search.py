"""Tests of the batched greedy action search (lazyrl.action_search) on analytic quadratics."""

from __future__ import annotations

import numpy as np
import pytest

from lazyrl.action_search import candidate_grid, greedy_actions


def _quadratic(centre_fn, curvature=1.0):
    """Q(s, a) = −curvature · ‖a − c(s)‖², maximised at c(s) (clipped onto the box)."""

    def q(obs, act):
        c = centre_fn(obs)
        return -curvature * np.sum((act - c) ** 2, axis=1)

    def grad(obs, act):
        return -2.0 * curvature * (act - centre_fn(obs))

    return q, grad


def test_grid_scalar_includes_both_ends():
    g = candidate_grid([-2.0], [3.0], 21)
    assert g.shape == (21, 1)
    assert g[0, 0] == -2.0 and g[-1, 0] == 3.0


def test_grid_vector_has_centre_corners_and_stays_in_box():
    g = candidate_grid([-1.0, 0.0], [1.0, 2.0], 5)
    assert g.shape[1] == 2
    assert np.all(g >= [-1.0, 0.0]) and np.all(g <= [1.0, 2.0])
    assert any(np.allclose(row, [0.0, 1.0]) for row in g)
    assert any(np.allclose(row, [1.0, 2.0]) for row in g)
    # Latin hypercube with an rng: n_grid · d strata, one point in each per coordinate
    lhs = candidate_grid([0.0, 0.0], [1.0, 1.0], 5, rng=np.random.default_rng(3))[:10]
    for j in range(2):
        assert sorted(np.floor(lhs[:, j] * 10).astype(int)) == list(range(10))


@pytest.mark.parametrize("use_grad", [False, True])
def test_scalar_interior_optimum_off_grid(use_grad):
    low, high = np.array([-1.0]), np.array([1.0])
    obs = np.linspace(-0.93, 0.87, 7)[:, None]  # optimum a* = 0.9·s, generally off the grid
    q, grad = _quadratic(lambda o: 0.9 * o[:, :1])
    acts, vals = greedy_actions(
        q, obs, low, high, n_grid=21, grad_steps=8, grad_fn=grad if use_grad else None
    )
    assert acts.shape == (7, 1) and vals.shape == (7,)
    target = 0.9 * obs
    # the grid alone is within half a spacing (0.05); the refinement must do much better
    assert np.max(np.abs(acts - target)) < 5e-3
    np.testing.assert_allclose(vals, q(obs, acts))


def test_scalar_optimum_on_the_boundary():
    low, high = np.array([0.0]), np.array([2.0])
    obs = np.array([[3.0], [-5.0]])  # optimum outside the box → the nearest face
    q, _ = _quadratic(lambda o: o[:, :1])
    acts, _ = greedy_actions(q, obs, low, high, n_grid=21)
    np.testing.assert_allclose(acts[:, 0], [2.0, 0.0])


@pytest.mark.parametrize("use_grad", [False, True])
def test_vector_interior_and_boundary_optima(use_grad):
    low, high = np.array([-1.0, -2.0]), np.array([1.0, 2.0])
    centres = np.array([[0.31, -0.77], [0.8, 1.9], [1.5, 0.2], [-3.0, 5.0]])
    obs = centres.copy()
    q, grad = _quadratic(lambda o: o)
    acts, vals = greedy_actions(
        q, obs, low, high, n_grid=21, grad_steps=12, grad_fn=grad if use_grad else None,
        rng=np.random.default_rng(0),
    )
    expected = np.clip(centres, low, high)
    assert np.max(np.abs(acts - expected)) < 0.02
    assert np.all(acts >= low) and np.all(acts <= high)
    np.testing.assert_allclose(vals, q(obs, acts))


def test_value_and_grad_fn_is_used_alone():
    calls = {"q": 0}

    def q_never(obs, act):
        calls["q"] += 1
        raise AssertionError("q_fn must not be called when value_and_grad_fn is given")

    q, grad = _quadratic(lambda o: 0.5 * o)
    acts, _ = greedy_actions(
        q_never, np.array([[0.33], [-0.61]]), [-1.0], [1.0], grad_steps=8,
        value_and_grad_fn=lambda o, a: (q(o, a), grad(o, a)),
    )
    np.testing.assert_allclose(acts[:, 0], [0.165, -0.305], atol=5e-3)
    assert calls["q"] == 0


def test_never_worse_than_the_best_candidate_on_a_multimodal_q():
    # two peaks: the grid finds the higher one; refinement must not leave it for a worse value
    def q(obs, act):
        a = act[:, 0]
        return np.exp(-((a - 0.7) / 0.05) ** 2) + 0.5 * np.exp(-((a + 0.5) / 0.3) ** 2)

    grid = candidate_grid([-1.0], [1.0], 21)
    best_grid = np.max(q(np.zeros((21, 1)), grid))
    acts, vals = greedy_actions(q, np.zeros((3, 1)), [-1.0], [1.0], grad_steps=6)
    assert np.all(vals >= best_grid)
    assert np.all(np.abs(acts[:, 0] - 0.7) < 0.05)


def test_extra_candidates_win_and_nan_rows_are_ignored():
    q, _ = _quadratic(lambda o: o[:, :1])
    obs = np.array([[0.123], [0.5]])
    extra = np.array([[[0.123], [np.nan]], [[np.nan], [np.nan]]])
    acts, vals = greedy_actions(q, obs, [-1.0], [1.0], extra_candidates=extra, grad_steps=0)
    assert acts[0, 0] == 0.123 and vals[0] == 0.0
    assert acts[1, 0] == 0.5  # on the grid
    shared = np.array([[0.123]])
    acts2, _ = greedy_actions(q, obs[:1], [-1.0], [1.0], extra_candidates=shared, grad_steps=0)
    assert acts2[0, 0] == 0.123


@pytest.mark.parametrize("act_dim", [1, 2])
def test_batched_equals_looped(act_dim):
    rng = np.random.default_rng(1)
    obs = rng.uniform(-1.5, 1.5, size=(9, act_dim))
    low, high = -np.ones(act_dim), np.ones(act_dim)
    q, _ = _quadratic(lambda o: np.sin(2 * o), curvature=2.0)
    grid = candidate_grid(low, high, 11, rng=np.random.default_rng(5))
    acts, vals = greedy_actions(q, obs, low, high, n_grid=11, grid=grid, grad_steps=5)
    for i in range(obs.shape[0]):
        a_i, v_i = greedy_actions(q, obs[i], low, high, n_grid=11, grid=grid, grad_steps=5)
        # one observation takes the scalar fast path for 1-D actions: bit-equal results
        np.testing.assert_array_equal(a_i[0], acts[i])
        np.testing.assert_array_equal(v_i[0], vals[i])


def test_bad_inputs_raise():
    q, _ = _quadratic(lambda o: o)
    with pytest.raises(ValueError, match="finite"):
        greedy_actions(q, np.zeros((1, 1)), [-np.inf], [1.0])
    with pytest.raises(ValueError, match="high must be"):
        greedy_actions(q, np.zeros((1, 1)), [1.0], [-1.0])
    with pytest.raises(ValueError, match="n_grid"):
        greedy_actions(q, np.zeros((1, 1)), [-1.0], [1.0], n_grid=1)
    with pytest.raises(ValueError, match="extra_candidates"):
        greedy_actions(q, np.zeros((2, 1)), [-1.0], [1.0], extra_candidates=np.zeros((3, 2, 1)))


def test_refine_q_fn_evaluates_the_refinement_steps():
    q, _ = _quadratic(lambda o: 0.5 * o)
    seen = []

    def factory(obs, best):
        seen.append(best.copy())

        def q_local(o, a):
            return q(o, a) + 0.0

        return q_local

    obs = np.array([[0.33], [-0.61]])
    acts, _ = greedy_actions(q, obs, [-1.0], [1.0], grad_steps=6, refine_q_fn=factory)
    assert len(seen) == 1 and seen[0].shape == (2, 1)
    np.testing.assert_allclose(acts[:, 0], [0.165, -0.305], atol=5e-3)
