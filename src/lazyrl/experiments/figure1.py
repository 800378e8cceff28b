"""``fig1-forgetting``: the paper's Figure 1 — a neural network forgets, instances do not.

Paper §2 trains Q-learners with three function approximators on the small
cart-centering problem while the start state moves towards the goal (20 trials at ±1,
then 10 each at ±0.5, ±0.25, ±0.125), then repeats the schedule. The claims:

(a) when the start returns to ±1 (trials 51–60), the neural network "has to relearn the
    value function for the outer states", while kernel regression and LWR "had very
    little drop off in performance";
(b) "LWR was slightly closer to optimal".

The optimal line is the undiscounted LQR return from each trial's start (docs/domains.md §7.1).
Beyond the paper, the same instance-based agents at a 0.05 s decision step show the
O(Δt) action-gap effect of docs/domains.md §2.6.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

import lazyrl.experiments.config as cfg
from lazyrl.experiments.analysis import Analysis, ci_text, fmt, markdown_table
from lazyrl.experiments.catalog import figure1_starts
from lazyrl.experiments.runfiles import load_run
from lazyrl.experiments.stats import matrix, mean_ci

MAIN_ENV = "CartCenteringSmall-v0"
FINE_ENV = "CartCenteringSmall-v0@dt0.05"
MAIN_AGENTS = ("nn-q", "kr-q", "lwr-q")
FINE_AGENTS = ("kr-q@dt0.05", "lwr-q@dt0.05")
FIRST_OUTER = (11, 20)
"""Trials at ±1 late in the first cycle: the agents have learned the outer starts."""
SECOND_OUTER = (51, 60)
"""Trials at ±1 again, after 30 trials near the goal."""
SECOND_CYCLE = (51, 100)


def config() -> cfg.ExperimentConfig:
    """The Figure 1 experiment: 3 agents × 10 seeds × 100 trials, plus the Δt ablation."""
    starts = tuple(figure1_starts())
    lqr = cfg.ReferenceConfig("lqr")
    evaluation = cfg.EvalConfig(
        starts=((1.0, 0.0), (-1.0, 0.0), (0.5, 0.0), (-0.5, 0.0)), reference=lqr
    )
    envs = (
        cfg.EnvConfig(
            "lazyrl/CartCenteringSmall-v0",
            label=MAIN_ENV,
            start_states=starts,
            evaluation=evaluation,
            reference_lines=(lqr,),
        ),
        cfg.EnvConfig(
            "lazyrl/CartCenteringSmall-v0",
            kwargs={"dt": 0.05, "max_episode_steps": 200},
            label=FINE_ENV,
            start_states=starts,
            evaluation=evaluation,
            reference_lines=(lqr,),
        ),
    )
    agents = (
        cfg.AgentConfig("nn-q", "nn-q", envs=(MAIN_ENV,)),
        cfg.AgentConfig("kr-q", "kr-q", envs=(MAIN_ENV,)),
        cfg.AgentConfig("lwr-q", "lwr-q", envs=(MAIN_ENV,)),
        cfg.AgentConfig("kr-q@dt0.05", "kr-q", envs=(FINE_ENV,)),
        cfg.AgentConfig("lwr-q@dt0.05", "lwr-q", envs=(FINE_ENV,)),
    )
    return cfg.ExperimentConfig(
        name="fig1-forgetting",
        description=(
            "Figure 1 (paper §2): SARSA with a neural network (nn-q), kernel regression (kr-q) and "
            "locally weighted regression (lwr-q) on the small cart-centering problem, the "
            "start moving towards the goal (trials 1-20 at ±1, 21-30 ±0.5, 31-40 ±0.25, "
            "41-50 ±0.125, signs alternating) and the schedule run twice; the optimal line "
            "is the LQR return from each trial's start. Ablation: kr-q and lwr-q at a "
            "0.05 s decision step (200 steps per trial)."
        ),
        envs=envs,
        agents=agents,
        trials=100,
        seeds=10,
        eval_every=10,
        last_trials=10,
        quick=cfg.QuickConfig(seeds=3),
    )


def _gaps(run: Any, env: str, agent: str) -> np.ndarray:
    """Per seed and trial, LQR return minus the agent's (≥ 0 when the agent is worse)."""
    _, returns = matrix(run.rows, env, agent)
    lqr = run.summary["envs"][env]["reference_lines"]["lqr"]["return_per_trial"]
    return np.asarray(lqr, dtype=float)[None, : returns.shape[1]] - returns


def _block(gaps: np.ndarray, trials: tuple[int, int]) -> np.ndarray:
    """Each seed's mean gap over the (1-based, inclusive) trial range."""
    lo, hi = trials
    return np.nanmean(gaps[:, lo - 1 : hi], axis=1)


def analyze(run_dir: Path) -> Analysis:
    """The claims table of Figure 1 from the run folder's files.

    Forgetting of an agent = its mean gap to LQR on trials 51–60 minus its mean gap on
    trials 11–20, per seed, then the mean and 95 % interval over seeds.
    """
    run = load_run(run_dir)
    present = set(run.summary["envs"].get(MAIN_ENV, {}).get("agents", {}))
    rows, forgetting, cycle2 = [], {}, {}
    for agent in MAIN_AGENTS:
        if agent not in present:
            continue
        g = _gaps(run, MAIN_ENV, agent)
        if g.shape[1] < SECOND_CYCLE[1]:
            continue
        f = mean_ci(_block(g, SECOND_OUTER) - _block(g, FIRST_OUTER))
        c2 = mean_ci(_block(g, SECOND_CYCLE))
        forgetting[agent], cycle2[agent] = f, c2
        rows.append(
            {
                "agent": agent,
                "gap to LQR, trials 11-20": ci_text(mean_ci(_block(g, FIRST_OUTER))),
                "gap to LQR, trials 51-60": ci_text(mean_ci(_block(g, SECOND_OUTER))),
                "forgetting (51-60 minus 11-20)": ci_text(f),
                "gap to LQR, trials 51-100": ci_text(c2),
            }
        )
    claims: list[dict[str, Any]] = []
    if {"nn-q", "kr-q", "lwr-q"} <= set(forgetting):
        nn, kr, lwr = (forgetting[a]["mean"] for a in ("nn-q", "kr-q", "lwr-q"))
        claims.append(
            {
                "claim": "(a) the neural network forgets more than KR and LWR when the start "
                "returns to ±1",
                "source": "paper §2, Figure 1",
                "expected": "forgetting(nn-q) > 0 and > forgetting(kr-q), forgetting(lwr-q)",
                "measured": f"nn-q {fmt(nn)}, kr-q {fmt(kr)}, lwr-q {fmt(lwr)}",
                "holds": bool(nn > 0 and nn > kr and nn > lwr),
            }
        )
        for agent in ("kr-q", "lwr-q"):
            f = forgetting[agent]
            barely = (f["ci95"] is not None and f["ci95"][0] <= 0.0) or (f["mean"] or 0.0) <= 0.0
            claims.append(
                {
                    "claim": f"(a) {agent} does not get worse at ±1: the 95 % interval of its "
                    "forgetting reaches 0 or below",
                    "source": "paper §2, Figure 1",
                    "expected": "interval low ≤ 0",
                    "measured": ci_text(f),
                    "holds": bool(barely),
                }
            )
    if {"kr-q", "lwr-q"} <= set(cycle2):
        kr, lwr = cycle2["kr-q"]["mean"], cycle2["lwr-q"]["mean"]
        claims.append(
            {
                "claim": "(b) LWR is closer to LQR than KR over the second cycle",
                "source": "paper §2, Figure 1",
                "expected": "gap(lwr-q) < gap(kr-q), trials 51-100",
                "measured": f"lwr-q {fmt(lwr)}, kr-q {fmt(kr)}",
                "holds": bool(lwr < kr),
            }
        )
    md = "#### Gap to the LQR return (LQR minus agent; mean [95 % CI] over seeds)\n\n"
    md += markdown_table(rows) if rows else "(no complete runs)\n"
    md += "\n\n" + _ablation(run)
    return Analysis(claims, md)


def _ablation(run: Any) -> str:
    """Relative gap ``(LQR − agent)/|LQR|`` over the second cycle at Δt = 0.2 and 0.05."""
    rows = []
    for env, agents in ((MAIN_ENV, ("kr-q", "lwr-q")), (FINE_ENV, FINE_AGENTS)):
        if env not in run.summary["envs"]:
            continue
        lqr = np.asarray(run.summary["envs"][env]["reference_lines"]["lqr"]["return_per_trial"])
        present = run.summary["envs"][env]["agents"]
        for agent in agents:
            if agent not in present:
                continue
            g = _gaps(run, env, agent)
            if g.shape[1] < SECOND_CYCLE[1]:
                continue
            lo, hi = SECOND_CYCLE
            # ratio of sums over the block: the ±0.125 starts' LQR returns (−0.024) would
            # make per-trial ratios explode
            rel = np.nansum(g[:, lo - 1 : hi], axis=1) / np.sum(np.abs(lqr[lo - 1 : hi]))
            rows.append(
                {
                    "agent": agent,
                    "decision step": "0.05 s" if env == FINE_ENV else "0.2 s",
                    "relative gap to LQR, trials 51-100": ci_text(mean_ci(rel)),
                    "failures": present[agent]["failures"],
                }
            )
    if not rows:
        return ""
    return (
        "#### Ablation: decision step (docs/domains.md §2.6, the O(Δt) action gap)\n\n"
        "Relative gap = Σ(LQR − agent) / Σ|LQR| over trials 51-100, per seed, then the mean "
        "over seeds (0 = optimal; the LQR return is a cost integral, comparable across Δt). "
        "The spread of Q*(s, ·) over the actions shrinks with Δt, so at 0.05 s "
        "the greedy action is dominated by value-estimation noise.\n\n" + markdown_table(rows)
    )
