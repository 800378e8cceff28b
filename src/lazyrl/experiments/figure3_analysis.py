"""The analyses of ``fig3-prioritized-sweeping`` and ``domains``, from a run folder's files.

Figure 3's claims (:func:`analyze_cart_centering`): PS learns faster than model-free
instance-based Q-learning (paper §5) and beats Dyna-random at equal backups, at equal wall
time and with a larger budget, measured as the mean reward over the first 20 trials and
the trials until the normalized greedy score first reaches 0.9; and the large budget's
targets beyond the paper. The other domains' claims (:func:`analyze_domains`): PS crashes
less while learning (paper §1), tested over seeds, for ``ps`` acting through its model and
for the paper's ``ps-10``; and cart-pole's targets beyond the paper (:func:`balance_claims`):
balanced from every greedy start by trial 10 and kept, at most 10 failures per run, a final
score of at least 0.9. The experiments themselves, and the
labels these functions are given, are in :mod:`lazyrl.experiments.figure3`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from lazyrl.experiments.analysis import Analysis, ci_text, fmt, markdown_table
from lazyrl.experiments.runfiles import RunFiles, load_run
from lazyrl.experiments.stats import bootstrap_ci, matrix, mean_ci

SCORE_TARGET = 0.9
"""The normalized greedy score whose first trial is "trials to score"."""
EARLY = (1, 20)
"""The trials (first, last) of the early mean reward."""
CRASH_ALPHA = 0.05
"""Level of the one-sided test behind "PS crashes less" (per-seed failure rates)."""
CRASH_MIN_SEEDS = 3
"""Fewer seeds than this per agent: the crash claim is reported but not decided."""
CRASH_AGENTS = ("ps", "ps-10")
"""The labels tested by the crash claim against kr-q: ``ps`` with its defaults (acting
through its model, docs/design.md §5.6) and ``ps-10``, the paper's PS (greedy on Q̂)."""
_PLAN_STATS = (
    "backups",
    "fallback_share",
    "priority_evals",
    "plan_ms_per_step",
    "queue",
    "mcmc",
    "accept",
)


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


def _median_text(values: list[float]) -> str:
    if not values:
        return "–"
    med = float(np.median(values))
    reached = sum(np.isfinite(v) for v in values)
    return f"{'never' if not np.isfinite(med) else fmt(med)} ({reached}/{len(values)} reached)"


def _median(values: list[float] | None) -> float:
    return float(np.median(values)) if values else np.nan


def _block_mean(run: RunFiles, env: str, agent: str, lo: int, hi: int) -> dict[str, Any]:
    _, m = matrix(run.rows, env, agent)
    return mean_ci(np.nanmean(m[:, lo - 1 : hi], axis=1)) if m.size else mean_ci([])


def _ms_per_step(run: RunFiles, agent: str, env: str) -> str:
    rows = [r for r in run.rows if r["env"] == env and r["agent"] == agent]
    steps = sum(r["length"] for r in rows)
    return fmt(1000.0 * sum(r["wall_s"] for r in rows) / steps) if steps else "–"


# -- Figure 3 ----------------------------------------------------------------------------


def analyze_cart_centering(run_dir: Path, env: str, ms_per_step: float) -> Analysis:
    """Figure 3's claims table on ``env``: mean reward over trials 1–20 and all trials,
    trials to a normalized greedy score of 0.9, and the comparisons at equal backups and
    at equal time (the agents ``ps@{ms_per_step}ms`` and ``dyna@{ms_per_step}ms``)."""
    run = load_run(run_dir)
    block = run.summary["envs"][env]
    trials = int(block["trials"])
    ttt = {a: trials_to_score(run.rows, env, a, SCORE_TARGET) for a in block["agents"]}
    early = {a: _block_mean(run, env, a, *EARLY) for a in block["agents"]}
    table = [{
        "agent": agent,
        "mean reward, trials 1-20 (mean over seeds [95 % t-CI])": ci_text(early[agent]),
        f"mean reward, trials 1-{trials} (mean over seeds [95 % t-CI])": ci_text(
            _block_mean(run, env, agent, 1, trials)),
        f"trials to score {SCORE_TARGET} (median over seeds)": _median_text(ttt[agent]),
        "final eval score (mean over seeds)": fmt(
            (s.get("eval_score_final") or {}).get("mean")),
        "failures (all trials, all seeds)": s.get("failures"),
        "ms per real step": _ms_per_step(run, agent, env),
    } for agent, s in block["agents"].items()]
    claims = _comparisons(ttt, early, ms_per_step) + _large_budget_claims(run, env, trials, ttt)
    md = "#### Figure 3 agents on CC-B (mean [95 % CI] over seeds)\n\n" + markdown_table(table)
    md += "\n\n" + _score_table(run, env, trials)
    md += "\n\n" + _planning_stats(run, env)
    return Analysis(claims, md)


def _comparisons(ttt: dict[str, list[float]], early: dict[str, dict[str, Any]],
                 ms_per_step: float) -> list[dict[str, Any]]:
    """The "better above worse" claims, for the pairs that ran."""
    timed_ps, timed_dyna = f"ps@{ms_per_step:g}ms", f"dyna@{ms_per_step:g}ms"
    pairs = [
        ("PS learns faster than model-free instance-based Q-learning", "ps", "kr-q",
         "paper §5, Figure 3"),
        ("PS beats Dyna-random at equal backups (10 per real step)", "ps", "dyna",
         "beyond the paper: docs/design.md §6.10"),
        (f"PS beats Dyna-random at equal wall time ({ms_per_step:g} ms per real step)",
         timed_ps, timed_dyna, "beyond the paper: docs/design.md §6.10"),
        ("PS beats Dyna-random with the larger, growing budget (ps-100 vs dyna-100)", "ps-100",
         "dyna-100", "beyond the paper"),
    ]
    claims = []
    for label, better, worse, source in pairs:
        if better not in ttt or worse not in ttt:
            continue
        e_b, e_w = early[better]["mean"], early[worse]["mean"]
        m_b, m_w = _median(ttt.get(better)), _median(ttt.get(worse))
        holds = e_b is not None and e_w is not None and e_b > e_w and m_b <= m_w
        claims.append({
            "claim": label,
            "source": source,
            "expected": f"{better} above {worse}: higher mean reward over trials 1-20 "
            "and no more trials to score 0.9",
            "measured": f"reward {fmt(e_b)} vs {fmt(e_w)}; trials {fmt(m_b)} vs {fmt(m_w)}",
            "holds": bool(holds),
        })
    return claims


def _large_budget_claims(run: RunFiles, env: str, trials: int,
                         ttt: dict[str, list[float]]) -> list[dict[str, Any]]:
    """ps-100's targets beyond the paper: 0.9 within 2 trials, and kept to the end."""
    if "ps-100" not in ttt:
        return []
    last = median_scores(run.rows, env, "ps-100", (trials,)).get(trials, np.nan)
    return [
        {
            "claim": "ps-100 reaches a normalized score of 0.9 within 2 trials (median)",
            "source": "sample-efficiency target, beyond the paper",
            "expected": "≤ 2",
            "measured": _median_text(ttt["ps-100"]),
            "holds": bool(_median(ttt["ps-100"]) <= 2),
        },
        {
            "claim": "ps-100 keeps a median normalized score of 0.9 to the last trial",
            "source": "beyond the paper (stability of heavy planning)",
            "expected": "≥ 0.9",
            "measured": fmt(last),
            "holds": bool(last >= SCORE_TARGET),
        },
    ]


def _score_table(run: RunFiles, env: str, trials: int) -> str:
    """Median greedy score after selected trials: where an agent gets to, and whether it
    stays there (heavy planning drifted late in earlier runs)."""
    points = tuple(dict.fromkeys(t for t in (1, 2, 5, 10, 20, 50, 75, trials) if t <= trials))
    table = []
    for agent in run.summary["envs"][env]["agents"]:
        med = median_scores(run.rows, env, agent, points)
        table.append({"agent": agent, **{f"trial {t}": fmt(med.get(t)) for t in points}})
    return ("#### Median normalized greedy score over seeds, after trial …\n\n"
            + markdown_table(table))


def _planning_stats(run: RunFiles, env: str) -> str:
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


# -- the other domains ----------------------------------------------------------------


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
    measured = (f"{fmt(ma)} vs {fmt(mb)}; mean over seeds [95 % bootstrap CI] "
                f"{ci_text(bootstrap_ci(a))} vs {ci_text(bootstrap_ci(b))}")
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
        "claim": f"PS ({better}) crashes less than model-free {worse} while learning {env}",
        "source": "paper §1 (the car that must not crash to learn)",
        "expected": f"failures per trial: {better} < {worse} (p < {CRASH_ALPHA} over seeds)",
        "measured": measured + ")",
        "holds": holds,
    }


BALANCE_ENV = "CartPole-v0"
"""The domain of the balance claims (:func:`balance_claims`)."""
BALANCE_BY = 10
"""The trial by which the greedy policy must balance from every evaluation start."""
BALANCE_MAX_FAILURES = 10
"""The most failures one run may have while learning cart-pole."""


def _per_seed(rows: list[dict[str, Any]], env: str, agent: str) -> dict[int, list[dict[str, Any]]]:
    out: dict[int, list[dict[str, Any]]] = {}
    for r in sorted(rows, key=lambda r: (r["seed"], r["trial"])):
        if r["env"] == env and r["agent"] == agent:
            out.setdefault(int(r["seed"]), []).append(r)
    return out


def balanced_from(trial_rows: list[dict[str, Any]]) -> float | None:
    """The first evaluated trial after which no greedy evaluation episode failed, at
    that evaluation and at every later one (``inf`` when the last evaluation failed);
    ``None`` when the rows record no ``eval_failures`` (a run from before the column)."""
    evals = [r for r in trial_rows if r.get("eval_return") is not None]
    if not evals or any(r.get("eval_failures") is None for r in evals):
        return None
    first = np.inf
    for r in reversed(evals):
        if int(r["eval_failures"]) > 0:
            break
        first = float(r["trial"])
    return first


def balance_claims(rows: list[dict[str, Any]], agent: str = "ps",
                   env: str = BALANCE_ENV) -> list[dict[str, Any]]:
    """Cart-pole's targets beyond the paper, per seed of ``agent``: its greedy policy
    balances (no evaluation episode fails) from trial :data:`BALANCE_BY` on at every
    evaluation to the last trial; at most :data:`BALANCE_MAX_FAILURES` failures while
    learning; the median final normalized score at least :data:`SCORE_TARGET`. Empty when
    ``agent`` has no rows on ``env``."""
    seeds = _per_seed(rows, env, agent)
    if not seeds:
        return []
    last = max(int(r["trial"]) for rs in seeds.values() for r in rs)
    source = "lazyrl's own (PILCO, published: cart-pole swing-up in about 7 trials)"
    first = {s: balanced_from(rs) for s, rs in seeds.items()}
    known = [f for f in first.values() if f is not None]
    by = min(BALANCE_BY, last)
    balance = {
        "claim": f"{agent}'s greedy policy balances from every evaluation start by trial "
                 f"{by} and at every later evaluation to trial {last}, on every seed",
        "source": source,
        "expected": f"balanced from trial <= {by} (every seed)",
        "measured": ("eval_failures not recorded" if len(known) < len(first) else
                     "balanced from trial " + ", ".join(
                         "never" if not np.isfinite(f) else f"{f:g}" for f in known)
                     + f" ({len(known)} seeds)"),
        "holds": None if len(known) < len(first) else all(f <= by for f in known),
    }
    fails = [sum(int(r["failure"]) for r in rs) for rs in seeds.values()]
    failures = {
        "claim": f"{agent} fails at most {BALANCE_MAX_FAILURES} times in {last} trials of "
                 f"{env}, on every seed",
        "source": source,
        "expected": f"<= {BALANCE_MAX_FAILURES} failures per run",
        "measured": "failures per run " + ", ".join(str(f) for f in fails),
        "holds": max(fails) <= BALANCE_MAX_FAILURES,
    }
    finals = [float(rs[-1]["eval_score"]) for rs in seeds.values()
              if rs[-1].get("eval_score") is not None]
    med = float(np.median(finals)) if finals else np.nan
    score = {
        "claim": f"{agent}'s final greedy score on {env} is at least {SCORE_TARGET:g} "
                 "(median over seeds)",
        "source": source,
        "expected": f">= {SCORE_TARGET:g}",
        "measured": (f"median {fmt(med)} over {len(finals)} seeds (min {fmt(min(finals))})"
                     if finals else "not evaluated"),
        "holds": bool(finals) and med >= SCORE_TARGET,
    }
    return [balance, failures, score]


def _last_eval_failures(rows: list[dict[str, Any]], env: str, agent: str) -> str:
    """The failed greedy episodes of each seed's last evaluation, summed ("–" when none
    was recorded)."""
    total, seen = 0, False
    for rs in _per_seed(rows, env, agent).values():
        evals = [r for r in rs if r.get("eval_failures") is not None]
        if evals:
            total, seen = total + int(evals[-1]["eval_failures"]), True
    return str(total) if seen else "–"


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
            table.append({
                "env": env,
                "agent": agent,
                "seeds": len(s.get("seeds") or ()),
                "failures during learning": s["failures"],
                # equal trials per seed, so the mean over seeds is the pooled rate
                "failures per trial: mean over seeds [95 % bootstrap CI]": (
                    ci_text(bootstrap_ci(rates)) if rates else "–"
                ),
                "final greedy return (mean over seeds)": fmt(
                    (s.get("eval_return_final") or {}).get("mean")),
                "reference return": fmt(ref),
                "final score (mean over seeds)": fmt(
                    (s.get("eval_score_final") or {}).get("mean")),
                "failed eval episodes, last eval (all seeds)": _last_eval_failures(
                    run.rows, env, agent),
                "ms per real step": _ms_per_step(run, agent, env),
            })
        for better in CRASH_AGENTS:
            claim = crash_claim(run.rows, env, better=better)
            if claim is not None:
                claims.append(claim)
    claims += balance_claims(run.rows)
    md = "#### Failures and final greedy returns per domain\n\n" + markdown_table(table)
    return Analysis(claims, md)
