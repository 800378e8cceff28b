"""``generic-pendulum``: an env lazyrl knows nothing about, learned with the generic structure.

Gymnasium's ``Pendulum-v1`` (swing a pendulum up from any angle with a torque too weak to
lift it directly, and hold it; 200 steps of 0.05 s) is not one of lazyrl's domains: the
model-based agents model it with the generic full-quadratic DPN structure
(``docs/design.md §4.7``) over its observation (cos θ, sin θ, θ̇). The experiment runs
kr-q, ``ps-10`` (greedy on Q̂) and ``ps`` (its defaults: acting through the model,
``docs/design.md §5.6``) for 25 episodes (5,000 steps) and evaluates each greedily on ten
fixed env seeds. The target, from the issue that asked for it: a mean greedy return of at
least −200 after 25 episodes (SB3's SAC, measured here before: −1,102 at 2,000 steps and
−173 at 5,000).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from lazyrl.experiments import config as cfg
from lazyrl.experiments.analysis import Analysis, fmt, markdown_table
from lazyrl.experiments.runfiles import load_run

__all__ = ["ENV", "TARGET", "analyze", "config"]

ENV = "Pendulum-v1"
TARGET = -200.0
"""The mean greedy return to reach after the last episode."""


def config() -> cfg.ExperimentConfig:
    """kr-q, ``ps-10`` and ``ps`` × 10 seeds × 25 episodes on Pendulum-v1."""
    return cfg.ExperimentConfig(
        name="generic-pendulum",
        description=(
            "Gymnasium's Pendulum-v1 with the generic quadratic DPN structure (nothing "
            "written for it): kr-q, ps-10 greedy on Q and ps with its defaults (acting "
            "through the model) for 25 episodes, each greedy-evaluated on ten env seeds; "
            "target: a mean greedy return of at least -200 after 25 episodes."
        ),
        envs=(cfg.EnvConfig(ENV, trials=25,
                            evaluation=cfg.EvalConfig(seeds=tuple(range(1000, 1010)))),),
        agents=(cfg.AgentConfig("kr-q", "kr-q"), cfg.AgentConfig("ps-10", "ps-10"),
                cfg.AgentConfig("ps", "ps")),
        trials=25,
        seeds=10,
        eval_every=5,
        last_trials=5,
        quick=cfg.QuickConfig(seeds=3),
    )


def analyze(run_dir: Path) -> Analysis:
    """Per agent, the final mean greedy return over seeds; one claim: ``ps`` reaches the
    target (its median over seeds)."""
    run = load_run(run_dir)
    rows = [r for r in run.rows if r["env"] == ENV]
    last = max((int(r["trial"]) for r in rows), default=0)
    table, final = [], {}
    for agent in sorted({r["agent"] for r in rows}):
        values = [float(r["eval_return"]) for r in rows if r["agent"] == agent
                  and int(r["trial"]) == last and r.get("eval_return") is not None
                  and np.isfinite(float(r["eval_return"]))]
        final[agent] = values
        table.append({"agent": agent, "seeds": len(values),
                      "median final greedy return": fmt(np.median(values) if values else None),
                      "min": fmt(min(values) if values else None),
                      "max": fmt(max(values) if values else None)})
    ps = final.get("ps", [])
    med = float(np.median(ps)) if ps else np.nan
    claims = [{
        "claim": f"ps's greedy mean return after {last} episodes of {ENV} is at least "
                 f"{TARGET:g} (median over seeds)",
        "source": "lazyrl's own (the generic structure)",
        "expected": f">= {TARGET:g}",
        "measured": fmt(med),
        "holds": bool(ps) and med >= TARGET,
    }]
    md = (f"### {ENV} with the generic structure\n\nThe greedy return is the mean of ten "
          f"episodes (env seeds 1000–1009) after trial {last}; median, min and max over "
          "seeds.\n\n" + markdown_table(table))
    return Analysis(claims, md)
