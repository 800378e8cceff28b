"""InstanceQ against independent oracles: brute-force smoother, TD update, insertion rules,
greedy and cheap actions, memory cap, persistence."""

from __future__ import annotations

import pickle

import numpy as np
import pytest

from lazyrl.memory import InstanceQ, brute_force_knn
from lazyrl.memory.kernels import gaussian

OBS_LO, OBS_HI = np.array([-1.0, -2.0, 0.0]), np.array([1.0, 2.0, 5.0])
ACT_LO, ACT_HI = np.array([-1.0]), np.array([1.0])


def _memory(n=2000, seed=0, **kw):
    rng = np.random.default_rng(seed)
    mem = InstanceQ(OBS_LO, OBS_HI, ACT_LO, ACT_HI, rng=seed, **kw)
    psi = np.column_stack([rng.uniform(OBS_LO, OBS_HI, size=(n, 3)), rng.uniform(-1, 1, n)])
    mem.add_instances(psi, np.sin(3 * psi[:, 0]) + psi[:, 3] - psi[:, 3] ** 2)
    return mem, rng


def _oracle_kr(mem, obs, act):
    """Brute-force kernel regression straight from points_ and values_."""
    z = mem.scaler.transform(np.column_stack([np.atleast_2d(obs), np.atleast_2d(act)]))
    ids, d2 = brute_force_knn(mem.points_, z, mem.k, mem.radius * mem.tau)
    w = np.where(ids >= 0, gaussian(np.sqrt(d2), mem.tau), 0.0)
    tot = w.sum(axis=1)
    num = (w * np.where(ids >= 0, mem.values_[ids], 0.0)).sum(axis=1)
    return np.where(tot > 0, num / np.where(tot > 0, tot, 1), mem.q0)


def test_predict_equals_brute_force_kr_and_prior_where_empty():
    mem, rng = _memory(q0=3.5)
    obs = rng.uniform(OBS_LO, OBS_HI, size=(40, 3))
    act = rng.uniform(-1, 1, size=(40, 1))
    np.testing.assert_allclose(mem.predict(obs, act), _oracle_kr(mem, obs, act), rtol=1e-10)
    far = InstanceQ(OBS_LO, OBS_HI, ACT_LO, ACT_HI, q0=3.5)
    assert far.predict(obs[:3], act[:3]).tolist() == [3.5] * 3


def test_dprediction_dq_equals_g_by_finite_differences():
    mem, rng = _memory(smoother="lwr")
    obs, act = rng.uniform(OBS_LO, OBS_HI, size=3), rng.uniform(-1, 1, size=1)
    ids, g = mem.smooth(obs, act)
    base = mem.predict(obs, act)[0]
    for j in range(ids.shape[1]):
        if ids[0, j] < 0:
            continue
        mem.values_[ids[0, j]] += 1e-3
        np.testing.assert_allclose((mem.predict(obs, act)[0] - base) / 1e-3, g[0, j],
                                   rtol=1e-5, atol=1e-9)
        mem.values_[ids[0, j]] -= 1e-3
    assert np.isclose(g.sum(), 1.0)


def test_update_moves_neighbours_by_alpha_delta_g_and_reports_changes():
    mem, rng = _memory(alpha=0.5, epsilon=1e9, min_distance=0.0)  # no insertion
    obs, act = rng.uniform(OBS_LO, OBS_HI, size=3), np.array([0.2])
    ids, g = mem.smooth(obs, act)
    before = mem.values_.copy()
    pred = mem.predict(obs, act)[0]
    res = mem.update(obs, act, pred + 2.0)
    assert res.prediction == pytest.approx(pred) and res.td_error == pytest.approx(2.0)
    expected = before.copy()
    valid = ids[0] >= 0
    expected[ids[0][valid]] += 0.5 * 2.0 * g[0][valid]
    np.testing.assert_allclose(mem.values_[: before.size], expected, rtol=1e-12)
    order = np.argsort(res.indices)
    nz = valid & (g[0] != 0)
    np.testing.assert_array_equal(res.indices[order], np.sort(ids[0][nz]))
    np.testing.assert_allclose(res.delta_q[order], (0.5 * 2.0 * g[0][nz])[np.argsort(ids[0][nz])])
    assert not res.inserted and res.new_index == -1


def test_novelty_insertion_rules():
    mem, rng = _memory(epsilon=0.1)
    obs, act = rng.uniform(OBS_LO, OBS_HI, size=3), np.array([0.0])
    pred = mem.predict(obs, act)[0]
    n0 = mem.n_instances
    # a neighbour lies within 0.5τ? make sure by inserting the exact point first
    mem.add_instances(np.concatenate([obs, act])[None], [pred])
    assert not mem.update(obs, act, pred + 0.05).inserted  # |δ| < ε and a close neighbour
    res = mem.update(obs, act, pred + 5.0)  # |δ| > ε
    assert res.inserted and mem.n_instances == n0 + 2
    assert mem.values_[res.new_index] == pytest.approx(pred + 5.0)
    assert res.indices[-1] == res.new_index
    empty = InstanceQ(OBS_LO, OBS_HI, ACT_LO, ACT_HI, epsilon=1e9)
    assert empty.update(obs, act, 1.0).inserted  # no neighbour within min_distance
    assert not empty.update(obs, act, 1.0, insert="if_no_neighbour").inserted
    assert not empty.update(obs + 1.0, act, 1.0, insert="never").inserted
    assert empty.update(obs, act, 1.0, insert="always").inserted
    with pytest.raises(ValueError, match="insert must be"):
        empty.update(obs, act, 1.0, insert="sometimes")


def test_new_instance_delta_q_is_target_minus_prediction_after_update():
    mem, rng = _memory(epsilon=0.0)
    obs, act = rng.uniform(OBS_LO, OBS_HI, size=3), np.array([0.4])
    twin = pickle.loads(pickle.dumps(mem))
    res = mem.update(obs, act, 7.0)
    twin.update(obs, act, 7.0, insert="never")
    after = twin.predict(obs, act)[0]
    assert res.inserted
    assert res.delta_q[-1] == pytest.approx(7.0 - after, rel=1e-10)


def test_greedy_value_and_later_predictions_equal_brute_force():
    mem, rng = _memory(n=3000)
    for _ in range(20):
        obs = rng.uniform(OBS_LO, OBS_HI, size=3)
        a, v = mem.greedy_action(obs)  # evaluated from the state's candidate set
        np.testing.assert_allclose(v, _oracle_kr(mem, obs, a)[0], rtol=1e-10)
        for act in rng.uniform(-1, 1, size=(5, 1)):  # single predictions reuse that set
            np.testing.assert_allclose(mem.predict(obs, act), _oracle_kr(mem, obs, act),
                                       rtol=1e-10)
    assert mem.n_local_ > 0


def test_candidate_sets_stay_exact_across_insertions():
    mem, rng = _memory(n=500, epsilon=0.0)
    obs = rng.uniform(OBS_LO, OBS_HI, size=3)
    mem.greedy_action(obs)
    for _ in range(30):  # insert right next to the searched state
        a = rng.uniform(-1, 1, size=1)
        mem.update(obs + rng.normal(scale=0.01, size=3), a, float(rng.normal()))
    for act in rng.uniform(-1, 1, size=(10, 1)):
        np.testing.assert_allclose(mem.predict(obs, act), _oracle_kr(mem, obs, act),
                                   rtol=1e-10)
    a, v = mem.greedy_action(obs)
    np.testing.assert_allclose(v, _oracle_kr(mem, obs, a)[0], rtol=1e-10)


def test_single_predictions_stay_exact_across_insertions():
    mem, rng = _memory(n=500, epsilon=0.0)
    obs, act = rng.uniform(OBS_LO, OBS_HI, size=3), np.array([0.3])
    for _ in range(40):
        mem.predict(obs, act)
        # insert right next to the cached ψ (and sometimes far from it)
        near = rng.random() < 0.5
        s_new = obs + rng.normal(scale=0.01 if near else 1.0, size=3)
        mem.update(s_new, act + rng.normal(scale=0.02, size=1), float(rng.normal()))
        np.testing.assert_allclose(mem.predict(obs, act), _oracle_kr(mem, obs, act),
                                   rtol=1e-10)


def test_greedy_action_finds_the_maximum_of_a_known_q():
    rng = np.random.default_rng(1)
    mem = InstanceQ(OBS_LO, OBS_HI, ACT_LO, ACT_HI, tau=0.05)
    s = np.column_stack([rng.uniform(OBS_LO, OBS_HI, size=(20000, 3))])
    a = rng.uniform(-1, 1, size=20000)
    best = lambda obs: np.clip(0.8 * np.atleast_2d(obs)[:, 0], -1, 1)  # noqa: E731
    mem.add_instances(np.column_stack([s, a]), -((a - best(s)) ** 2))
    obs = rng.uniform(OBS_LO, OBS_HI, size=(10, 3))
    acts, vals = mem.greedy_action(obs)
    assert acts.shape == (10, 1) and vals.shape == (10,)
    assert np.max(np.abs(acts[:, 0] - best(obs))) < 0.1
    # batched equals looped
    for i in range(10):
        a_i, v_i = mem.greedy_action(obs[i])
        assert a_i.shape == (1,)
        np.testing.assert_allclose(a_i, acts[i], atol=1e-12)
        np.testing.assert_allclose(v_i, vals[i], rtol=1e-12)
    np.testing.assert_allclose(mem.value(obs), vals)


def test_greedy_with_vector_actions_and_empty_memory():
    mem = InstanceQ([0.0], [1.0], [-1.0, -1.0], [1.0, 1.0], rng=0, q0=2.0)
    a, v = mem.greedy_action(np.array([0.5]))
    np.testing.assert_allclose(a, [0.0, 0.0])  # flat Q: the box centre
    assert v == 2.0
    rng = np.random.default_rng(2)
    s, act = rng.random((5000, 1)), rng.uniform(-1, 1, size=(5000, 2))
    target = np.array([0.5, -0.3])
    mem.add_instances(np.column_stack([s, act]), -((act - target) ** 2).sum(axis=1))
    a, _ = mem.greedy_action(np.array([0.5]))
    assert np.linalg.norm(a - target) < 0.15


def test_cheap_action_formula():
    mem, rng = _memory(n=1500)
    obs = rng.uniform(OBS_LO, OBS_HI, size=(6, 3))
    got = mem.cheap_action(obs)
    zs = mem.scaler.transform(np.column_stack([obs, np.zeros(6)]))[:, :3]
    for i in range(6):
        ids, _ = brute_force_knn(mem.points_[:, :3], zs[i], mem.k, mem.radius * mem.tau)
        ids = ids[0][ids[0] >= 0]
        d = np.sqrt(((mem.points_[ids, :3] - zs[i]) ** 2).sum(axis=1))
        q = mem.values_[ids]
        temp = q.std() if q.std() > 0 else 1.0
        wg = gaussian(d, mem.tau) * np.exp((q - q.max()) / temp)
        acts = mem.scaler.inverse_transform(mem.points_[ids])[:, 3]
        np.testing.assert_allclose(got[i, 0], (wg * acts).sum() / wg.sum(), rtol=1e-10)
    empty = InstanceQ(OBS_LO, OBS_HI, [0.0], [2.0])
    np.testing.assert_allclose(empty.cheap_action(obs[0]), [1.0])


def test_update_batch_simultaneous_semantics():
    mem, _ = _memory(epsilon=1e9)
    loop = pickle.loads(pickle.dumps(mem))
    # far-apart queries share no neighbour: equal to a loop of update
    obs = np.array([[-0.9, -1.8, 0.2], [0.9, 1.8, 4.8], [0.0, 0.0, 2.5]])
    act = np.array([[-0.9], [0.9], [0.0]])
    tg = np.array([1.0, -2.0, 0.5])
    res = mem.update_batch(obs, act, tg, insert="never")
    for i in range(3):
        r = loop.update(obs[i], act[i], tg[i], insert="never")
        assert r.td_error == pytest.approx(res.td_errors[i])
    np.testing.assert_allclose(mem.values_, loop.values_, rtol=1e-12)
    # within-batch duplicates are inserted once under "if_no_neighbour"
    empty = InstanceQ(OBS_LO, OBS_HI, ACT_LO, ACT_HI)
    rb = empty.update_batch(np.tile([0.0, 0.0, 1.0], (4, 1)), np.zeros((4, 1)), np.ones(4),
                            insert="if_no_neighbour")
    assert rb.inserted.tolist() == [True, False, False, False] and empty.n_instances == 1
    assert rb.new_indices[0] == 0 and rb.delta_q[-1] == pytest.approx(1.0)


@pytest.mark.parametrize("smoother", ["kr", "lwr"])
def test_rows_sharing_a_neighbour_move_it_by_their_mean_change_not_past_the_target(smoother):
    """Twenty rows at one ψ, target −1, α = 0.3, the instance there at 0: added up, their
    changes move it to −6 (six times past the target); averaged, it moves to −0.3, as one
    row would, and a loop of single updates moves it to −(1 − 0.7²⁰) — the same side."""
    def memory(mode: str) -> InstanceQ:
        mem = InstanceQ(OBS_LO, OBS_HI, ACT_LO, ACT_HI, smoother=smoother, k=1, alpha=0.3,
                        batch_update=mode)
        mem.add_instances([[0.5, 0.5, 0.5, 0.5]], [0.0])
        return mem

    obs, act = np.tile([0.5, 0.5, 0.5], (20, 1)), np.tile([0.5], (20, 1))  # the instance's ψ
    tg = -np.ones(20)
    summed, averaged, looped = memory("sum"), memory("mean"), memory("mean")
    summed.update_batch(obs, act, tg, insert="never")
    res = averaged.update_batch(obs, act, tg, insert="never")
    for i in range(20):
        looped.update(obs[i], act[i], tg[i], insert="never")
    assert summed.values_[0] == pytest.approx(-6.0)
    assert averaged.values_[0] == pytest.approx(-0.3)
    assert res.delta_q.tolist() == pytest.approx([-0.3])  # the reported change is the applied one
    assert looped.values_[0] == pytest.approx(-(1 - 0.7**20))
    with pytest.raises(ValueError, match="batch_update"):
        InstanceQ(OBS_LO, OBS_HI, ACT_LO, ACT_HI, batch_update="max")


@pytest.mark.parametrize(("mode", "stays"), [("averager", True), ("mean", False),
                                           ("sum", False)])
def test_only_the_averager_keeps_every_value_within_the_targets_range(mode, stays):
    """Planning-like rounds: 40 rows clustered around one ψ, targets in [−1, 0], over a
    memory whose values lie in [−1, 0]. Repeated rounds keep every value in [−1, 0] with the
    averager; the TD-error rules push instances out of it (an instance above its neighbours
    rises past its target)."""
    rng = np.random.default_rng(3)
    mem = InstanceQ(OBS_LO, OBS_HI, ACT_LO, ACT_HI, alpha=0.5, batch_update=mode)
    psi = np.column_stack([rng.uniform(-0.3, 0.3, 300), rng.uniform(-0.6, 0.6, 300),
                           rng.uniform(2.0, 3.0, 300), rng.uniform(-0.3, 0.3, 300)])
    mem.add_instances(psi, rng.uniform(-1.0, 0.0, 300))
    for _ in range(30):
        rows = psi[rng.integers(0, 300, 40)] + rng.normal(0.0, 0.02, (40, 4))
        mem.update_batch(rows[:, :3], np.clip(rows[:, 3:], -1, 1), rng.uniform(-1.0, 0.0, 40),
                         insert="never")
    inside = bool(np.all((mem.values_ >= -1.0 - 1e-12) & (mem.values_ <= 1e-12)))
    assert inside is stays, (mem.values_.min(), mem.values_.max())


def test_the_averager_needs_kernel_regression():
    with pytest.raises(ValueError, match="averager"):
        InstanceQ(OBS_LO, OBS_HI, ACT_LO, ACT_HI, smoother="lwr", batch_update="averager")


def test_the_batch_rule_changes_nothing_for_rows_that_share_no_neighbour():
    mem, _ = _memory(epsilon=1e9)
    mem.batch_update = "mean"
    twin = pickle.loads(pickle.dumps(mem))
    twin.batch_update = "sum"
    obs = np.array([[-0.9, -1.8, 0.2], [0.9, 1.8, 4.8], [0.0, 0.0, 2.5]])
    act = np.array([[-0.9], [0.9], [0.0]])
    tg = np.array([1.0, -2.0, 0.5])
    a = mem.update_batch(obs, act, tg, insert="never")
    b = twin.update_batch(obs, act, tg, insert="never")
    np.testing.assert_allclose(mem.values_, twin.values_, rtol=1e-12)
    np.testing.assert_allclose(a.delta_q, b.delta_q, rtol=1e-12)


def _batch_rows(seed: int, n: int = 12) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``n`` random (obs, action, target) rows inside the test memory's box."""
    rng = np.random.default_rng(seed)
    return (rng.uniform(OBS_LO, OBS_HI, (n, 3)), rng.uniform(ACT_LO, ACT_HI, (n, 1)),
            rng.normal(0.0, 1.0, n))


def test_update_batch_max_inserts_stores_the_first_rows_that_pass_and_nothing_else():
    mem, _ = _memory(epsilon=1e9)
    capped = pickle.loads(pickle.dumps(mem))
    obs, act, tg = _batch_rows(5)
    free = mem.update_batch(obs, act, tg, insert="if_no_neighbour")
    passing = np.flatnonzero(free.inserted)
    assert passing.size >= 3  # the test needs rows to cut
    got = capped.update_batch(obs, act, tg, insert="if_no_neighbour", max_inserts=2)
    np.testing.assert_array_equal(np.flatnonzero(got.inserted), passing[:2])
    assert capped.n_instances == mem.n_instances - (passing.size - 2)
    np.testing.assert_array_equal(got.td_errors, free.td_errors)  # the TD part is the same
    n = capped.n_instances
    none = capped.update_batch(obs, act, tg, insert="always", max_inserts=0)
    assert not none.inserted.any() and capped.n_instances == n
    with pytest.raises(ValueError, match="max_inserts"):
        capped.update_batch(obs, act, tg, max_inserts=-1)


def test_update_batch_with_given_neighbours_and_step_equals_the_plain_call():
    """What the prioritized planner hands over (``smooth_dense`` of the rows, a per-call
    ``alpha``) changes nothing but the cost; wrong shapes are refused and change nothing."""
    mem, _ = _memory(epsilon=1e9)
    plain = pickle.loads(pickle.dumps(mem))
    obs, act, tg = _batch_rows(4)
    nb = mem.smooth_dense(obs, act)
    assert nb[0].shape == nb[1].shape == nb[2].shape and nb[0].shape[0] == 12
    before = mem.values_.copy()
    with pytest.raises(ValueError, match="neighbours"):
        mem.update_batch(obs, act, tg, neighbours=(nb[0][:3], nb[1][:3], nb[2][:3]))
    np.testing.assert_array_equal(mem.values_, before)
    got = mem.update_batch(obs, act, tg, insert="if_no_neighbour", alpha=0.3, neighbours=nb)
    plain.alpha = 0.3
    ref = plain.update_batch(obs, act, tg, insert="if_no_neighbour")
    np.testing.assert_array_equal(got.td_errors, ref.td_errors)
    np.testing.assert_array_equal(got.inserted, ref.inserted)
    np.testing.assert_array_equal(mem.values_, plain.values_)
    assert mem.alpha != 0.3  # the memory's own step is untouched


def test_memory_cap_keeps_size_and_bounds_the_error():
    rng = np.random.default_rng(3)
    f = lambda x: np.sin(3 * x[:, 0]) * np.cos(2 * x[:, 1]) + x[:, 3]  # noqa: E731
    capped = InstanceQ(OBS_LO, OBS_HI, ACT_LO, ACT_HI, max_instances=400, epsilon=0.05,
                       alpha=1.0, rng=0)
    free = InstanceQ(OBS_LO, OBS_HI, ACT_LO, ACT_HI, epsilon=0.05, alpha=1.0, rng=0)
    psi = np.column_stack([rng.uniform(OBS_LO, OBS_HI, size=(3000, 3)), rng.uniform(-1, 1, 3000)])
    y = f(psi)
    for m in (capped, free):
        for x, t in zip(psi, y, strict=True):
            m.update(x[:3], x[3:], float(t))
    assert capped.n_instances == 400 and free.n_instances > 400
    test = np.column_stack([rng.uniform(OBS_LO, OBS_HI, size=(500, 3)), rng.uniform(-1, 1, 500)])
    err_c = np.sqrt(np.mean((capped.predict(test[:, :3], test[:, 3:]) - f(test)) ** 2))
    err_f = np.sqrt(np.mean((free.predict(test[:, :3], test[:, 3:]) - f(test)) ** 2))
    spread = np.std(f(test))
    assert err_c < 0.5 * spread  # still a useful fit
    assert err_c < 3.0 * err_f + 0.05


def test_pickle_and_state_dict_round_trip():
    mem, rng = _memory(n=800, smoother="lwr", kernel="exponential")
    for _ in range(20):
        mem.update(rng.uniform(OBS_LO, OBS_HI, size=3), rng.uniform(-1, 1, 1), 1.0)
    obs, act = rng.uniform(OBS_LO, OBS_HI, size=(20, 3)), rng.uniform(-1, 1, size=(20, 1))
    expected = mem.predict(obs, act)
    clone = pickle.loads(pickle.dumps(mem))
    np.testing.assert_allclose(clone.predict(obs, act), expected, rtol=1e-12)
    rebuilt = InstanceQ.from_state_dict(mem.state_dict())
    np.testing.assert_allclose(rebuilt.predict(obs, act), expected, rtol=1e-10)
    assert rebuilt.n_instances == mem.n_instances and rebuilt.smoother == "lwr"


def test_lwr_memory_reproduces_a_linear_q():
    rng = np.random.default_rng(7)
    mem = InstanceQ(OBS_LO, OBS_HI, ACT_LO, ACT_HI, smoother="lwr", ridge=0.0)
    psi = np.column_stack([rng.uniform(OBS_LO, OBS_HI, size=(3000, 3)), rng.uniform(-1, 1, 3000)])
    lin = lambda x: 1.0 + x @ np.array([0.5, -1.0, 0.2, 2.0])  # noqa: E731
    mem.add_instances(psi, lin(psi))
    q = np.column_stack([rng.uniform(-0.8, 0.8, size=(30, 1)), rng.uniform(-1.5, 1.5, (30, 1)),
                         rng.uniform(0.5, 4.5, (30, 1)), rng.uniform(-0.9, 0.9, (30, 1))])
    np.testing.assert_allclose(mem.predict(q[:, :3], q[:, 3:]), lin(q), rtol=1e-6, atol=1e-6)


def test_bad_arguments_raise():
    with pytest.raises(ValueError, match="smoother"):
        InstanceQ(OBS_LO, OBS_HI, ACT_LO, ACT_HI, smoother="gp")
    with pytest.raises(ValueError, match="kernel"):
        InstanceQ(OBS_LO, OBS_HI, ACT_LO, ACT_HI, kernel="box")
    with pytest.raises(ValueError, match="tau"):
        InstanceQ(OBS_LO, OBS_HI, ACT_LO, ACT_HI, tau=-1)
    with pytest.raises(ValueError, match="min_distance"):
        InstanceQ(OBS_LO, OBS_HI, ACT_LO, ACT_HI, min_distance=5.0)
    with pytest.raises(ValueError, match="finite"):
        InstanceQ(OBS_LO, [np.inf, 1, 1], ACT_LO, ACT_HI)
    mem = InstanceQ(OBS_LO, OBS_HI, ACT_LO, ACT_HI)
    with pytest.raises(ValueError, match="obs must be"):
        mem.predict(np.zeros(2), np.zeros(1))
    with pytest.raises(ValueError, match="target must be finite"):
        mem.update(np.zeros(3), np.zeros(1), np.nan)


def test_a_capped_memory_refuses_bulk_loads_past_its_cap():
    """add_instances and from_state_dict stored 1000 instances under a cap of 100."""
    rng = np.random.default_rng(11)
    psi = np.column_stack([rng.uniform(OBS_LO, OBS_HI, size=(1000, 3)),
                           rng.uniform(-1, 1, 1000)])
    capped = InstanceQ(OBS_LO, OBS_HI, ACT_LO, ACT_HI, max_instances=100)
    with pytest.raises(ValueError, match=r"adding 1000 instances to a memory holding 0 would "
                                         r"exceed its cap max_instances=100; add at most 100"):
        capped.add_instances(psi, np.zeros(1000))
    assert capped.n_instances == 0  # nothing stored
    capped.add_instances(psi[:60], np.zeros(60))
    with pytest.raises(ValueError, match=r"holding 60 would exceed .* add at most 40"):
        capped.add_instances(psi[60:101], np.zeros(41))
    capped.add_instances(psi[60:100], np.ones(40))  # up to the cap exactly
    assert capped.n_instances == 100
    # a state dict edited to hold more than its own cap is refused ...
    free = InstanceQ(OBS_LO, OBS_HI, ACT_LO, ACT_HI)
    free.add_instances(psi, np.zeros(1000))
    state = free.state_dict()
    state["config"]["max_instances"] = 100
    with pytest.raises(ValueError, match="exceed its cap max_instances=100"):
        InstanceQ.from_state_dict(state)
    # ... one written by a capped memory always loads
    again = InstanceQ.from_state_dict(capped.state_dict())
    assert again.n_instances == 100 and again.max_instances == 100
    with pytest.raises(ValueError, match="state must be a dict with 'config'"):
        InstanceQ.from_state_dict({"points": [], "values": []})
