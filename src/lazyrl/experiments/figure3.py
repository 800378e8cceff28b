"""``fig3-prioritized-sweeping`` and ``domains``: the paper's Figure 3 and its other domains.

Figure 3 (paper §5) plots the average reward per trial of prioritized sweeping against
model-free instance-based Q-learning on the "second" cart-centering problem (CC-B), over
ten runs; the claim is that PS is above. This experiment adds the controls a demanding
reader asks for (docs/design.md §6.10): Dyna-random
and lookahead at the same number of backups, PS and Dyna at the same wall time per real
step, and a larger budget (``ps-100``) for the sample-efficiency target beyond the paper
(normalized score 0.9 within 2 trials). ``domains`` runs kr-q, the same three planners
and ``ps`` with its defaults (acting through its model) on cart-pole, lane following and
tailgating with their expert structures.

This module defines the two experiments; their analyses, which read only the run
folder's files, are in :mod:`lazyrl.experiments.figure3_analysis` (importable from here).
"""

from __future__ import annotations

from pathlib import Path

import lazyrl.experiments.config as cfg
from lazyrl.agents.presets import EQUAL_BACKUPS, EQUAL_TIME
from lazyrl.experiments.analysis import Analysis
from lazyrl.experiments.figure3_analysis import (
    CRASH_ALPHA,
    CRASH_MIN_SEEDS,
    EARLY,
    SCORE_TARGET,
    analyze_cart_centering,
    analyze_domains,
    crash_claim,
    failure_rates,
    median_scores,
    trials_to_score,
)

CC_B = "CartCentering-v0"
BACKUPS = EQUAL_BACKUPS["backups_per_step"]
"""Backups per real step of the equal-backups comparison (the ``*-10`` presets)."""
MS_PER_STEP = EQUAL_TIME["ms_per_step"]
"""Wall-clock planning budget per real step of the equal-time comparison [ms] (the
``*-3ms`` presets; about what ps spends on 10 backups at this size)."""


def _planners(budget_envs: tuple[str, ...] | None = None) -> tuple[cfg.AgentConfig, ...]:
    """kr-q and the three planners at the equal budget (``ps-10``, ``dyna-10``,
    ``lookahead-10``: :data:`lazyrl.agents.presets.EQUAL_BACKUPS`)."""
    return (
        cfg.AgentConfig("kr-q", "kr-q", envs=budget_envs),
        *(cfg.AgentConfig(name, f"{name}-10", envs=budget_envs)
          for name in ("ps", "dyna", "lookahead")),
    )


def config() -> cfg.ExperimentConfig:
    """Figure 3: eight agents × 10 seeds × 100 trials on CC-B, greedy-evaluated."""
    lqr = cfg.ReferenceConfig("lqr")
    starts = tuple((p, 0.0) for p in (1.5, -1.5, 1.0, -1.0, 0.5, -0.5))
    agents = (
        *_planners(),
        cfg.AgentConfig(f"ps@{MS_PER_STEP:g}ms", "ps-3ms"),
        cfg.AgentConfig(f"dyna@{MS_PER_STEP:g}ms", "dyna-3ms"),
        cfg.AgentConfig("ps-100", "ps-100"),
        cfg.AgentConfig("dyna-100", "dyna-100"),
    )
    return cfg.ExperimentConfig(
        name="fig3-prioritized-sweeping",
        description=(
            "Figure 3 (paper §5): prioritized sweeping (ps, 10 backups per real step) against "
            "model-free instance-based SARSA (kr-q) on the second cart-centering problem "
            "(CC-B: Δt = 0.5 s, p₀ ~ U[−1.5, 1.5]); controls: Dyna-random and lookahead at "
            f"the same 10 backups, ps and dyna at the same {MS_PER_STEP:g} ms of planning per "
            "real step, and ps and dyna with a larger budget (ps-100, dyna-100: 100 backups "
            "per step growing to 400 while the values still change, the best-of next action). "
            "A greedy evaluation from "
            "p₀ ∈ {±1.5, ±1, ±0.5} after each of the first 20 trials and every 5th after "
            "gives the normalized score (R − R_zero)/(R_lqr − R_zero)."
        ),
        envs=(
            cfg.EnvConfig(
                "lazyrl/CartCentering-v0",
                label=CC_B,
                evaluation=cfg.EvalConfig(starts=starts, reference=lqr),
                reference_lines=(lqr,),
            ),
        ),
        agents=agents,
        trials=100,
        seeds=10,
        eval_every=5,
        eval_first=20,
        last_trials=20,
        quick=cfg.QuickConfig(seeds=3, trials=30),
    )


def domains_config() -> cfg.ExperimentConfig:
    """kr-q, ``ps`` (its defaults), ``ps-10``, ``dyna-10`` and ``lookahead-10`` on cart-pole
    (100 trials), lane following (50) and tailgating (30)."""
    envs = (
        cfg.EnvConfig(
            "lazyrl/CartPole-v0",
            trials=100,
            evaluation=cfg.EvalConfig(reference=cfg.ReferenceConfig("lqr")),
            reference_lines=(cfg.ReferenceConfig("lqr"),),
        ),
        cfg.EnvConfig(
            "lazyrl/LaneFollowing-v0",
            trials=50,
            evaluation=cfg.EvalConfig(reference=cfg.ReferenceConfig("lqr")),
            reference_lines=(cfg.ReferenceConfig("lqr"),),
        ),
        cfg.EnvConfig(
            "lazyrl/Tailgating-v0",
            trials=30,
            evaluation=cfg.EvalConfig(reference=cfg.ReferenceConfig("idm")),
            reference_lines=(cfg.ReferenceConfig("idm"),),
        ),
    )
    return cfg.ExperimentConfig(
        name="domains",
        description=(
            "kr-q, ps with its defaults (10 backups per real step, acting through its "
            "learned model), and the Figure 3 planners greedy on Q (ps-10, dyna, lookahead; "
            "10 backups per real step) on cart-pole, lane following and tailgating with "
            "their expert DPN structures (docs/domains.md §3.4, §4.6, §5.6): learning "
            "curves, failures during learning, failed greedy episodes, and the final greedy "
            "return against the reference controller (LQR, LQR with curvature "
            "feed-forward, IDM)."
        ),
        envs=envs,
        agents=(
            cfg.AgentConfig("kr-q", "kr-q"),
            cfg.AgentConfig("ps", "ps"),
            cfg.AgentConfig("ps-10", "ps-10"),
            cfg.AgentConfig("dyna", "dyna-10"),
            cfg.AgentConfig("lookahead", "lookahead-10"),
        ),
        trials=100,
        seeds=10,
        eval_every=10,
        last_trials=5,
        quick=cfg.QuickConfig(seeds=2, trial_fraction=0.1),
    )


def analyze(run_dir: Path) -> Analysis:
    """Figure 3's claims table (:func:`~lazyrl.experiments.figure3_analysis.analyze_cart_centering`
    on CC-B, with the equal-time agents at :data:`MS_PER_STEP`)."""
    return analyze_cart_centering(run_dir, CC_B, MS_PER_STEP)


__all__ = ["BACKUPS", "CC_B", "CRASH_ALPHA", "CRASH_MIN_SEEDS", "EARLY", "MS_PER_STEP",
           "SCORE_TARGET", "analyze", "analyze_domains", "config", "crash_claim",
           "domains_config", "failure_rates", "median_scores", "trials_to_score"]
