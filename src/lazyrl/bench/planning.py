"""Benchmark of model-based planning at 10k instances (paper §4; docs/design.md §8.5).

One run measures, side by side on ``lazyrl/CartCentering-v0`` (CC-B) with a memory pre-filled
with 10,000 instances and a model fitted beforehand:

* the wall time of a real step with 10 simulated backups, for ``ps`` (prioritized
  sweeping), ``dyna`` (random candidates), ``lookahead`` and, as the floor, ``kr-q``
  (no planning) — the target is ≤ 1 ms per real step;
* backups per second and priority evaluations per second of the planner;
* the share of planning time spent computing priorities (the paper requires it to stay
  small next to backups; target ≤ 30 %).

Rounds of 10 backups are batched (``batch_backups``), as in the Figure 3 experiment; further
rows show ``ps`` with one backup per round, with the best-of next action, and the larger
growing budget of Figure 3's ``ps-100`` / ``dyna-100``.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from lazyrl.agents import make_agent

N_INSTANCES = 10_000
TARGET_STEP_MS = 1.0
TARGET_PRIORITY_SHARE = 0.30


def _prefilled(name: str, params: dict[str, Any], n: int, seed: int) -> tuple[Any, gym.Env]:
    env = gym.make("lazyrl/CartCentering-v0")
    agent: Any = make_agent(name, env, seed=seed, **params)
    rng = np.random.default_rng(seed)
    obs = rng.uniform([-2.0, -2.0], [2.0, 2.0], (n, 2))
    act = rng.uniform(-1.0, 1.0, (n, 1))
    # values of the rough shape of the task's Q (a quadratic cost), so the smoother has work
    values = -(1.7 * obs[:, 0] ** 2 + 1.2 * obs[:, 1] ** 2 + 0.5 * act[:, 0] ** 2)
    agent.memory.add_instances(np.hstack([obs, act]), values)
    model = getattr(agent, "model", None)
    if model is not None:  # an exact model after a few transitions, as in the real runs
        from lazyrl.envs import cart_centering as cc

        base = env.unwrapped
        assert isinstance(base, cc.CartCenteringEnv)  # made from its id just above
        s = rng.uniform(-1.5, 1.5, (200, 2))
        a = rng.uniform(-1.0, 1.0, (200, 1))
        nxt = cc.transition(s, a, base.dt)
        bounds = (base.p_max, base.v_max)
        r = cc.reward(s, a, nxt, bounds, base.dt, base.exit_penalty)
        model.partial_fit(s, a, r, nxt, cc.terminal(nxt, bounds))
    return agent, env


def _measure(label: str, name: str, params: dict[str, Any], trials: int, n: int) -> dict[str, Any]:
    agent, env = _prefilled(name, params, n, seed=0)
    agent.learn(env, trials=trials)
    hist = agent.history_
    steps = sum(r["length"] for r in hist)
    wall = sum(r["wall_s"] for r in hist)
    plan = sum(r.get("plan_s", 0.0) for r in hist)
    prio = sum(r.get("priority_s", 0.0) for r in hist)
    backups = sum(r.get("backups", 0) for r in hist)
    evals = sum(r.get("priority_evals", 0) for r in hist)
    return {
        "agent": label,
        "instances": int(agent.memory.n_instances),
        "real_steps": steps,
        "ms_per_real_step": 1000.0 * wall / steps,
        "plan_ms_per_step": 1000.0 * plan / steps,
        # outside planning: choosing the action (the greedy search) and the model's update
        "act_ms_per_step": 1000.0 * sum(r.get("act_s", 0.0) for r in hist) / steps,
        "model_ms_per_step": 1000.0 * sum(r.get("model_s", 0.0) for r in hist) / steps,
        "backups_per_real_step": backups / steps,
        "backups_per_s": backups / plan if plan > 0 else None,
        "priority_evals_per_s": evals / prio if prio > 0 else None,
        "priority_share": prio / plan if plan > 0 else None,
        "fallback_share": (
            sum(r.get("fallback_backups", 0) for r in hist) / backups if backups else None
        ),
    }


def run(quick: bool = False) -> dict[str, Any]:
    """Run the benchmark; ``quick`` uses 1,000 instances and two trials per agent."""
    n = 1_000 if quick else N_INSTANCES
    trials = 2 if quick else 10
    # presets, not the plain names: those come with the large budget (presets.DEFAULTS)
    configs: list[tuple[str, str, dict[str, Any]]] = [
        ("kr-q (no planning)", "kr-q", {}),
        ("dyna, 10 backups", "dyna-10", {}),
        ("lookahead, 10 backups", "lookahead-10", {}),
        ("ps, 10 backups", "ps-10", {}),
        ("ps, 10 backups, 1 per round", "ps-10", {"batch_backups": 1}),
        ("ps, 10 backups, best-of", "ps-10", {"next_action": "best-of"}),
        ("ps-100 (fig3: 100 growing to 400, best-of, averager, no fallback)", "ps-100", {}),
        ("dyna-100 (same budget)", "dyna-100", {}),
    ]
    rows = [_measure(label, name, params, trials, n) for label, name, params in configs]
    ps = next(r for r in rows if r["agent"] == "ps, 10 backups")
    step_ok = ps["ms_per_real_step"] <= TARGET_STEP_MS
    share_ok = (ps["priority_share"] or 0.0) <= TARGET_PRIORITY_SHARE
    kr = next(r for r in rows if r["agent"] == "kr-q (no planning)")
    floor = kr["ms_per_real_step"] + ps["model_ms_per_step"]
    notes = [
        f"CC-B, memory pre-filled with {n} instances, model fitted on 200 transitions; "
        f"{trials} trial(s) of 40 steps per agent",
        f"target: a real step with 10 backups ≤ {TARGET_STEP_MS} ms — ps measured "
        f"{ps['ms_per_real_step']:.2f} ms: {'met' if step_ok else 'missed'}",
        f"floor without planning: kr-q's step {kr['ms_per_real_step']:.2f} ms + the model "
        f"update {ps['model_ms_per_step']:.2f} ms = {floor:.2f} ms, leaving "
        f"{TARGET_STEP_MS - floor:.2f} ms for 10 backups; ps planned "
        f"{ps['plan_ms_per_step']:.2f} ms",
        f"target: priorities ≤ {TARGET_PRIORITY_SHARE:.0%} of planning time — ps measured "
        f"{(ps['priority_share'] or 0):.1%}: "
        f"{'met' if share_ok else 'missed'}",
    ]
    return {"name": "planning", "rows": rows, "notes": notes}
