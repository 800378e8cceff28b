"""``lazyrl bench learned``: memories filled by learning, the naive numpy baseline that
matches the memory, and the picture (no speed is asserted: that is the benchmark's job)."""

from __future__ import annotations

import numpy as np

from lazyrl.bench import learned
from lazyrl.memory import InstanceQ


def test_the_naive_path_searches_and_learns_as_the_memory_does():
    rng = np.random.default_rng(0)
    mem = InstanceQ(np.zeros(2), np.ones(2), np.zeros(1), np.ones(1), rng=0, epsilon=0.01)
    s = np.full(2, 0.5)
    for _ in range(400):  # a walk: dense where it went
        s = np.clip(s + rng.normal(scale=0.03, size=2), 0, 1)
        mem.update(s, rng.random(1), float(-(s @ s)))
    naive = learned.NaiveKR(mem)
    for s in rng.random((15, 2)):
        zs = mem._obs_scaler.transform(s[None])[0]
        u, v = naive.greedy(zs)
        a, v_mem = mem.greedy_action(s)
        assert abs(v - float(v_mem)) <= 1e-12 and abs(u - float(a[0])) <= 1e-12
    z = mem.scaler.transform(np.array([[0.4, 0.6, 0.3]]))[0]
    before = naive.value(z)[0]
    naive.step(z, before + 1.0)
    mem.update([0.4, 0.6], [0.3], before + 1.0)
    assert abs(naive.value(z)[0] - float(mem.predict([0.4, 0.6], [0.3])[0])) <= 1e-12


def test_learned_rows_and_the_plot(tmp_path, monkeypatch):
    monkeypatch.setattr(learned, "REPLAY", 40)
    rows = learned._learned_rows("lazyrl/CartCentering-v0", (150, 300), naive=True)
    assert [r["n"] >= size for r, size in zip(rows, (150, 300), strict=True)] == [True, True]
    assert all(r["step_us"] > 0 and r["naive_us"] > 0 for r in rows)
    assert all(r["max_value_diff"] <= 1e-12 for r in rows)
    rows += learned._uniform_rows((500,), naive=True)
    path = learned.plot(rows, tmp_path / "steps.png")
    assert path.stat().st_size > 10_000


def test_the_forest_bench_compares_with_scipy_and_brute_force():
    from lazyrl.bench import forest

    rows = forest._rows_for("clustered", 3, 3000, True, np.random.default_rng(0))
    assert [r["method"] for r in rows] == ["forest", "scipy-cKDTree", "brute-numpy"]
    assert all(r["knn_us"] > 0 and r["b32_us"] > 0 for r in rows)
    assert rows[0]["kernel_us"] > 0 and rows[0]["ins_us"] > 0
