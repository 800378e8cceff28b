"""``fig3-prioritized-sweeping`` and ``domains``: the paper's Figure 3 and its other domains.

Figure 3 (paper §5) plots the average reward per trial of prioritized sweeping against
model-free instance-based Q-learning on the "second" cart-centering problem (CC-B), over
ten runs; the claim is that PS is above. This experiment adds the controls a demanding
reader asks for (docs/design.md, "Prioritized sweeping in continuous spaces"): Dyna-random
and lookahead at the same number of backups, PS and Dyna at the same wall time per real
step, and a larger budget (``ps-100``) for the sample-efficiency target beyond the paper
(normalized score 0.9 within 2 trials). ``domains`` runs the same agents on cart-pole,
lane following and tailgating with their expert structures.

This module defines the two experiments; their analyses, which read only the run
folder's files, are in :mod:`lazyrl.experiments.figure3_analysis` (importable from here).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from lazyrl.experiments.analysis import Analysis
from lazyrl.experiments.config import (
    AgentConfig,
    EnvConfig,
    EvalConfig,
    ExperimentConfig,
    QuickConfig,
    ReferenceConfig,
)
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
BACKUPS = 10
"""Backups per real step of the equal-backups comparison (DOMAINS.md §8.13)."""
MS_PER_STEP = 3.0
"""Wall-clock planning budget per real step of the equal-time comparison [ms] (about what
ps spends on 10 backups at this size; the clock is checked between rounds)."""
PLANNING = {"batch_backups": 10, "plan_alpha": 0.3}
"""Shared by every planner: backups in rounds of 10 (one batched call each), and a TD step
of 0.3 for simulated backups — at the real step's α = 0.8, ps at 100 backups per step let
the stored values diverge (max Q from −1.6 to +44 in 12 trials, true range [−60, 0])."""
LARGE_BUDGET: dict[str, Any] = {
    "backups_per_step": 100, "max_backups_per_step": 400, "plan_tolerance": 0.1,
    "batch_backups": 20, "plan_alpha": 0.3, "next_action": "best-of",
    "batch_update": "averager",
}
"""``ps-100`` and its control ``dyna-100``: 100 backups per real step, growing to 400 while a
round still changes a stored value by 0.1 (the issue's "budget that grows while the model and
the values change fast"), rounds of 20, and the best-of next action. Measured before this
was chosen (10 seeds × 4–8 trials, CC-B, outside the runner): with the paper's cheap â, 100
fixed backups per step gave greedy scores that reached 0.9–0.97 by trial 2 and then fell,
for some seeds to 0.27–0.47 by trial 8 (the backups evaluate â's policy); best-of held
0.83–0.98. The averager combination of a round's backups (``batch_update``): with the
paper's TD rule on rounds of 20, stored values rose to +17 where every true value is ≤ 0
(ps-100, seed 3, trial 50; the model's reward was ≤ 0 everywhere) and the greedy score of
seeds 2, 3 and 7 fell to 0.75, 0.13 and 0.53 by trial 100; with the averager (10 × 100,
fe019d6) every seed of both ps-100 and dyna-100 ended at 0.98–0.99."""
PS_LARGE: dict[str, Any] = {**LARGE_BUDGET, "fallback": False}
"""``ps-100``: the large budget without the random fallback once the queue is empty. With
the fallback (fig3 at c0ccbb4), ps-100's median greedy score was 0.96–0.98 from trial 2 to
50 and 0.59 at trial 100, as the fallback's share of backups rose from 0 to 0.2–0.4 once the
queue starved; on the six seeds that ended below 0.9, ``fallback=False`` gave final scores
0.90–0.99 (outside the runner). In the runner (10 × 100, d54a230, before the averager) it
raised the median score at trial 100 to 0.92 and left three seeds drifting (0.75, 0.13,
0.53). ``dyna-100`` keeps :data:`LARGE_BUDGET`: random backups are what it is."""


def _planners(budget_envs: tuple[str, ...] | None = None) -> tuple[AgentConfig, ...]:
    return (
        AgentConfig("kr-q", "kr-q", envs=budget_envs),
        AgentConfig("ps", "ps", {"backups_per_step": BACKUPS, **PLANNING}, envs=budget_envs),
        AgentConfig("dyna", "dyna", {"backups_per_step": BACKUPS, **PLANNING}, envs=budget_envs),
        AgentConfig(
            "lookahead", "lookahead", {"backups_per_step": BACKUPS, **PLANNING}, envs=budget_envs
        ),
    )


def config() -> ExperimentConfig:
    """Figure 3: eight agents × 10 seeds × 100 trials on CC-B, greedy-evaluated."""
    lqr = ReferenceConfig("lqr")
    starts = tuple((p, 0.0) for p in (1.5, -1.5, 1.0, -1.0, 0.5, -0.5))
    timed = {"backups_per_step": None, "ms_per_step": MS_PER_STEP, **PLANNING}
    agents = (
        *_planners(),
        AgentConfig(f"ps@{MS_PER_STEP:g}ms", "ps", timed),
        AgentConfig(f"dyna@{MS_PER_STEP:g}ms", "dyna", timed),
        AgentConfig("ps-100", "ps", PS_LARGE),
        AgentConfig("dyna-100", "dyna", LARGE_BUDGET),
    )
    return ExperimentConfig(
        name="fig3-prioritized-sweeping",
        description=(
            "Figure 3 (§5): prioritized sweeping (ps, 10 backups per real step) against "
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
            EnvConfig(
                "lazyrl/CartCentering-v0",
                label=CC_B,
                evaluation=EvalConfig(starts=starts, reference=lqr),
                reference_lines=(lqr,),
            ),
        ),
        agents=agents,
        trials=100,
        seeds=10,
        eval_every=5,
        eval_first=20,
        last_trials=20,
        quick=QuickConfig(seeds=3, trials=30),
    )


def domains_config() -> ExperimentConfig:
    """The same agents on cart-pole (100 trials), lane following (50) and tailgating (30)."""
    envs = (
        EnvConfig(
            "lazyrl/CartPole-v0",
            trials=100,
            evaluation=EvalConfig(reference=ReferenceConfig("lqr")),
            reference_lines=(ReferenceConfig("lqr"),),
        ),
        EnvConfig(
            "lazyrl/LaneFollowing-v0",
            trials=50,
            evaluation=EvalConfig(reference=ReferenceConfig("lqr")),
            reference_lines=(ReferenceConfig("lqr"),),
        ),
        EnvConfig(
            "lazyrl/Tailgating-v0",
            trials=30,
            evaluation=EvalConfig(reference=ReferenceConfig("idm")),
            reference_lines=(ReferenceConfig("idm"),),
        ),
    )
    return ExperimentConfig(
        name="domains",
        description=(
            "The Figure 3 agents (kr-q, ps, dyna, lookahead; 10 backups per real step) on "
            "cart-pole, lane following and tailgating with their expert DPN structures "
            "(DOMAINS.md §2.3, §3.2, §4.2): learning curves, failures during learning, and "
            "the final greedy return against the reference controller (LQR, LQR with "
            "curvature feed-forward, IDM)."
        ),
        envs=envs,
        agents=_planners(),
        trials=100,
        seeds=10,
        eval_every=10,
        last_trials=5,
        quick=QuickConfig(seeds=2, trial_fraction=0.1),
    )


def analyze(run_dir: Path) -> Analysis:
    """Figure 3's claims table (:func:`~lazyrl.experiments.figure3_analysis.analyze_cart_centering`
    on CC-B, with the equal-time agents at :data:`MS_PER_STEP`)."""
    return analyze_cart_centering(run_dir, CC_B, MS_PER_STEP)


__all__ = ["BACKUPS", "CC_B", "CRASH_ALPHA", "CRASH_MIN_SEEDS", "EARLY", "LARGE_BUDGET",
           "MS_PER_STEP", "PLANNING", "PS_LARGE", "SCORE_TARGET", "analyze", "analyze_domains",
           "config", "crash_claim", "domains_config", "failure_rates", "median_scores",
           "trials_to_score"]
