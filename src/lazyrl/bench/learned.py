"""``lazyrl bench learned``: the kr-q real step on memories an agent filled by learning.

A memory an agent fills itself is dense where the agent goes, and there the cost of a
query depends on that density, not on a uniform box's (docs/design.md §8.5). This benchmark
lets ``kr-q`` learn a domain (seed 0) and, each time its memory passes a size, replays the
agent's own last transitions through the memory's real step,
``InstanceQ.sarsa_step`` — the greedy search at s′ with exploration noise, Q̂(s′, a′), the TD
update at (s, a) and novelty insertion — on a copy of the memory, side by side with the
same steps through a naive numpy implementation (distances to every instance, ``argsort``,
the same search and update; :class:`NaiveKR`). The naive path is checked to give the same
greedy values. It also times the same real step on uniform memories, and draws step cost
against memory size (log-log) beside the JSON.
"""

from __future__ import annotations

import copy
import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from lazyrl.action_search import greedy_actions
from lazyrl.memory.qfunction import InstanceQ
from lazyrl.types import FloatArray

DOMAINS = ("lazyrl/CartCentering-v0", "lazyrl/CartPole-v0")
SIZES = (1_000, 2_000, 5_000, 10_000)
QUICK_SIZES = (1_000, 2_000)
UNIFORM_SIZES = (1_000, 10_000, 100_000, 1_000_000)
QUICK_UNIFORM = (1_000, 10_000)
REPLAY = 300  # real steps replayed per measurement
TARGET_10K_US = 100.0


class NaiveKR:
    """The memory's real step in plain numpy over all instances: the baseline.

    The same arithmetic as the memory (k nearest within the radius by (d², id), Gaussian
    KR over them in id order, the TD update of the neighbours, novelty insertion) and the
    library's generic numpy search (the centre-first grid plus the nearest states' actions,
    probe refinement), with every query a full distance computation and sort. Works on
    copies of a memory's points and values.
    """

    def __init__(self, mem: InstanceQ) -> None:
        self.mem = mem
        self.pts, self.q = mem.store.live()

    def _knn(self, z: FloatArray, dims: int) -> tuple[np.ndarray, np.ndarray]:
        d = self.pts[:, :dims] - z[:dims]
        d2 = (d * d).sum(axis=1)
        order = np.lexsort((np.arange(d2.size), d2))[: self.mem.k]
        order = order[d2[order] <= self.mem.smoothing.r2]
        return order, d2[order]

    def value(self, z: FloatArray) -> tuple[float, np.ndarray, np.ndarray]:
        mem = self.mem
        ids, d2 = self._knn(z, mem.dim)
        if ids.size == 0:
            return mem.q0, ids, ids.astype(float)
        by_id = np.argsort(ids)
        ids, d2 = ids[by_id], d2[by_id]
        w = np.exp(d2 * mem.smoothing.neg_inv_tau2)
        g = w / max(float(w.sum()), 1e-300)
        return float(g @ (self.q[ids] - mem.q0)) + mem.q0, ids, g

    def greedy(self, zs: FloatArray) -> tuple[float, float]:
        """The search of :func:`lazyrl.action_search.greedy_actions` (numpy) over this
        smoother; returns (u, Q̂) with u in unit-box units."""
        mem = self.mem
        lo, hi = mem.act_scaler.low, mem.act_scaler.high
        near, _ = self._knn(zs, mem.obs_dim)
        extra = lo + np.clip(self.pts[near[: mem.n_extra], mem.obs_dim:], 0.0, 1.0) * (hi - lo)

        def q_fn(_obs: FloatArray, act: FloatArray) -> FloatArray:
            u = (act[:, 0] - lo[0]) / (hi[0] - lo[0])
            return np.array([self.value(np.append(zs, ui))[0] for ui in u])

        acts, vals = greedy_actions(q_fn, zs[None], lo, hi, n_grid=mem.n_grid,
                                    extra_candidates=extra[None], grad_steps=mem.grad_steps,
                                    grid=mem.search.grid)
        return float((acts[0, 0] - lo[0]) / (hi[0] - lo[0])), float(vals[0])

    def step(self, z: FloatArray, target: float) -> None:
        mem = self.mem
        pred, ids, g = self.value(z)
        self.q[ids] += mem.alpha * (target - pred) * g
        far = ids.size == 0 or float(((self.pts[ids] - z) ** 2).sum(axis=1).min()) > mem.rule.min_d2
        if abs(target - pred) > mem.epsilon or far:
            self.pts = np.vstack([self.pts, z])
            self.q = np.append(self.q, target)


def _replay_compiled(mem: InstanceQ, steps: list[tuple[Any, ...]], gamma: float) -> float:
    """Seconds per real step of ``InstanceQ.sarsa_step`` over recorded transitions."""
    rng = np.random.default_rng(1)
    t0 = time.perf_counter()
    for s, a, r, s2, term in steps:
        mem.sarsa_step(s, a, r, s2, term, gamma,
                       lambda g: g + rng.normal(scale=0.1, size=g.shape))
    return (time.perf_counter() - t0) / len(steps)


def _replay_naive(mem: InstanceQ, steps: list[tuple[Any, ...]], gamma: float
                  ) -> tuple[float, float]:
    """Seconds per real step of :class:`NaiveKR`, and its largest greedy-value difference
    from the memory's own search (on the unchanged memory, the first 20 states)."""
    naive = NaiveKR(mem)
    diff = 0.0
    for s, *_ in steps[:20]:
        zs = mem.obs_scaler.transform(np.asarray(s)[None])[0]
        diff = max(diff, abs(naive.greedy(zs)[1] - float(mem.greedy_action(s)[1])))
    t0 = time.perf_counter()
    for s, a, r, s2, term in steps:
        z = mem.scaler.transform(np.concatenate([s, a])[None])[0]
        target = r
        if not term:
            zs2 = mem.obs_scaler.transform(np.asarray(s2)[None])[0]
            u, _ = naive.greedy(zs2)
            target = r + gamma * naive.value(np.append(zs2, u))[0]
        naive.step(z, target)
    return (time.perf_counter() - t0) / len(steps), diff


def _learned_rows(env_id: str, sizes: tuple[int, ...], naive: bool) -> list[dict[str, Any]]:
    from lazyrl import make_agent

    env = gym.make(env_id)
    agent: Any = make_agent("kr-q", env, seed=0)
    recent: list[tuple[Any, ...]] = []
    rows = []
    for size in sizes:
        while agent.memory.n_instances < size:
            recent = _record(agent, env, recent)
        steps = recent[-REPLAY:]
        mem = agent.memory
        row: dict[str, Any] = {"memory": env_id.split("/")[-1], "n": mem.n_instances,
                               "trials": len(agent.history_)}
        row["step_us"] = round(1e6 * _replay_compiled(copy.deepcopy(mem), steps,
                                                      agent.gamma), 1)
        if naive:
            t_naive, diff = _replay_naive(copy.deepcopy(mem), steps, agent.gamma)
            row["naive_us"] = round(1e6 * t_naive, 1)
            row["speedup"] = round(t_naive * 1e6 / row["step_us"], 1)
            row["max_value_diff"] = float(f"{diff:.1e}")
        rows.append(row)
    return rows


def _record(agent: Any, env: gym.Env, recent: list[tuple[Any, ...]]) -> list[tuple[Any, ...]]:
    """One learning trial of ``agent``, its transitions appended to ``recent``."""
    seen: list[tuple[Any, ...]] = []
    original = agent._step  # every real step passes here (kr-q's fused step included)

    def step(tr: Any) -> Any:
        seen.append((np.array(tr.obs), np.array(tr.action), float(tr.reward),
                     np.array(tr.next_obs), bool(tr.terminated)))
        return original(tr)

    agent._step = step
    try:
        agent.learn(env, 1)
    finally:
        del agent._step
    return (recent + seen)[-REPLAY:]


def _uniform_rows(sizes: tuple[int, ...], naive: bool) -> list[dict[str, Any]]:
    rng = np.random.default_rng(0)
    rows = []
    for n in sizes:
        mem = InstanceQ(np.zeros(2), np.ones(2), np.zeros(1), np.ones(1), rng=0)
        psi = rng.random((n, 3))
        mem.add_instances(psi, np.sin(6 * psi[:, 0]) + psi[:, 2] * (1 - psi[:, 2]))
        s = np.clip(0.5 + np.cumsum(rng.normal(scale=0.02, size=(REPLAY + 1, 2)), axis=0), 0, 1)
        a = rng.random((REPLAY + 1, 1))
        steps = [(s[i], a[i], -float(s[i + 1] @ s[i + 1]), s[i + 1], False)
                 for i in range(REPLAY)]
        row: dict[str, Any] = {"memory": "uniform-3d", "n": n, "trials": 0}
        row["step_us"] = round(1e6 * _replay_compiled(copy.deepcopy(mem), steps, 0.99), 1)
        if naive and n <= 100_000:
            t_naive, diff = _replay_naive(copy.deepcopy(mem), steps, 0.99)
            row["naive_us"] = round(1e6 * t_naive, 1)
            row["speedup"] = round(t_naive * 1e6 / row["step_us"], 1)
            row["max_value_diff"] = float(f"{diff:.1e}")
        rows.append(row)
    return rows


def plot(rows: list[dict[str, Any]], path: Path) -> Path:
    """Step cost against memory size, log-log, one line per memory (and its naive path)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.5))
    for name in dict.fromkeys(r["memory"] for r in rows):
        mine = [r for r in rows if r["memory"] == name]
        line = ax.plot([r["n"] for r in mine], [r["step_us"] for r in mine], "o-",
                       label=f"{name}: compiled")[0]
        naive = [r for r in mine if "naive_us" in r]
        if naive:
            ax.plot([r["n"] for r in naive], [r["naive_us"] for r in naive], "s--",
                    color=line.get_color(), alpha=0.6, label=f"{name}: naive numpy")
    ax.axhline(TARGET_10K_US, color="grey", lw=0.8, ls=":", label="target at 10k (100 µs)")
    ax.set(xscale="log", yscale="log", xlabel="instances in the memory",
           ylabel="µs per real step (replayed)",
           title="kr-q real step: greedy search, Q̂(s′,a′), TD update, insertion")
    ax.legend(fontsize=8, loc="center left", bbox_to_anchor=(1.01, 0.5))
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def run(quick: bool = False) -> dict[str, Any]:
    """Learned memories of CartCentering-v0 and CartPole-v0 at 1k-10k instances (quick:
    1k and 2k, cart-centering only) and uniform ones at 1k-1M (quick: 1k, 10k)."""
    domains = DOMAINS[:1] if quick else DOMAINS
    rows = [r for d in domains for r in _learned_rows(d, QUICK_SIZES if quick else SIZES, True)]
    rows += _uniform_rows(QUICK_UNIFORM if quick else UNIFORM_SIZES, naive=True)
    picture = plot(rows, Path("bench-learned.png"))
    notes = [
        "step = one InstanceQ.sarsa_step per replayed transition of the agent's own last "
        f"{REPLAY} (greedy search at s' with noise, Q(s',a'), TD update at (s,a), novelty "
        "insertion), on a copy of the memory; memories filled by kr-q (seed 0) learning "
        "the domain; uniform: 3-D psi in the unit box",
        "naive = the same steps in plain numpy over every instance (NaiveKR); "
        "max_value_diff = its largest greedy-value difference from the memory's",
        f"plot: {picture}",
    ]
    return {"name": "learned", "rows": rows, "notes": notes}
