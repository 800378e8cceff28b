"""The DPN's compiled paths against its numpy ones (paper §3.1; docs/design.md §4.3–§4.6).

A single transition is learned by :mod:`lazyrl.model.one_step` (one compiled call); the
same transition as a batch of one takes the general path (numpy feature program, the
batch estimators), the oracle: after every update the coefficients, variances, factors
and Δθ must be identical bit for bit. Queries evaluate features with the compiled
interpreter; :func:`_oracle_means` is the previous numpy propagation, written out here.
"""

from __future__ import annotations

import pickle

import gymnasium as gym
import numpy as np
import pytest
from scipy.special import expit

import lazyrl.model.fitting as fitting
from lazyrl.envs import structure_for
from lazyrl.envs.structures import lane_following_structure
from lazyrl.model import DPN
from lazyrl.model.estimators import LogisticNode, _sigmoid, laplace_logit_mode
from lazyrl.model.structure import Node, Structure

SHIPPED = ["lazyrl/CartCenteringSmall-v0", "lazyrl/CartCentering-v0", "lazyrl/CartPole-v0",
           "lazyrl/LaneFollowing-v0", "lazyrl/Tailgating-v0"]


def shipped_structures() -> list[Structure]:
    """The expert structures, with and without the steering lag, and the generic one."""
    out = [structure_for(name) for name in SHIPPED]
    out.append(lane_following_structure(steering_lag=True))
    out.append(structure_for(gym.make("Pendulum-v1")))
    return out


def _stream(structure: Structure, n: int, seed: int) -> list[tuple[np.ndarray, ...]]:
    rng = np.random.default_rng(seed)
    n_obs, n_act = len(structure.state_names), len(structure.action_names)
    obs = rng.uniform(-0.8, 0.8, (n, n_obs))
    act = rng.uniform(-0.5, 0.5, (n, n_act))
    nxt = 0.9 * obs + 0.1 * np.tanh(obs[:, ::-1]) + 0.05 * act.sum(axis=1, keepdims=True)
    reward = -(obs**2).sum(axis=1) + 0.01 * rng.normal(size=n)
    term = np.abs(nxt[:, 0]) > 0.6
    return [(obs[k], act[k], reward[k], nxt[k], term[k]) for k in range(n)]


def _same_state(a: DPN, b: DPN) -> None:
    for name in a.structure.order:
        np.testing.assert_array_equal(a.coef_[name], b.coef_[name])
    assert a.noise_var_ == b.noise_var_ and a.n_updates_ == b.n_updates_
    np.testing.assert_array_equal(a._bank._r, b._bank._r)
    np.testing.assert_array_equal(a._bank.rss_, b._bank.rss_)
    np.testing.assert_array_equal(a._y_min, b._y_min)
    for name, node in a._logit.items():
        np.testing.assert_array_equal(node.precision_, b._logit[name].precision_)
    for w, v in zip(a._g.weights, b._g.weights, strict=True):
        np.testing.assert_array_equal(w, v)


@pytest.mark.parametrize("structure", shipped_structures(), ids=lambda s: s.name)
def test_one_transition_updates_equal_the_general_path_bit_for_bit(structure):
    fast, oracle = DPN(structure), DPN(structure)
    for o, a, r, nxt, t in _stream(structure, 60, 1):
        d_fast = fast.partial_fit(o, a, r, nxt, t)
        d_oracle = oracle.partial_fit(o[None], a[None], [r], nxt[None], [t])  # a batch of one
        for name in structure.order:
            np.testing.assert_array_equal(d_fast[name], d_oracle[name])
        _same_state(fast, oracle)
    assert fast._one is not None  # the fast path was used


def test_the_fast_path_skips_the_general_checks(monkeypatch):
    structure = shipped_structures()[2]
    model = DPN(structure)

    def general(*args, **kwargs):
        raise AssertionError("the general path ran")

    monkeypatch.setattr(fitting, "as_transitions", general)
    for step in _stream(structure, 5, 2):
        model.partial_fit(*step)
    model.partial_fit(step[0].tolist(), float(step[1][0]), int(step[2] > 0), step[3], 0)
    assert model.n_updates_ == 6


@pytest.mark.parametrize(("bad", "message"), [
    ({"obs": [np.nan, 0.0]}, "obs must be finite"),
    ({"next_obs": [0.0, np.inf]}, "next_obs must be finite"),
    ({"reward": np.nan}, "reward must be finite"),
    ({"action": np.array(-np.inf)}, "action must be finite"),
    ({"terminated": 0.5}, "terminated must be boolean"),
    ({"terminated": np.nan}, "terminated must be boolean"),
    ({"reward": [1.0, 2.0]}, "reward must hold 1"),
    ({"next_obs": [-1.0, 0.0]}, r"feature 'log\(next_x\)' of node 'terminated'"),
])
def test_a_bad_single_transition_raises_and_nothing_is_learned(bad, message):
    s = Structure(("x", "v"), ("a",), (
        Node("next_x", ("x", "a")), Node("next_v", ("v",)),
        Node("terminated", ("log(next_x)",), kind="bernoulli"), Node("reward", ("x**2",))))
    model = DPN(s)
    model.partial_fit([0.5, 0.1], [0.2], -0.25, [0.7, 0.1], False)
    before = pickle.loads(pickle.dumps(model))
    args = {"obs": [0.5, 0.0], "action": [0.1], "reward": 0.0, "next_obs": [0.6, 0.0],
            "terminated": False, **bad}
    with pytest.raises(ValueError, match=message), np.errstate(invalid="ignore"):
        model.partial_fit(**args)
    _same_state(model, before)


def test_a_pickled_model_rebuilds_its_buffers_and_learns_identically():
    structure = shipped_structures()[2]
    steps = _stream(structure, 40, 3)
    model = DPN(structure)
    for step in steps[:20]:
        model.partial_fit(*step)
    again = pickle.loads(pickle.dumps(model))
    assert again._one is None
    for step in steps[20:]:
        model.partial_fit(*step)
        again.partial_fit(*step)
    _same_state(model, again)


def test_fixed_variances_and_per_node_priors_stay_fixed():
    structure = shipped_structures()[1]
    fast = DPN(structure, learn_variance=False, noise_var={"next_x": 0.3})
    oracle = DPN(structure, learn_variance=False, noise_var={"next_x": 0.3})
    for o, a, r, nxt, t in _stream(structure, 30, 4):
        fast.partial_fit(o, a, r, nxt, t)
        oracle.partial_fit(o[None], a[None], [r], nxt[None], [t])
    _same_state(fast, oracle)
    assert fast.noise_var_["next_x"] == 0.3


# -- the Bernoulli node and the queries ----------------------------------------------

def _oracle_logistic(node: LogisticNode, phi: np.ndarray, y: np.ndarray) -> None:
    """The previous numpy Laplace update (``numpy.linalg.solve``, ``numpy.outer``)."""
    m, h = node.coef_, node.precision_
    for row, label in zip(phi, y, strict=True):
        hinv_phi = np.linalg.solve(h, row)
        z = laplace_logit_mode.py_func(float(row @ m), float(row @ hinv_phi), float(label))
        sig = _sigmoid.py_func(z)
        m = m - hinv_phi * (sig - label)
        h = h + (sig * (1.0 - sig)) * np.outer(row, row)
    node.coef_, node.precision_ = m, h


def test_the_compiled_laplace_update_is_numpys_bit_for_bit():
    rng = np.random.default_rng(5)
    node, oracle = LogisticNode(4, 1e-6), LogisticNode(4, 1e-6)
    for _ in range(300):
        phi = np.column_stack([np.ones(3), rng.normal(0, 3, (3, 3))])
        y = (rng.random(3) < expit(phi[:, 1] - phi[:, 2])).astype(float)
        node.update(phi, y)
        _oracle_logistic(oracle, phi, y)
        np.testing.assert_array_equal(node.coef_, oracle.coef_)
        np.testing.assert_array_equal(node.precision_, oracle.precision_)
    for z0, s, y in rng.normal(0, 20, (2000, 3)):
        s, y = abs(s), float(y > 0)
        assert laplace_logit_mode(z0, s, y) == laplace_logit_mode.py_func(z0, s, y)


def _oracle_means(model: DPN, o: np.ndarray, a: np.ndarray) -> tuple[np.ndarray, ...]:
    """``mean_next`` as the numpy program computed it (lists of arrays, ``fill``)."""
    g, n = model._g, o.shape[0]
    values = g.inputs(o, a)
    for k, nodes in enumerate(g.levels):
        g.program.run(values, g.level_order[k])
        out = g.weights[k] @ g.fill(values, nodes, n)
        for j, name in enumerate(nodes):
            values[g.var_slot[name]] = expit(out[j]) if name in model._logit else out[j]
    nxt = np.stack([values[g.var_slot[m]] for m in model.structure.next_state_nodes], axis=1)
    return nxt, values[g.var_slot["reward"]], values[g.var_slot["terminated"]]


@pytest.mark.parametrize("structure", shipped_structures(), ids=lambda s: s.name)
def test_queries_equal_the_numpy_propagation(structure):
    model = DPN(structure)
    for step in _stream(structure, 80, 6):
        model.partial_fit(*step)
    rng = np.random.default_rng(7)
    for n in (1, 10, 257):
        o = rng.uniform(-1, 1, (n, len(structure.state_names)))
        a = rng.uniform(-1, 1, (n, len(structure.action_names)))
        got, want = model.mean_next(o, a), _oracle_means(model, o, a)
        for x, y in zip(got, want, strict=True):
            np.testing.assert_array_equal(x, y)
        assert got.next_obs.flags.c_contiguous
        feats = model.node_features(o, a)
        for name in structure.order:
            np.testing.assert_array_equal(feats[name], model.features(name, o, a))
