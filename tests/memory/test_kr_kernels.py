"""The compiled kernel-regression kernels equal the brute-force oracle and InstanceQ.

Memories are filled the way an agent fills one (dense where its trajectories go: a random
walk of SARSA-like updates with novelty insertion). The neighbour queries themselves are the
compiled index's, tested against brute force in ``test_forest.py``.
"""

from __future__ import annotations

import numpy as np
import pytest

from lazyrl.memory import InstanceQ, brute_force_knn
from lazyrl.memory import kr_kernels as K
from lazyrl.memory.forest import Forest

OBS_LO, OBS_HI = np.array([-1.0, -2.0]), np.array([1.0, 2.0])
ACT_LO, ACT_HI = np.array([-1.0]), np.array([1.0])


def _walked_memory(steps: int, seed: int) -> tuple[InstanceQ, np.random.Generator]:
    """A memory filled by updates along a random walk (clustered, as a learner's is)."""
    rng = np.random.default_rng(seed)
    mem = InstanceQ(OBS_LO, OBS_HI, ACT_LO, ACT_HI, rng=seed, epsilon=0.01)
    s = np.zeros(2)
    for _ in range(steps):
        s = np.clip(s + rng.normal(scale=0.05, size=2) * (OBS_HI - OBS_LO), OBS_LO, OBS_HI)
        a = rng.uniform(-1.0, 1.0, size=1)
        mem.update(s, a, float(-(s @ s) - 0.1 * a[0] ** 2 + rng.normal(scale=0.1)))
    return mem, rng


def _buffers(m: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    return np.empty(m, np.int64), np.empty(m), np.empty(m)


def test_predict_and_td_update_equal_instance_q():
    mem, rng = _walked_memory(1500, seed=3)
    fa, n = mem.store.psi.kernel_args(), mem.store.psi.size
    ninv = -1.0 / mem.tau**2
    for _ in range(60):
        s = rng.uniform(OBS_LO, OBS_HI) * 0.5
        a = rng.uniform(-1.0, 1.0, size=1)
        z = mem.scaler.transform(np.concatenate([s, a])[None])[0]
        v, c = K.kr_predict(fa, mem.store.values, z, mem.k, mem._r2, ninv, mem.q0, *_buffers(mem.k))
        assert abs(v - float(np.ravel(mem.predict(s, a))[0])) <= 1e-12
        values = mem.store.values.copy()
        ids, d2, g = _buffers(mem.k)
        dq = np.empty(mem.k)
        pred, c, near2 = K.kr_td_update(fa, values, z, 0.7, mem.alpha, mem.k, mem._r2, ninv,
                                        mem.q0, ids, d2, g, dq)
        res = mem.update(s, a, 0.7, insert="never")
        assert abs(pred - res.prediction) <= 1e-12
        order = np.argsort(res.indices)
        np.testing.assert_array_equal(np.sort(ids[:c][g[:c] != 0]), res.indices[order])
        np.testing.assert_allclose(values[: n], mem.store.values[: n], rtol=0, atol=1e-12)
        if c:
            assert near2 == d2[:c].min()


def test_td_update_equals_a_looped_numpy_oracle():
    rng = np.random.default_rng(5)
    pts = np.vstack([rng.normal(0.5, 0.05, size=(400, 3)), rng.uniform(size=(100, 3))])
    index = Forest(3)
    index.add_batch(pts[:300])
    for p in pts[300:]:
        index.add(p)  # trees and a buffer
    values = rng.normal(size=len(pts))
    tau, k, r2, q0, alpha = 0.1, 20, 0.09, 0.25, 0.8
    for z in rng.normal(0.5, 0.08, size=(25, 3)):
        ref_ids, ref_d2 = brute_force_knn(pts, z, k, np.sqrt(r2))
        keep = ref_ids[0] >= 0
        nb, d2 = ref_ids[0, keep], ref_d2[0, keep]
        order = np.argsort(nb)
        nb, d2 = nb[order], d2[order]
        w = [np.exp(x * (-1.0 / tau**2)) for x in d2]
        total = max(sum(w), 1e-300)
        g = [x / total for x in w]
        pred = sum(gi * (values[i] - q0) for gi, i in zip(g, nb, strict=True)) + q0
        expected = values.copy()
        for gi, i in zip(g, nb, strict=True):
            expected[i] += alpha * (1.0 - pred) * gi
        got = values.copy()
        ids, dd, gg = _buffers(k)
        p, c, _ = K.kr_td_update(index.kernel_args(), got, z, 1.0, alpha, k, r2,
                                 -1.0 / tau**2, q0, ids, dd, gg, np.empty(k))
        assert c == nb.size and abs(p - pred) <= 1e-12
        np.testing.assert_allclose(got, expected, rtol=0, atol=1e-12)
        values = got


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_greedy_scalar_equals_instance_q_greedy_action(seed):
    mem, rng = _walked_memory(1200, seed=seed)
    grid_u = np.ascontiguousarray(mem._grid_u[:, 0])
    for _ in range(40):
        s = rng.uniform(OBS_LO, OBS_HI) * 0.6
        zs = mem._obs_scaler.transform(s[None])[0]
        extra = mem._act_scaler.transform(rng.uniform(-1, 1, size=(2, 1)))[:, 0]
        st = mem.store
        u, v = K.greedy_scalar(st.psi_args(), st.state_args(), st.psi_rows, st.values, zs,
                               grid_u, extra, mem.n_extra, mem.grad_steps, mem.k,
                               mem._r2, -1.0 / mem.tau**2, mem.q0)
        a_ref, v_ref = mem.greedy_action(s, extra_candidates=mem._act_scaler.inverse_transform(
            extra[:, None]))
        assert abs(v - v_ref) <= 1e-12
        assert abs(mem._act_scaler.low[0] + u * 2.0 - float(a_ref[0])) <= 1e-12


def test_the_compiled_cheap_action_equals_the_numpy_one():
    mem, rng = _walked_memory(1500, seed=4)
    s = np.vstack([rng.uniform(OBS_LO, OBS_HI, size=(60, 2)) * 0.7,
                   [[50.0, 50.0]]])  # a state with no neighbour gets the box centre
    np.testing.assert_allclose(mem.cheap_action(s), mem.search.cheap_numpy(s), rtol=0, atol=1e-12)
    assert mem.cheap_action(s)[-1, 0] == 0.0
