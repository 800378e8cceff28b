"""The memory's fast paths (candidate sets, cached neighbour sets, the batched probe tree, the
fused SARSA step) equal the exact computation along random SARSA sequences with insertions."""

from __future__ import annotations

import pickle

import numpy as np
import pytest

from lazyrl.action_search import greedy_actions
from lazyrl.memory import InstanceQ, brute_force_knn, smoother_coefficients
from lazyrl.memory.local_search import TREE_MAX_STEPS, probe_positions, search_scalar

OBS_LO, OBS_HI = np.array([-1.0, -2.0, 0.0]), np.array([1.0, 2.0, 5.0])
ACT_LO, ACT_HI = np.array([-1.0]), np.array([1.0])


def _memory(n, seed, **kw):
    rng = np.random.default_rng(seed)
    mem = InstanceQ(OBS_LO, OBS_HI, ACT_LO, ACT_HI, rng=seed, **kw)
    if n:
        psi = np.column_stack([rng.uniform(OBS_LO, OBS_HI, size=(n, 3)), rng.uniform(-1, 1, n)])
        mem.add_instances(psi, np.sin(3 * psi[:, 0]) + psi[:, 3] - psi[:, 3] ** 2)
    return mem, rng


def _oracle(mem, obs, act):
    """Brute-force smoother (any kernel, KR or LWR, prior weight) from points_ and values_."""
    z = mem.scaler.transform(np.column_stack([np.atleast_2d(obs), np.atleast_2d(act)]))
    ids, d2 = brute_force_knn(mem.points_, z, mem.k, mem.radius * mem.tau)
    if mem.n_instances == 0:
        return np.full(len(z), mem.q0), ids, np.zeros(ids.shape)
    nb = np.where((ids >= 0)[..., None], mem.points_[np.maximum(ids, 0)], 0.0)
    g = smoother_coefficients(mem.smoother, z, nb, d2, kernel=mem.kernel, tau=mem.tau,
                              ridge=mem.ridge, prior_weight=mem.prior_weight)
    q = np.where(ids >= 0, mem.values_[np.maximum(ids, 0)], 0.0)
    return (g * (q - mem.q0)).sum(axis=1) + mem.q0, ids, g


CONFIGS = [
    {},
    {"k": 3},  # windows narrower than k + 1
    {"kernel": "epanechnikov", "q0": 1.5},  # zero weights inside the radius
    {"kernel": "exponential", "prior_weight": 0.3},
    {"smoother": "lwr"},  # the dense (generic) path
    {"tau": 0.05, "radius": 2.0, "min_distance": 0.2},
]


@pytest.mark.parametrize("cfg", CONFIGS, ids=[str(c) or "defaults" for c in CONFIGS])
@pytest.mark.parametrize("n", [0, 400, 3000])
def test_sarsa_sequence_answers_equal_the_exact_smoother(cfg, n):
    mem, rng = _memory(n, seed=n + len(cfg), epsilon=0.05, **cfg)
    s = rng.uniform(OBS_LO, OBS_HI)
    a = rng.uniform(-1, 1, size=1)
    step = 0.02 * (OBS_HI - OBS_LO)
    for _ in range(40):
        s2 = np.clip(s + rng.normal(size=3) * step, OBS_LO, OBS_HI)
        a_greedy, v = mem.greedy_action(s2)
        np.testing.assert_allclose(v, _oracle(mem, s2, a_greedy)[0][0], rtol=1e-10, atol=1e-12)
        a2 = np.clip(a_greedy + rng.normal(scale=0.3, size=1), -1, 1)
        q_next = mem.predict(s2, a2)[0]
        np.testing.assert_allclose(q_next, _oracle(mem, s2, a2)[0][0], rtol=1e-10, atol=1e-12)
        pred, ids, g = _oracle(mem, s, a)
        res = mem.update(s, a, float(-s2 @ s2 + 0.9 * q_next))
        np.testing.assert_allclose(res.prediction, pred[0], rtol=1e-10, atol=1e-12)
        nz = (ids[0] >= 0) & (g[0] != 0)
        n_nb = res.indices.size - int(res.inserted)
        assert sorted(res.indices[:n_nb].tolist()) == sorted(ids[0][nz].tolist())
        order = np.argsort(res.indices[:n_nb])
        expected = (mem.alpha * res.td_error * g[0][nz])[np.argsort(ids[0][nz])]
        np.testing.assert_allclose(res.delta_q[:n_nb][order], expected, rtol=1e-9, atol=1e-14)
        s, a = s2, a2
    assert mem.n_instances > n  # the sequence inserted, so the caches were refreshed
    if n and cfg.get("smoother") != "lwr":
        assert mem.n_local_ > 0


def test_capped_memory_sequence_stays_exact():
    mem, rng = _memory(600, seed=5, max_instances=600, epsilon=0.0)
    s = rng.uniform(OBS_LO, OBS_HI)
    a = np.zeros(1)
    for _ in range(30):  # every update inserts and evicts (the caches are dropped)
        s2 = np.clip(s + rng.normal(scale=0.05, size=3), OBS_LO, OBS_HI)
        a2, v = mem.greedy_action(s2)
        np.testing.assert_allclose(v, _oracle(mem, s2, a2)[0][0], rtol=1e-10)
        res = mem.update(s, a, mem.predict(s2, a2)[0])
        assert res.inserted and res.evicted_index >= 0
        s, a = s2, a2
    assert mem.n_instances == 600


@pytest.mark.parametrize("cfg", [{}, {"smoother": "lwr"}, {"kernel": "epanechnikov"}])
def test_fused_sarsa_step_equals_the_three_calls(cfg):
    mem, rng = _memory(2000, seed=7, **cfg)
    twin = pickle.loads(pickle.dumps(mem))
    noise = rng.normal(scale=0.2, size=(60, 1))
    s = rng.uniform(OBS_LO, OBS_HI)
    a = np.array([0.1])
    for i in range(60):
        s2 = np.clip(s + rng.normal(scale=0.05, size=3), OBS_LO, OBS_HI)
        r, term = float(-s2 @ s2), i % 25 == 24
        a_f, res_f = mem.sarsa_step(s, a, r, s2, term, 0.95, lambda g, i=i: g + noise[i])
        if term:
            res_t = twin.update(s, a, r)
            a_t = None
        else:
            a_t = np.clip(twin.greedy_action(s2)[0] + noise[i], ACT_LO, ACT_HI)
            res_t = twin.update(s, a, r + 0.95 * twin.predict(s2, a_t)[0])
        assert (a_f is None) == (a_t is None)
        if a_t is not None:
            np.testing.assert_array_equal(a_f, a_t)
        assert res_f.prediction == res_t.prediction and res_f.td_error == res_t.td_error
        np.testing.assert_array_equal(res_f.indices, res_t.indices)
        np.testing.assert_array_equal(res_f.delta_q, res_t.delta_q)
        assert res_f.inserted == res_t.inserted and res_f.new_index == res_t.new_index
        if term:
            s, a = rng.uniform(OBS_LO, OBS_HI), np.array([0.0])
        else:
            s, a = s2, a_f
    np.testing.assert_array_equal(mem.values_, twin.values_)
    with pytest.raises(ValueError, match="gamma"):
        mem.sarsa_step(s, a, 0.0, s, False, 1.5)


def test_probe_tree_replays_the_sequential_refinement():
    rng = np.random.default_rng(11)
    for steps in (1, 2, 3, TREE_MAX_STEPS, TREE_MAX_STEPS + 2):
        for _ in range(20):
            c, w = rng.uniform(-0.2, 1.2), rng.uniform(0.02, 0.5)

            def q(u, c=c, w=w):
                return -np.abs(u - c) ** 1.5 / w + 0.01 * np.sin(40 * u)

            grid = np.linspace(0.0, 1.0, 11)
            calls = []

            def evaluate(u, q=q, calls=calls):
                calls.append(u.size)
                return q(u)

            u, v = search_scalar(evaluate, grid, 11, steps)
            act, val = greedy_actions(lambda _o, a, q=q: q(a[:, 0]), np.zeros((1, 1)), [0.0],
                                      [1.0], n_grid=11, grad_steps=steps, grid=grid[:, None])
            assert u == act[0, 0] and v == val[0]  # the same arithmetic: bit-equal
            if steps <= TREE_MAX_STEPS:
                assert len(calls) == 2  # the grid, then every probe at once
    pos = np.array(probe_positions(0.5, 0.025, 3))
    assert pos.size == np.unique(pos).size <= 2 + 6 + 18
    # the positions three steps can reach: u0 + j·h/4 for |j| ≤ 12 (up to rounding)
    assert np.allclose((pos - 0.5) / 0.00625, np.round((pos - 0.5) / 0.00625), atol=1e-9)
    assert np.isclose(pos, 0.5 - 0.075).any() and np.isclose(pos, 0.5 + 0.00625).any()


def test_batched_search_equals_single_searches():
    mem, rng = _memory(4000, seed=3)
    obs = rng.uniform(OBS_LO, OBS_HI, size=(12, 3))
    acts, vals = mem.greedy_action(obs)  # the batched (dense) path
    for i in range(12):
        a_i, v_i = mem.greedy_action(obs[i])  # one candidate set, windowed
        np.testing.assert_allclose(a_i, acts[i], atol=1e-12)
        np.testing.assert_allclose(v_i, vals[i], rtol=1e-12)
        np.testing.assert_allclose(v_i, _oracle(mem, obs[i], a_i)[0][0], rtol=1e-10)


@pytest.mark.parametrize("kernel", ["gaussian", "exponential"])
def test_too_small_candidate_sets_and_ties_fall_back_to_exact_answers(kernel):
    """The Gaussian's search is compiled (exact k-nearest per evaluated action); the other
    kernels' searches use candidate sets, which must fall back where they cannot prove a
    row exact."""
    rng = np.random.default_rng(9)
    mem = InstanceQ(OBS_LO, OBS_HI, ACT_LO, ACT_HI, rng=0, kernel=kernel)
    dense_s = np.array([0.0, 0.0, 2.5])
    pts = [np.column_stack([dense_s + rng.normal(scale=0.02, size=(3000, 3)) * (OBS_HI - OBS_LO),
                            rng.uniform(-1, 1, 3000)]),
           np.column_stack([rng.uniform(OBS_LO, OBS_HI, size=(300, 3)), rng.uniform(-1, 1, 300)])]
    # exact duplicates: ties at the k-th place wherever they are the k-th neighbour
    dup = np.column_stack([np.tile([0.6, 1.2, 4.0], (30, 1)), np.repeat(rng.uniform(-1, 1, 10), 3)])
    psi = np.vstack([*pts, dup])
    mem.add_instances(psi, np.cos(2 * psi[:, 1]) + psi[:, 3])
    for obs in (dense_s, np.array([0.7, 1.3, 4.1]), np.array([0.6, 1.2, 4.0]), dense_s,
                np.array([-0.9, 1.9, 0.2])):
        before = mem.n_fallback_
        a, v = mem.greedy_action(obs)  # the last search sized this set for a denser region
        np.testing.assert_allclose(v, _oracle(mem, obs, a)[0][0], rtol=1e-10)
        for act in np.linspace(-1, 1, 7):
            np.testing.assert_allclose(mem.predict(obs, [act]), _oracle(mem, obs, [act])[0],
                                       rtol=1e-10)
        assert mem.n_fallback_ >= before
    if kernel != "gaussian":
        assert mem.n_fallback_ > 0  # the tie rows were redone by the ψ query


def test_searches_do_not_depend_on_what_was_searched_before():
    # many instances share the states (±0.5, 0, 2) exactly (ties among the nearest states),
    # and searches come back to them after insertions: a warm memory (cached candidate and
    # neighbour sets, refreshed) and a cold one (unpickled: caches dropped) answer alike
    starts = np.array([[0.5, 0.0, 2.0], [-0.5, 0.0, 2.0]])
    for seed in range(6):
        rng = np.random.default_rng(seed)
        mem, _ = _memory(1500, seed=seed)
        mem.add_instances(np.column_stack([np.repeat(starts, 40, axis=0),
                                           rng.uniform(-1, 1, 80)]), rng.normal(size=80))
        for r in range(30):
            obs = starts[r % 2] if r % 3 else rng.uniform(OBS_LO, OBS_HI)
            mem.greedy_action(obs)
            mem.update(obs + rng.normal(scale=0.01, size=3), rng.uniform(-1, 1, 1),
                       float(rng.normal()), insert="always")
        fresh = pickle.loads(pickle.dumps(mem))
        for r in range(30):
            obs = starts[r % 2] if r % 3 else rng.uniform(OBS_LO, OBS_HI)
            a_w, v_w = mem.greedy_action(obs)
            a_f, v_f = fresh.greedy_action(obs)
            np.testing.assert_array_equal(a_w, a_f)
            assert v_w == v_f
            assert mem.predict(obs, [0.3])[0] == fresh.predict(obs, [0.3])[0]
            for m in (mem, fresh):
                m.update(obs + 0.01, a_w, 0.5, insert="always")
