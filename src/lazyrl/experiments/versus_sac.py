"""``versus-sac``: lazyrl's model-based agent against SB3's SAC and TD3 on every domain.

The same trials, seeds, starts and greedy evaluations for all three (the peers run through
lazyrl's trial loop, :mod:`lazyrl.agents.peers`), on the five domains and Gymnasium's
``Pendulum-v1`` (which lazyrl knows nothing about: the generic DPN structure). The analysis
reports, per env and agent, the environment steps and wall time until the greedy evaluation
first reaches a 0.9 normalized score (Pendulum, which has no reference controller: a mean
return of −200), the failures while learning, and the ratios to lazyrl's.

It needs the ``bench`` extra (SB3 and torch); the runner's preflight says so when it is
missing. It is not part of ``lazyrl reproduce``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from lazyrl.experiments import config as cfg
from lazyrl.experiments.analysis import Analysis, fmt, markdown_table
from lazyrl.experiments.runfiles import load_run

__all__ = ["LAZYRL", "PEERS", "PENDULUM_TARGET", "SCORE_TARGET", "analyze", "config",
           "steps_to_target"]

SCORE_TARGET = 0.9
"""The normalized greedy score that counts as learned."""
PENDULUM_TARGET = -200.0
"""Pendulum-v1's target, a mean greedy return (no reference controller to score against)."""
LAZYRL = "ps"
"""The label of lazyrl's agent: ``ps`` with its defaults (acting through its model)."""
PEERS = ("sac", "td3")


def config() -> cfg.ExperimentConfig:
    """Five seeds of ``ps`` (its defaults), SAC and TD3 on six envs."""
    lqr, idm = cfg.ReferenceConfig("lqr"), cfg.ReferenceConfig("idm")
    cc_starts = tuple((p, 0.0) for p in (1.5, -1.5, 1.0, -1.0, 0.5, -0.5))
    envs = (
        cfg.EnvConfig("lazyrl/CartCenteringSmall-v0", trials=30, evaluation=cfg.EvalConfig(
            starts=((1.0, 0.0), (-1.0, 0.0), (0.5, 0.0), (-0.5, 0.0)), reference=lqr)),
        cfg.EnvConfig("lazyrl/CartCentering-v0", trials=30,
                      evaluation=cfg.EvalConfig(starts=cc_starts, reference=lqr)),
        cfg.EnvConfig("lazyrl/CartPole-v0", trials=30, evaluation=cfg.EvalConfig(reference=lqr)),
        cfg.EnvConfig("lazyrl/LaneFollowing-v0", trials=20,
                      evaluation=cfg.EvalConfig(reference=lqr)),
        cfg.EnvConfig("lazyrl/Tailgating-v0", trials=20, evaluation=cfg.EvalConfig(reference=idm)),
        cfg.EnvConfig("Pendulum-v1", trials=25,
                      evaluation=cfg.EvalConfig(seeds=tuple(range(1000, 1010)))),
    )
    agents = (
        cfg.AgentConfig(LAZYRL, "ps"),
        cfg.AgentConfig("sac", "sac"),
        cfg.AgentConfig("td3", "td3"),
    )
    return cfg.ExperimentConfig(
        name="versus-sac",
        description=(
            "lazyrl's prioritized sweeping acting through its learned model against "
            "Stable-Baselines3's SAC and TD3 (SB3 defaults, bench extra) on the five domains "
            "and Pendulum-v1, with the same trials, seeds and greedy evaluations: environment "
            "steps and wall time to a 0.9 normalized score (Pendulum: a mean return of −200), "
            "failures while learning, and the ratios."
        ),
        envs=envs,
        agents=agents,
        trials=30,
        seeds=5,
        eval_every=1,
        last_trials=5,
        quick=cfg.QuickConfig(seeds=2, trial_fraction=0.3),
    )


def steps_to_target(rows: list[dict[str, Any]], env: str, agent: str
                    ) -> list[tuple[float, float, float]]:
    """Per seed: ``(trial, env steps, wall s)`` up to and including the first evaluated trial
    whose greedy evaluation reaches the target (``inf`` each when none did)."""
    out: list[tuple[float, float, float]] = []
    by_seed: dict[int, list[dict[str, Any]]] = {}
    for r in rows:
        if r["env"] == env and r["agent"] == agent:
            by_seed.setdefault(int(r["seed"]), []).append(r)
    for seed in sorted(by_seed):
        steps = wall = 0.0
        hit = (np.inf, np.inf, np.inf)
        for r in sorted(by_seed[seed], key=lambda r: int(r["trial"])):
            steps += float(r["length"])
            wall += float(r["wall_s"])
            if _reached(r, env):
                hit = (float(r["trial"]), steps, wall)
                break
        out.append(hit)
    return out


def _reached(r: dict[str, Any], env: str) -> bool:
    if env.startswith("Pendulum"):
        value = r.get("eval_return")
        return value is not None and np.isfinite(value) and value >= PENDULUM_TARGET
    score = r.get("eval_score")
    return score is not None and np.isfinite(score) and score >= SCORE_TARGET


def _median(values: list[float]) -> float:
    return float(np.median(values)) if values else np.nan


def analyze(run_dir: Path) -> Analysis:
    """The table of steps, wall time and failures to the target per env and agent, and one
    claim per env and peer: lazyrl reaches the target in fewer median env steps."""
    run = load_run(run_dir)
    rows = run.rows
    envs = sorted({r["env"] for r in rows})
    table, claims = [], []
    for env in envs:
        med: dict[str, float] = {}
        for agent in (LAZYRL, *PEERS):
            hits = steps_to_target(rows, env, agent)
            if not hits:
                continue
            fails = [sum(int(r.get("failure") or 0) for r in rows
                         if r["env"] == env and r["agent"] == agent and int(r["seed"]) == s)
                     for s in sorted({int(r["seed"]) for r in rows
                                      if r["env"] == env and r["agent"] == agent})]
            med[agent] = _median([h[1] for h in hits])
            table.append({
                "env": env, "agent": agent, "seeds": len(hits),
                "reached": f"{sum(np.isfinite(h[0]) for h in hits)}/{len(hits)}",
                "median trials": fmt(_median([h[0] for h in hits])),
                "median env steps": fmt(med[agent]),
                "median wall s": fmt(_median([h[2] for h in hits])),
                "median failures": fmt(_median([float(f) for f in fails])),
            })
        for peer in PEERS:
            if LAZYRL in med and peer in med:
                ours, theirs = med[LAZYRL], med[peer]
                ratio = theirs / ours if np.isfinite(ours) and ours > 0 else np.nan
                claims.append({
                    "claim": f"{LAZYRL} reaches the target in fewer env steps than {peer} "
                             f"on {env} (medians over seeds)",
                    "source": "lazyrl's own",
                    "expected": f"{peer} / {LAZYRL} > 1",
                    "measured": f"{fmt(theirs)} / {fmt(ours)} = {fmt(ratio)}",
                    "holds": bool(np.isfinite(ours) and (not np.isfinite(theirs) or
                                                         theirs > ours)),
                })
    target = (f"the greedy evaluation's normalized score ≥ {SCORE_TARGET} "
              f"(Pendulum-v1: mean return ≥ {PENDULUM_TARGET:g})")
    md = ("### Steps, wall time and failures to the target\n\n"
          f"The target is {target}. Medians over seeds; a seed that never reached it counts "
          "as infinite (shown as –), and `reached` says how many did.\n\n"
          + markdown_table(table))
    return Analysis(claims, md)
