"""``lazyrl bench memory``: speed of the instance memory against brute-force numpy.

For memories of n instances of 4-D ψ (3 state + 1 action coordinates, uniform in the unit
box, built with one batched insertion), measured in one run:

* single query: one ``InstanceQ.predict`` (ψ-index k-nearest + kernel regression), and the
  same prediction by brute force in numpy (all n distances, ``argpartition``, kernel weights);
* batched query: ``predict`` of 1000 pairs in one call, per pair, and the brute-force batch;
* greedy: one ``greedy_action`` (21-action grid plus 5 neighbours' actions, 3 refinement
  steps), at a state not searched before;
* SARSA step: what an agent does per real step (``greedy_action(s')``,
  ``predict(s', a')`` for the target, ``update(s, a, target)`` with novelty insertion), along
  a random-walk trajectory so that consecutive states are close, as in a real episode; the
  memory grows by the insertions and the tree builds they trigger are included; then the same
  steps through the fused ``InstanceQ.sarsa_step``; wall clock and CPU time;
* insert: one insertion into both indexes (ψ and state), amortised over enough insertions
  to include the trees' merges; and the time of one full rebuild of both indexes.

Targets: a SARSA step ≤ 100 µs at 10k instances and ≤ 2× that at 1M.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from lazyrl.bench._common import timeit
from lazyrl.memory.learning import store
from lazyrl.memory.qfunction import InstanceQ

DIM_S, DIM_A = 3, 1
SIZES = (1_000, 10_000, 100_000, 1_000_000)
QUICK_SIZES = (1_000, 10_000)
TARGET_10K_US = 100.0


def _memory(n: int, rng: np.random.Generator) -> tuple[InstanceQ, float]:
    mem = InstanceQ(np.zeros(DIM_S), np.ones(DIM_S), np.zeros(DIM_A), np.ones(DIM_A), rng=rng)
    psi = rng.random((n, DIM_S + DIM_A))
    t0 = time.perf_counter()
    mem.add_instances(psi, np.sin(6 * psi[:, 0]) + psi[:, 3] * (1 - psi[:, 3]))
    return mem, time.perf_counter() - t0


def _brute_predict(points: np.ndarray, values: np.ndarray, q: np.ndarray, k: int,
                   r2: float, tau: float) -> np.ndarray:
    """Brute-force KR in numpy: all distances (BLAS), the k nearest within the radius."""
    sq = np.einsum("ij,ij->i", points, points)
    d2 = sq[None, :] - 2.0 * (q @ points.T) + np.einsum("ij,ij->i", q, q)[:, None]
    idx = np.argpartition(d2, k - 1, axis=1)[:, :k]
    dk = np.take_along_axis(d2, idx, axis=1)
    w = np.where(dk <= r2, np.exp(-np.maximum(dk, 0.0) / tau**2), 0.0)
    tot = w.sum(axis=1)
    return np.where(tot > 0, (w * values[idx]).sum(axis=1) / np.where(tot > 0, tot, 1), 0.0)


def _us(seconds: float) -> float:
    return round(seconds * 1e6, 1)


def _sarsa_steps(mem: InstanceQ, steps: int, rng: np.random.Generator,
                 fused: bool = False) -> tuple[float, float, float]:
    """Mean seconds per SARSA step along a random walk (wall clock, and this process's CPU
    time, which other load on a shared machine inflates less), and the share of steps that
    inserted. ``fused``: one :meth:`InstanceQ.sarsa_step` call per step."""
    s = rng.random(DIM_S)
    a = rng.random(DIM_A)
    mem.greedy_action(s)
    inserted = 0
    noise_s = rng.normal(scale=0.02, size=(steps, DIM_S))
    noise_a = rng.normal(scale=0.1, size=(steps, DIM_A))
    t0, c0 = time.perf_counter(), time.process_time()
    for i in range(steps):
        s2 = np.clip(s + noise_s[i], 0.0, 1.0)
        r = -float(s2 @ s2)
        if fused:
            a_next, res = mem.sarsa_step(s, a, r, s2, False, 0.99,
                                         lambda g, i=i: g + noise_a[i])  # clipped by the memory
            assert a_next is not None  # not terminal
            a2 = a_next
            inserted += res.inserted
        else:
            a2, _ = mem.greedy_action(s2)
            a2 = np.clip(a2 + noise_a[i], 0.0, 1.0)
            target = r + 0.99 * float(mem.predict(s2, a2)[0])
            inserted += mem.update(s, a, target).inserted
        s, a = s2, a2
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    return wall / steps, cpu / steps, inserted / steps


def _insert_cost(mem: InstanceQ, count: int, rng: np.random.Generator) -> tuple[float, float]:
    """Amortised seconds per insertion into both indexes, and one rebuild's seconds."""
    z = rng.random((count, DIM_S + DIM_A))
    none = np.zeros(0, dtype=np.int64)
    t0 = time.perf_counter()
    for i in range(count):
        store(mem, z[i], 0.0, protect=none)
    per = (time.perf_counter() - t0) / count
    t0 = time.perf_counter()
    mem.store.rebuild()  # everything into one tree per index (inserts merge smaller trees)
    return per, time.perf_counter() - t0


def _row(n: int, quick: bool, rng: np.random.Generator) -> dict[str, Any]:
    mem, build_s = _memory(n, rng)
    k, r2, tau = mem.k, (mem.radius * mem.tau) ** 2, mem.tau
    q = rng.random((1000, DIM_S + DIM_A))
    # views: nothing changes the memory until the brute-force reference is done with them
    pts, vals = mem.points_, mem.values_
    state = {"i": 0}

    def single() -> None:
        i = state["i"] = (state["i"] + 1) % 1000
        mem.search.forget_balls()
        mem.predict(q[i, :DIM_S], q[i, DIM_S:])

    def greedy() -> None:
        i = state["i"] = (state["i"] + 1) % 1000
        mem.search.forget_balls()
        mem.greedy_action(q[i, :DIM_S])

    reps = 3 if quick else 5
    t_single = timeit(single, repeat=reps, number=200 if quick else 500).best
    t_batch = timeit(lambda: mem.predict(q[:, :DIM_S], q[:, DIM_S:]), repeat=reps).best / 1000
    t_greedy = timeit(greedy, repeat=reps, number=100 if quick else 300).best
    n_brute = max(1, min(1000, 2_000_000 // n))  # keep the brute-force batch ≤ ~64 MB
    t_bsingle = timeit(lambda: _brute_predict(pts, vals, q[:1], k, r2, tau), repeat=reps,
                       number=max(1, min(200, 20_000_000 // n))).best
    t_bbatch = timeit(lambda: _brute_predict(pts, vals, q[:n_brute], k, r2, tau),
                      repeat=reps).best / n_brute
    # correctness beside speed: the memory's prediction equals the brute-force one
    # (in batches of n_brute: 50 queries at once over 1M points held 760 MB of distances)
    check = max(float(np.max(np.abs(mem.predict(q[j:j + n_brute, :DIM_S],
                                                q[j:j + n_brute, DIM_S:])
                                    - _brute_predict(pts, vals, q[j:j + n_brute], k, r2, tau))))
                for j in range(0, 50, n_brute))
    threshold = mem.store.psi.batch_threshold
    steps = 300 if quick else max(2000, 2 * threshold)
    t_step, c_step, ins_rate = _sarsa_steps(mem, steps, rng)
    t_fused, c_fused, _ = _sarsa_steps(mem, steps, rng, fused=True)
    t_ins, t_rebuild = _insert_cost(mem, 200 if quick else max(1000, 2 * threshold), rng)
    return {
        "n": n,
        "build_s": round(build_s, 3),
        "single_us": _us(t_single),
        "single_brute_us": _us(t_bsingle),
        "batch_us_per_query": _us(t_batch),
        "batch_brute_us_per_query": _us(t_bbatch),
        "greedy_us": _us(t_greedy),
        "sarsa_step_us": _us(t_step),
        "sarsa_step_cpu_us": _us(c_step),
        "sarsa_fused_us": _us(t_fused),
        "sarsa_fused_cpu_us": _us(c_fused),
        "sarsa_steps": steps,
        "insert_rate": round(ins_rate, 3),
        "insert_us": _us(t_ins),
        "rebuild_ms": round(t_rebuild * 1e3, 1),
        "rebuild_every": threshold,
        "max_abs_diff_vs_brute": float(f"{check:.1e}"),
    }


def run(quick: bool = False) -> dict[str, Any]:
    """Run the memory benchmark; ``quick`` uses 1k and 10k instances and fewer repeats."""
    rng = np.random.default_rng(0)
    rows = [_row(n, quick, rng) for n in (QUICK_SIZES if quick else SIZES)]
    by_n = {r["n"]: r for r in rows}
    notes = [
        "psi is 4-D (3 state + 1 action), uniform in the unit box; the defaults of "
        "docs/domains.md §6.2 (KR, Gaussian, tau=0.1, k=20 within 3 tau, 21-action grid + "
        "5 neighbours' actions + 3 refinement steps)",
        "sarsa_step = greedy_action(s') + predict(s', a') + update(s, a, target) with novelty "
        "insertion, along a random walk; tree builds triggered by its insertions are included; "
        "sarsa_fused = the same per step in one InstanceQ.sarsa_step call; *_cpu_us = this "
        "process's CPU time (less inflated by other load than wall clock)",
        "insert: amortised over enough insertions to include the trees' merges; rebuild_ms: one "
        "full rebuild of both indexes (inserts no longer wait for one)",
        "brute force: numpy distances to all n points by BLAS, argpartition, kernel regression",
        "times are the best of several repeats (wall clock); other load on the machine "
        "inflates them",
    ]
    if 10_000 in by_n:
        t10 = by_n[10_000]["sarsa_step_us"]
        notes.append(f"target sarsa_step <= {TARGET_10K_US:.0f} us at 10k: "
                     f"{'met' if t10 <= TARGET_10K_US else 'missed'} ({t10} us)")
        if 1_000_000 in by_n:
            t1m = by_n[1_000_000]["sarsa_step_us"]
            notes.append(f"target sarsa_step(1M) <= 2 x sarsa_step(10k): "
                         f"{'met' if t1m <= 2 * t10 else 'missed'} ({t1m} vs {t10} us)")
    return {"name": "memory", "rows": rows, "notes": notes}
