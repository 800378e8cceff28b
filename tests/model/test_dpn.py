"""The DPN on synthetic linear-Gaussian systems: learning, propagation, sampling, densities."""

from __future__ import annotations

import pickle

import numpy as np
import pytest
from scipy import stats
from scipy.special import expit

from lazyrl.model import DPN, Node, Structure

TRUE = {
    "next_x": np.array([0.5, 0.9, 0.2]),  # 1, x, a
    "next_y": np.array([-0.3, 0.7, 0.5]),  # 1, next_x, y*a
    "terminated": np.array([-4.0, 3.0]),  # 1, next_x**2
    "reward": np.array([1.0, -2.0, 0.1]),  # 1, terminated, x**2
}
SD = {"next_x": 0.1, "next_y": 0.2, "reward": 0.01}


def chain(reverse: bool = False) -> Structure:
    nodes = [
        Node("next_x", ("x", "a")),
        Node("next_y", ("next_x", "y*a")),
        Node("terminated", ("next_x**2",), kind="bernoulli"),
        Node("reward", ("terminated", "x**2")),
    ]
    return Structure(("x", "y"), ("a",), tuple(reversed(nodes) if reverse else nodes))


def simulate(n: int, rng: np.random.Generator, noise: bool = True):
    obs = rng.uniform(-1.5, 1.5, (n, 2))
    act = rng.uniform(-1, 1, (n, 1))
    x, y, a = obs[:, 0], obs[:, 1], act[:, 0]
    e = {k: (rng.normal(0, v, n) if noise else np.zeros(n)) for k, v in SD.items()}
    nx = TRUE["next_x"] @ [np.ones(n), x, a] + e["next_x"]
    ny = TRUE["next_y"] @ [np.ones(n), nx, y * a] + e["next_y"]
    term = rng.random(n) < expit(TRUE["terminated"] @ [np.ones(n), nx**2])
    r = TRUE["reward"] @ [np.ones(n), term, x**2] + e["reward"]
    return obs, act, r, np.column_stack([nx, ny]), term


@pytest.fixture
def fitted() -> DPN:
    model = DPN(chain())
    model.partial_fit(*simulate(4000, np.random.default_rng(0)))
    return model


def test_recovers_noise_free_coefficients_exactly():
    model = DPN(chain())
    model.partial_fit(*simulate(500, np.random.default_rng(1), noise=False))
    for name in ("next_x", "next_y", "reward"):
        np.testing.assert_allclose(model.coef_[name], TRUE[name], atol=1e-8)


def test_recovers_noisy_coefficients_and_variances(fitted):
    for name in ("next_x", "next_y", "reward"):
        np.testing.assert_allclose(fitted.coef_[name], TRUE[name], atol=0.03)
        assert fitted.noise_var_[name] == pytest.approx(SD[name] ** 2, rel=0.1)
    np.testing.assert_allclose(fitted.coef_["terminated"], TRUE["terminated"], atol=0.6)
    assert fitted.n_updates_ == 4000 and fitted.is_fitted


def test_delta_theta_is_the_change_of_every_node():
    rng = np.random.default_rng(2)
    model = DPN(chain())
    data = simulate(30, rng)
    before = {k: v.copy() for k, v in model.coef_.items()}
    delta = model.partial_fit(*data)
    assert tuple(delta) == model.structure.order
    for name, d in delta.items():
        np.testing.assert_allclose(d, model.coef_[name] - before[name], atol=1e-15)
    nxt = simulate(1, rng)
    before = {k: v.copy() for k, v in model.coef_.items()}
    delta = model.partial_fit(*(arr[0] for arr in nxt))
    for name, d in delta.items():
        np.testing.assert_allclose(d, model.coef_[name] - before[name], atol=1e-15)
        assert np.any(d != 0)


def test_batch_update_equals_sequential_updates():
    data = simulate(200, np.random.default_rng(3))
    batch, seq = DPN(chain()), DPN(chain())
    batch.partial_fit(*data)
    for k in range(200):
        seq.partial_fit(*(arr[k] for arr in data))
    for name in batch.coef_:
        np.testing.assert_allclose(seq.coef_[name], batch.coef_[name], rtol=1e-9, atol=1e-11)
    for name in batch.noise_var_:
        assert seq.noise_var_[name] == pytest.approx(batch.noise_var_[name], rel=1e-6)


@pytest.mark.parametrize("reverse", [False, True])
def test_mean_next_propagates_means_in_topological_order(fitted, reverse):
    model = DPN(chain(reverse))
    model.partial_fit(*simulate(500, np.random.default_rng(4)))
    c = model.coef_
    obs, act = np.array([[0.3, -0.8], [1.2, 0.4]]), np.array([[0.5], [-1.0]])
    x, y, a = obs[:, 0], obs[:, 1], act[:, 0]
    nx = c["next_x"] @ [np.ones(2), x, a]
    ny = c["next_y"] @ [np.ones(2), nx, y * a]
    p = expit(c["terminated"] @ [np.ones(2), nx**2])
    r = c["reward"] @ [np.ones(2), p, x**2]
    out = model.mean_next(obs, act)
    np.testing.assert_allclose(out.next_obs, np.column_stack([nx, ny]), rtol=1e-13)
    np.testing.assert_allclose(out.p_terminated, p, rtol=1e-13)
    np.testing.assert_allclose(out.reward, r, rtol=1e-13)


def test_batched_queries_equal_looped_ones(fitted):
    obs, act, r, nxt, term = simulate(25, np.random.default_rng(5))
    batch = fitted.mean_next(obs, act)
    lp = fitted.log_prob(nxt, obs, act, r, term)
    for k in range(25):
        one = fitted.mean_next(obs[k], act[k])
        assert one.next_obs.shape == (2,) and np.ndim(one.reward) == 0
        np.testing.assert_allclose(one.next_obs, batch.next_obs[k], rtol=1e-14)
        assert one.reward == pytest.approx(batch.reward[k], rel=1e-14)
        assert one.p_terminated == pytest.approx(batch.p_terminated[k], rel=1e-14)
        assert fitted.log_prob(nxt[k], obs[k], act[k], r[k], term[k]) == pytest.approx(lp[k])


def test_one_state_broadcasts_against_many_actions(fitted):
    acts = np.linspace(-1, 1, 7)
    many = fitted.mean_next(np.array([0.2, 0.1]), acts)  # scalar action space: (n,) per row
    assert many.next_obs.shape == (7, 2)
    again = fitted.mean_next(np.tile([0.2, 0.1], (7, 1)), acts[:, None])
    np.testing.assert_allclose(many.next_obs, again.next_obs)
    one_action = fitted.mean_next(np.tile([0.2, 0.1], (3, 1)), np.array([0.5]))
    assert one_action.next_obs.shape == (3, 2)


def test_log_prob_equals_sum_of_scipy_log_densities(fitted):
    obs, act, r, nxt, term = simulate(40, np.random.default_rng(6))
    c, var = fitted.coef_, fitted.noise_var_
    x, y, a = obs[:, 0], obs[:, 1], act[:, 0]
    mx = c["next_x"] @ [np.ones(40), x, a]
    my = c["next_y"] @ [np.ones(40), nxt[:, 0], y * a]  # parents at their observed values
    mr = c["reward"] @ [np.ones(40), term, x**2]
    pt = expit(c["terminated"] @ [np.ones(40), nxt[:, 0] ** 2])
    state = (stats.norm.logpdf(nxt[:, 0], mx, np.sqrt(var["next_x"]))
             + stats.norm.logpdf(nxt[:, 1], my, np.sqrt(var["next_y"])))
    np.testing.assert_allclose(fitted.log_prob(nxt, obs, act), state, rtol=1e-10)
    full = (state + stats.norm.logpdf(r, mr, np.sqrt(var["reward"]))
            + stats.bernoulli.logpmf(term, pt))
    np.testing.assert_allclose(fitted.log_prob(nxt, obs, act, r, term), full, rtol=1e-10)
    parts = fitted.log_prob_nodes(nxt, obs, act, terminated=term)
    assert set(parts) == {"next_x", "next_y", "terminated"}
    with pytest.raises(ValueError, match=r"'reward' needs the outcome.*terminated"):
        fitted.log_prob(nxt, obs, act, reward=r)


def test_samples_match_predicted_means_and_variances(fitted):
    n = 4000
    obs, act = np.array([0.4, -0.9]), np.array([0.7])
    draw = fitted.sample_next(np.tile(obs, (n, 1)), np.tile(act, (n, 1)), np.random.default_rng(7))
    c, var = fitted.coef_, fitted.noise_var_
    mx = c["next_x"] @ [1, obs[0], act[0]]
    z = (draw.next_obs[:, 0] - mx) / np.sqrt(var["next_x"])
    assert stats.kstest(z, "norm").pvalue > 0.01
    # next_y sees the sampled next_x: N(θ0 + θ1 μx + θ2 y a, σy² + θ1² σx²)
    my = c["next_y"] @ [1, mx, obs[1] * act[0]]
    sy = np.sqrt(var["next_y"] + c["next_y"][1] ** 2 * var["next_x"])
    assert stats.kstest((draw.next_obs[:, 1] - my) / sy, "norm").pvalue > 0.01
    # terminated: Bernoulli with p = E[sigmoid(θ·[1, X²])], X ~ N(μx, σx²)
    xs = np.random.default_rng(8).normal(mx, np.sqrt(var["next_x"]), 200_000)
    p = expit(c["terminated"] @ [np.ones_like(xs), xs**2]).mean()
    assert stats.binomtest(int(draw.terminated.sum()), n, p).pvalue > 0.01
    # reward: the mixture over the sampled indicator
    mr = c["reward"][0] + c["reward"][1] * draw.terminated + c["reward"][2] * obs[0] ** 2
    zr = (draw.reward - mr) / np.sqrt(var["reward"])
    assert stats.kstest(zr, "norm").pvalue > 0.01


def test_sampling_is_reproducible_with_a_seed(fitted):
    a = fitted.sample_next(np.zeros((5, 2)), np.zeros((5, 1)), 11)
    b = fitted.sample_next(np.zeros((5, 2)), np.zeros((5, 1)), np.random.default_rng(11))
    np.testing.assert_array_equal(a.next_obs, b.next_obs)
    np.testing.assert_array_equal(a.terminated, b.terminated)


def test_prior_before_any_data_is_defined_and_flagged():
    model = DPN(chain(), noise_var=0.25)
    assert not model.is_fitted and model.n_updates_ == 0
    out = model.mean_next(np.array([[0.3, 0.2]]), np.array([[1.0]]))
    np.testing.assert_array_equal(out.next_obs, 0.0)
    np.testing.assert_array_equal(out.p_terminated, 0.5)
    np.testing.assert_array_equal(out.reward, 0.0)
    assert model.noise_var_ == {"next_x": 0.25, "next_y": 0.25, "reward": 0.25}
    lp = model.log_prob(np.array([0.0, 0.0]), np.array([0.3, 0.2]), np.array([1.0]))
    assert lp == pytest.approx(2 * stats.norm.logpdf(0.0, 0.0, 0.5))


def test_variance_fixed_or_floored():
    data = simulate(300, np.random.default_rng(9), noise=False)
    fixed = DPN(chain(), learn_variance=False, noise_var={"next_x": 0.5})
    fixed.partial_fit(*data)
    assert fixed.noise_var_["next_x"] == 0.5 and fixed.noise_var_["next_y"] == 1.0
    learned = DPN(chain())
    learned.partial_fit(*data)
    spread = np.ptp(data[3][:, 0])
    assert learned.noise_var_["next_x"] == pytest.approx(1e-8 * spread**2)
    # until a node has more transitions than coefficients it keeps the prior
    few = DPN(chain(), noise_var=0.3)
    few.partial_fit(*(arr[:3] for arr in data))
    assert few.noise_var_["next_x"] == 0.3


def test_feature_matrices_reproduce_the_means(fitted):
    obs, act, *_ = simulate(6, np.random.default_rng(10))
    mean = fitted.mean_next(obs, act)
    feats = fitted.node_features(obs, act)
    assert {k: v.shape for k, v in feats.items()} == {
        "next_x": (6, 3), "next_y": (6, 3), "terminated": (6, 2), "reward": (6, 3)}
    np.testing.assert_allclose(feats["next_y"] @ fitted.coef_["next_y"], mean.next_obs[:, 1])
    np.testing.assert_allclose(feats["reward"] @ fitted.coef_["reward"], mean.reward)
    np.testing.assert_allclose(feats["reward"][:, 1], mean.p_terminated)
    np.testing.assert_allclose(fitted.features("next_y", obs, act), feats["next_y"])
    given = fitted.features("next_y", obs, act, parents_values={"next_x": np.ones(6)})
    np.testing.assert_allclose(given[:, 1], 1.0)
    np.testing.assert_allclose(given[:, 2], obs[:, 1] * act[:, 0])
    assert fitted.feature_labels("next_y") == ("1", "next_x", "y*a")
    with pytest.raises(ValueError, match="lacks 'next_x'"):
        fitted.features("next_y", obs, act, parents_values={})
    with pytest.raises(ValueError, match="unknown node 'next_z'"):
        fitted.features("next_z", obs, act)


def test_pickle_round_trip_keeps_the_model(fitted):
    again = pickle.loads(pickle.dumps(fitted))
    obs, act, *_ = simulate(5, np.random.default_rng(12))
    np.testing.assert_array_equal(again.mean_next(obs, act).next_obs,
                                  fitted.mean_next(obs, act).next_obs)
    again.partial_fit(*simulate(5, np.random.default_rng(13)))
    assert again.n_updates_ == fitted.n_updates_ + 5


@pytest.mark.parametrize(
    ("call", "message"),
    [
        (lambda m: m.partial_fit(np.zeros(3), [0.0], 0.0, np.zeros(2), False), "obs must have"),
        (lambda m: m.partial_fit(np.zeros(2), [0.0, 1.0], 0.0, np.zeros(2), False),
         "same number of rows"),
        (lambda m: m.partial_fit(np.zeros(2), [0.0], 0.0, np.zeros(3), False), "next_obs"),
        (lambda m: m.partial_fit(np.zeros((2, 2)), np.zeros((2, 1)), [0.0] * 3,
                                 np.zeros((2, 2)), [False] * 2), "reward must hold 2"),
        (lambda m: m.partial_fit(np.zeros(2), [np.nan], 0.0, np.zeros(2), False),
         "action must be finite"),
        (lambda m: m.partial_fit(np.zeros(2), [0.0], np.inf, np.zeros(2), False),
         "reward must be finite"),
        (lambda m: m.partial_fit(np.zeros(2), [0.0], 0.0, np.zeros(2), 0.5),
         "terminated must be boolean"),
        (lambda m: m.mean_next(np.zeros((3, 2)), np.zeros((2, 1))), "different batch sizes"),
    ],
)
def test_bad_inputs_raise_naming_the_parameter(call, message):
    model = DPN(chain())
    with pytest.raises(ValueError, match=message):
        call(model)
    assert model.n_updates_ == 0


def test_bad_hyperparameters_raise():
    with pytest.raises(ValueError, match="ridge"):
        DPN(chain(), ridge=0.0)
    with pytest.raises(TypeError, match="ridge"):
        DPN(chain(), ridge="small")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="unknown Gaussian node"):
        DPN(chain(), noise_var={"terminated": 1.0})
    with pytest.raises(ValueError, match=r"noise_var\['next_x'\]"):
        DPN(chain(), noise_var={"next_x": -1.0})
    with pytest.raises(TypeError, match="Structure"):
        DPN({"nodes": []})  # type: ignore[arg-type]


def test_mean_change_is_the_change_of_the_propagated_means():
    rng = np.random.default_rng(14)
    model = DPN(chain())
    model.partial_fit(*simulate(200, rng))
    before = pickle.loads(pickle.dumps(model))
    delta = model.partial_fit(*simulate(20, rng))
    obs, act, *_ = simulate(8, rng)
    change = model.mean_change(delta, obs, act)
    now, old = model.mean_next(obs, act), before.mean_next(obs, act)
    np.testing.assert_allclose(change.next_obs, now.next_obs - old.next_obs, atol=1e-12)
    np.testing.assert_allclose(change.reward, now.reward - old.reward, atol=1e-12)
    np.testing.assert_allclose(change.p_terminated, now.p_terminated - old.p_terminated,
                               atol=1e-12)
    # a node on current variables only: exactly φ·Δθ
    phi = model.features("next_x", obs, act)
    np.testing.assert_allclose(change.next_obs[:, 0], phi @ delta["next_x"], atol=1e-12)
    # next_y also moves through next_x: more than its own φ·Δθ
    own = model.node_features(obs, act)["next_y"] @ delta["next_y"]
    assert np.max(np.abs(change.next_obs[:, 1] - own)) > 1e-6
    single = model.mean_change({"reward": delta["reward"]}, obs[0], act[0])
    assert single.next_obs.shape == (2,) and np.all(single.next_obs == 0)
    with pytest.raises(ValueError, match="unknown node"):
        model.mean_change({"next_z": np.zeros(3)}, obs, act)
    with pytest.raises(ValueError, match=r"delta\['next_x'\] must have shape \(3,\)"):
        model.mean_change({"next_x": np.zeros(2)}, obs, act)


def test_a_non_finite_feature_is_refused_before_anything_is_learned():
    s = Structure(("x",), ("a",), (
        Node("next_x", ("x", "a")),
        Node("terminated", ("log(next_x)",), kind="bernoulli"),
        Node("reward", ("x**2",)),
    ))
    model = DPN(s)
    model.partial_fit([1.0], [0.0], 0.0, [1.0], False)
    coef = {k: v.copy() for k, v in model.coef_.items()}
    with pytest.raises(ValueError, match=r"feature 'log\(next_x\)' of node 'terminated'.*\[1\]"):
        with np.errstate(invalid="ignore", divide="ignore"):
            model.partial_fit([[1.0], [2.0]], [[0.0], [0.0]], [0.0, 0.0], [[1.0], [-1.0]],
                              [False, False])
    assert model.n_updates_ == 1
    for k, v in coef.items():
        np.testing.assert_array_equal(model.coef_[k], v)
