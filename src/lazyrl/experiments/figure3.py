"""``fig3-prioritized-sweeping`` and ``domains``: the paper's Figure 3 and its other domains.

Figure 3 (§5) plots the average reward per trial of prioritized sweeping against
model-free instance-based Q-learning on the "second" cart-centering problem (CC-B,
DOMAINS.md §1.4), over ten runs; the claim is that PS is above. This experiment adds the
controls a demanding reader asks for (DESIGN.md "Prioritized sweeping in continuous
spaces"): Dyna-random and lookahead at the same number of backups, PS and Dyna at the same
wall time per real step, and a larger budget (``ps-100``) for the sample-efficiency target
beyond the paper (normalized score 0.9 within 2 trials). ``domains`` runs the same agents
on cart-pole, lane following and tailgating with their expert structures (§8.15).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from lazyrl.experiments.config import (
    AgentConfig,
    EnvConfig,
    EvalConfig,
    ExperimentConfig,
    QuickConfig,
    ReferenceConfig,
)
from lazyrl.experiments.results import Analysis, fmt, load_run, markdown_table, matrix, mean_ci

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
SCORE_TARGET = 0.9
EARLY = (1, 20)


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


# -- analysis ---------------------------------------------------------------------


def trials_to_score(rows: list[dict[str, Any]], env: str, agent: str, target: float) -> list[float]:
    """Per seed, the first evaluated trial whose normalized score reaches ``target``
    (``inf`` when none did)."""
    out: dict[int, float] = {}
    for r in sorted(rows, key=lambda r: (r["seed"], r["trial"])):
        if r["env"] != env or r["agent"] != agent:
            continue
        seed = int(r["seed"])
        out.setdefault(seed, np.inf)
        score = r.get("eval_score")
        if out[seed] == np.inf and score is not None and np.isfinite(score) and score >= target:
            out[seed] = float(r["trial"])
    return [out[s] for s in sorted(out)]


def _median_text(values: list[float]) -> str:
    if not values:
        return "–"
    med = float(np.median(values))
    reached = sum(np.isfinite(v) for v in values)
    return f"{'never' if not np.isfinite(med) else fmt(med)} ({reached}/{len(values)} reached)"


def _block_mean(run: Any, env: str, agent: str, lo: int, hi: int) -> dict[str, Any]:
    _, m = matrix(run.rows, env, agent)
    return mean_ci(np.nanmean(m[:, lo - 1 : hi], axis=1)) if m.size else mean_ci([])


def analyze(run_dir: Path) -> Analysis:
    """Figure 3's claims table: mean reward over trials 1–20 and all trials, trials to a
    normalized greedy score of 0.9, and the comparisons at equal backups and equal time."""
    run = load_run(run_dir)
    block = run.summary["envs"][CC_B]
    trials = int(block["trials"])
    table, ttt, early = [], {}, {}
    for agent, s in block["agents"].items():
        ttt[agent] = trials_to_score(run.rows, CC_B, agent, SCORE_TARGET)
        early[agent] = _block_mean(run, CC_B, agent, *EARLY)
        stats = {k: s.get(k) for k in ("failures",)}
        table.append(
            {
                "agent": agent,
                "mean reward, trials 1-20": _ci(early[agent]),
                f"mean reward, trials 1-{trials}": _ci(_block_mean(run, CC_B, agent, 1, trials)),
                f"trials to score {SCORE_TARGET} (median over seeds)": _median_text(ttt[agent]),
                "final eval score": fmt((s.get("eval_score_final") or {}).get("mean")),
                "failures (all trials)": stats["failures"],
                "ms per real step": _ms_per_step(run, agent),
            }
        )
    claims = []

    def med(a: str) -> float:
        return float(np.median(ttt[a])) if ttt.get(a) else np.nan

    def cmp(label: str, better: str, worse: str, source: str) -> None:
        if better not in ttt or worse not in ttt:
            return
        e_b, e_w = early[better]["mean"], early[worse]["mean"]
        holds = e_b is not None and e_w is not None and e_b > e_w and med(better) <= med(worse)
        claims.append(
            {
                "claim": label,
                "source": source,
                "expected": f"{better} above {worse}: higher mean reward over trials 1-20 "
                "and no more trials to score 0.9",
                "measured": f"reward {fmt(e_b)} vs {fmt(e_w)}; trials {fmt(med(better))} vs "
                f"{fmt(med(worse))}",
                "holds": bool(holds),
            }
        )

    cmp(
        "PS learns faster than model-free instance-based Q-learning",
        "ps",
        "kr-q",
        "paper §5, Figure 3",
    )
    cmp("PS beats Dyna-random at equal backups (10 per real step)", "ps", "dyna", "DESIGN.md")
    timed_ps, timed_dyna = f"ps@{MS_PER_STEP:g}ms", f"dyna@{MS_PER_STEP:g}ms"
    cmp(
        f"PS beats Dyna-random at equal wall time ({MS_PER_STEP:g} ms per real step)",
        timed_ps,
        timed_dyna,
        "DESIGN.md",
    )
    cmp("PS beats Dyna-random with the larger, growing budget (ps-100 vs dyna-100)", "ps-100",
        "dyna-100", "beyond the paper")
    if "ps-100" in ttt:
        claims.append(
            {
                "claim": "ps-100 reaches a normalized score of 0.9 within 2 trials (median)",
                "source": "issue target, beyond the paper",
                "expected": "≤ 2",
                "measured": _median_text(ttt["ps-100"]),
                "holds": bool(med("ps-100") <= 2),
            }
        )
    if "ps-100" in ttt:
        last = median_scores(run.rows, CC_B, "ps-100", (trials,)).get(trials, np.nan)
        claims.append(
            {
                "claim": "ps-100 keeps a median normalized score of 0.9 to the last trial",
                "source": "beyond the paper (stability of heavy planning)",
                "expected": "≥ 0.9",
                "measured": fmt(last),
                "holds": bool(last >= SCORE_TARGET),
            }
        )
    md = "#### Figure 3 agents on CC-B (mean [95 % CI] over seeds)\n\n" + markdown_table(table)
    md += "\n\n" + _score_table(run, CC_B, trials)
    md += "\n\n" + _planning_stats(run, CC_B)
    return Analysis(claims, md)


def median_scores(rows: list[dict[str, Any]], env: str, agent: str,
                  points: tuple[int, ...]) -> dict[int, float]:
    """The median over seeds of the greedy evaluation's normalized score after each trial
    in ``points`` that was evaluated (trials nobody evaluated are left out)."""
    got: dict[int, list[float]] = {}
    for r in rows:
        t = int(r["trial"])
        score = r.get("eval_score")
        if (r["env"] == env and r["agent"] == agent and t in points and score is not None
                and np.isfinite(score)):
            got.setdefault(t, []).append(float(score))
    return {t: float(np.median(v)) for t, v in sorted(got.items())}


def _score_table(run: Any, env: str, trials: int) -> str:
    """Median greedy score after selected trials: where an agent gets to, and whether it
    stays there (heavy planning drifted late in earlier runs)."""
    points = tuple(dict.fromkeys(t for t in (1, 2, 5, 10, 20, 50, 75, trials) if t <= trials))
    table = []
    for agent in run.summary["envs"][env]["agents"]:
        med = median_scores(run.rows, env, agent, points)
        table.append({"agent": agent, **{f"trial {t}": fmt(med.get(t)) for t in points}})
    return ("#### Median normalized greedy score over seeds, after trial …\n\n"
            + markdown_table(table))


def _ci(stats: dict[str, Any]) -> str:
    if stats.get("mean") is None:
        return "–"
    if stats.get("ci95") is None:
        return fmt(stats["mean"])
    lo, hi = stats["ci95"]
    return f"{fmt(stats['mean'])} [{fmt(lo)}, {fmt(hi)}]"


def _ms_per_step(run: Any, agent: str, env: str = CC_B) -> str:
    rows = [r for r in run.rows if r["env"] == env and r["agent"] == agent]
    steps = sum(r["length"] for r in rows)
    return fmt(1000.0 * sum(r["wall_s"] for r in rows) / steps) if steps else "–"


_PLAN_STATS = (
    "backups",
    "fallback_share",
    "priority_evals",
    "plan_ms_per_step",
    "queue",
    "mcmc",
    "accept",
)


def _planning_stats(run: Any, env: str) -> str:
    """Mean per-trial planning statistics per agent (those its trial records carry)."""
    present = [c for c in run.columns if any(c.startswith(p) for p in _PLAN_STATS)]
    if not present:
        return ""
    rows = []
    for agent in run.summary["envs"][env]["agents"]:
        sel = [r for r in run.rows if r["env"] == env and r["agent"] == agent]
        row: dict[str, Any] = {"agent": agent}
        for c in present:
            vals = [r[c] for r in sel if r.get(c) is not None]
            row[c] = fmt(float(np.mean(vals))) if vals else "–"
        plan = sum(r.get("plan_s") or 0.0 for r in sel)
        prio = sum(r.get("priority_s") or 0.0 for r in sel)
        row["priority share of planning time"] = f"{prio / plan:.1%}" if plan > 0 else "–"
        rows.append(row)
    return "#### Planning statistics (mean per trial)\n\n" + markdown_table(rows)


CRASH_ALPHA = 0.05
"""Level of the one-sided test behind "PS crashes less" (per-seed failure rates)."""
CRASH_MIN_SEEDS = 3
"""Fewer seeds than this per agent: the crash claim is reported but not decided."""


def failure_rates(rows: list[dict[str, Any]], env: str, agent: str) -> list[float]:
    """Per seed (in seed order), the failures per trial during learning."""
    count: dict[int, list[int]] = {}
    for r in rows:
        if r["env"] == env and r["agent"] == agent:
            c = count.setdefault(int(r["seed"]), [0, 0])
            c[0] += int(r.get("failure") or 0)
            c[1] += 1
    return [count[s][0] / count[s][1] for s in sorted(count)]


def crash_claim(rows: list[dict[str, Any]], env: str, better: str = "ps",
                worse: str = "kr-q") -> dict[str, Any] | None:
    """The paper's §1 claim for one domain: ``better`` fails less per trial than ``worse``.

    The seeds are the units: each seed's failures per trial is one observation, and the
    claim holds when ``better``'s mean rate is lower and a one-sided Mann–Whitney U test
    over the seeds gives p < :data:`CRASH_ALPHA`. With fewer than :data:`CRASH_MIN_SEEDS`
    seeds for either agent, ``holds`` is ``None`` (too few to decide). ``None`` when either
    agent has no rows.
    """
    from scipy.stats import mannwhitneyu

    a, b = failure_rates(rows, env, better), failure_rates(rows, env, worse)
    if not a or not b:
        return None
    ma, mb = float(np.mean(a)), float(np.mean(b))
    measured = f"{fmt(ma)} vs {fmt(mb)}; per seed {_ci(mean_ci(a))} vs {_ci(mean_ci(b))}"
    measured += f" ({len(a)} vs {len(b)} seeds"
    holds: bool | None = None
    if min(len(a), len(b)) >= CRASH_MIN_SEEDS:
        if np.ptp(a + b) == 0.0:  # every seed of both agents the same: no difference
            p = 1.0
        else:
            p = float(mannwhitneyu(a, b, alternative="less").pvalue)
        measured += f"; one-sided Mann–Whitney p = {p:.2g}"
        holds = bool(ma < mb and p < CRASH_ALPHA)
    else:
        measured += f"; too few to test, {CRASH_MIN_SEEDS} needed"
    return {
        "claim": f"PS crashes less than model-free kr-q while learning {env}",
        "source": "paper §1 (the car that must not crash to learn)",
        "expected": f"failures per trial: {better} < {worse} (p < {CRASH_ALPHA} over seeds)",
        "measured": measured + ")",
        "holds": holds,
    }


def analyze_domains(run_dir: Path) -> Analysis:
    """Per domain and agent: failures during learning (total, per trial, and the per-seed
    95 % interval), the final greedy return against the reference controller's, and the
    final normalized score; per domain, the crash claim (:func:`crash_claim`)."""
    run = load_run(run_dir)
    table, claims = [], []
    for env, block in run.summary["envs"].items():
        ref = (block.get("eval") or {}).get("r_ref")
        for agent, s in block["agents"].items():
            rates = failure_rates(run.rows, env, agent)
            table.append(
                {
                    "env": env,
                    "agent": agent,
                    "seeds": len(s.get("seeds") or ()),
                    "failures during learning": s["failures"],
                    # equal trials per seed, so the mean over seeds is the pooled rate
                    "failures per trial [95 % CI over seeds]": (
                        _ci(mean_ci(rates)) if rates else "–"
                    ),
                    "final greedy return": fmt((s.get("eval_return_final") or {}).get("mean")),
                    "reference return": fmt(ref),
                    "final score": fmt((s.get("eval_score_final") or {}).get("mean")),
                    "ms per real step": _ms_per_step(run, agent, env),
                }
            )
        claim = crash_claim(run.rows, env)
        if claim is not None:
            claims.append(claim)
    md = "#### Failures and final greedy returns per domain\n\n" + markdown_table(table)
    return Analysis(claims, md)
