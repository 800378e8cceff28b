"""fig3-prioritized-sweeping and domains: configs and the trials-to-score statistic."""

from __future__ import annotations

import math

from lazyrl.experiments.catalog import get_experiment
from lazyrl.experiments.figure3 import CC_B, median_scores, trials_to_score


def test_trials_to_score_takes_the_first_evaluation_reaching_the_target():
    rows = [
        {"env": CC_B, "agent": "ps", "seed": 0, "trial": 1, "eval_score": 0.5},
        {"env": CC_B, "agent": "ps", "seed": 0, "trial": 2, "eval_score": None},
        {"env": CC_B, "agent": "ps", "seed": 0, "trial": 3, "eval_score": 0.95},
        {"env": CC_B, "agent": "ps", "seed": 0, "trial": 4, "eval_score": 0.2},
        {"env": CC_B, "agent": "ps", "seed": 1, "trial": 1, "eval_score": 0.89},
        {"env": CC_B, "agent": "dyna", "seed": 0, "trial": 1, "eval_score": 1.0},
    ]
    assert trials_to_score(rows, CC_B, "ps", 0.9) == [3.0, math.inf]
    assert trials_to_score(rows, CC_B, "dyna", 0.9) == [1.0]


def test_median_scores_take_the_median_over_seeds_of_evaluated_trials_only():
    rows = [
        {"env": CC_B, "agent": "ps-100", "seed": s, "trial": t, "eval_score": v}
        for s, scores in enumerate(([0.1, 0.95, 0.2], [0.3, 0.97, 0.9], [0.5, 0.99, None]))
        for t, v in zip((1, 2, 3), scores, strict=True)
    ]
    rows.append({"env": CC_B, "agent": "ps", "seed": 0, "trial": 2, "eval_score": -5.0})
    got = median_scores(rows, CC_B, "ps-100", (2, 3, 4))
    assert got == {2: 0.97, 3: 0.55}  # seed 2 has no score at 3; nobody was evaluated at 4


def _settings(a):
    """An experiment agent's settings: its preset's, then its own."""
    from lazyrl.agents import agent_spec

    return {**agent_spec(a.agent).defaults, **a.params}


def test_configs():
    fig3 = get_experiment("fig3-prioritized-sweeping")
    labels = [a.label for a in fig3.agents]
    assert labels[:4] == ["kr-q", "ps", "dyna", "lookahead"] and "ps-100" in labels
    timed = [a for a in fig3.agents if "ms_per_step" in _settings(a)]
    assert {_settings(a)["planner"] for a in timed} == {"prioritized", "random"}
    assert len({_settings(a)["ms_per_step"] for a in timed}) == 1
    equal = [_settings(a) for a in fig3.agents if a.label in ("ps", "dyna", "lookahead")]
    assert {s["backups_per_step"] for s in equal} == {10}
    assert fig3.seeds == 10 and fig3.trials == 100 and fig3.eval_first == 20
    large = {a.label: _settings(a) for a in fig3.agents if a.label in ("ps-100", "dyna-100")}
    assert large["ps-100"]["fallback"] is False and "fallback" not in large["dyna-100"]
    drop = ("fallback", "planner")
    assert ({k: v for k, v in large["ps-100"].items() if k not in drop}
            == {k: v for k, v in large["dyna-100"].items() if k not in drop})
    domains = get_experiment("domains")
    assert {e.label: e.trials for e in domains.envs} == {
        "CartPole-v0": 100,
        "LaneFollowing-v0": 50,
        "Tailgating-v0": 30,
    }


def test_domains_analysis_from_the_files(tmp_path):
    import dataclasses

    from lazyrl.experiments.figure3 import analyze_domains
    from lazyrl.experiments.runner import run_experiment

    cfg = get_experiment("domains").select(envs=["LaneFollowing-v0"])
    agents = tuple(
        dataclasses.replace(a, agent="random", params={})
        for a in cfg.agents
        if a.label in ("kr-q", "ps")
    )
    cfg = dataclasses.replace(cfg, agents=agents, seeds=2, trials=2, eval_every=None)
    cfg = cfg.resolve(trials=2)
    run_dir = run_experiment(cfg, out=tmp_path / "run", jobs=1, progress=False)
    analysis = analyze_domains(run_dir)
    assert "| LaneFollowing-v0 | ps | 2 | 4 | 1 [1, 1] |" in analysis.markdown  # always departs
    claim = analysis.claims[0]
    assert claim["measured"].startswith("1 vs 1; ") and "too few to test" in claim["measured"]
    assert claim["holds"] is None  # 2 seeds each: reported, not decided

    # reanalyze (``lazyrl plot``) rewrites the analysis from the files alone
    import json

    from lazyrl.experiments.runner import reanalyze

    md_file, summary_file = run_dir / "analysis.md", run_dir / "summary.json"
    written = md_file.read_text(encoding="utf-8")
    data_before = (run_dir / "trials.csv").read_bytes()
    md_file.unlink()
    summary = json.loads(summary_file.read_text(encoding="utf-8"))
    claims = summary.pop("claims")
    summary_file.write_text(json.dumps(summary), encoding="utf-8")
    assert reanalyze(run_dir) == md_file
    assert md_file.read_text(encoding="utf-8") == written
    assert json.loads(summary_file.read_text(encoding="utf-8"))["claims"] == claims
    assert (run_dir / "trials.csv").read_bytes() == data_before


def _crash_rows(rates: dict[str, list[float]], trials: int = 20) -> list[dict]:
    """trials.csv-like rows whose per-seed failure rates are exactly ``rates``."""
    rows = []
    for agent, per_seed in rates.items():
        for seed, rate in enumerate(per_seed):
            fails = round(rate * trials)
            rows += [
                {"env": "E", "agent": agent, "seed": seed, "trial": t + 1,
                 "failure": int(t < fails)}
                for t in range(trials)
            ]
    return rows


def test_crash_claim_tests_the_seeds_not_the_pooled_rate():
    from lazyrl.experiments.figure3 import crash_claim, failure_rates

    rows = _crash_rows({"ps": [0.1, 0.2, 0.15, 0.05, 0.1], "kr-q": [0.9, 0.95, 0.85, 1, 0.9]})
    assert failure_rates(rows, "E", "ps") == [0.1, 0.2, 0.15, 0.05, 0.1]
    clear = crash_claim(rows, "E")
    assert clear["holds"] is True and "5 vs 5 seeds" in clear["measured"]
    assert clear["measured"].startswith("0.12 vs 0.92")

    # a lower pooled rate that the seeds do not support (one lucky seed) does not hold
    rows = _crash_rows({"ps": [1, 1, 1, 0.5], "kr-q": [1, 0.95, 1, 1]})
    noisy = crash_claim(rows, "E")
    assert noisy["measured"].startswith("0.875 vs 0.9875") and noisy["holds"] is False

    # ps failing more never holds, however clear
    rows = _crash_rows({"ps": [0.9, 0.8, 0.95], "kr-q": [0.1, 0.2, 0.1]})
    assert crash_claim(rows, "E")["holds"] is False
    # identical seeds: no difference, p = 1
    rows = _crash_rows({"ps": [1, 1, 1], "kr-q": [1, 1, 1]})
    same = crash_claim(rows, "E")
    assert same["holds"] is False and "p = 1" in same["measured"]
    assert crash_claim(_crash_rows({"ps": [0.1]}), "E") is None  # kr-q missing


def _balance_rows(seed_evals: dict[int, list[int]], fails: dict[int, int],
                  scores: dict[int, float], every: int = 10) -> list[dict]:
    """Cart-pole rows of agent ps: per seed, an evaluation every ``every`` trials with
    ``seed_evals[seed]`` failed episodes in turn, ``fails[seed]`` failures while learning
    (the first trials), and the last evaluation's score."""
    rows = []
    for seed, evals in seed_evals.items():
        last = every * len(evals)
        for t in range(1, last + 1):
            row = {"env": "CartPole-v0", "agent": "ps", "seed": seed, "trial": t,
                   "failure": int(t <= fails[seed]), "eval_return": None,
                   "eval_score": None, "eval_failures": None}
            if t % every == 0:
                row.update(eval_return=-1.0, eval_failures=evals[t // every - 1],
                           eval_score=scores[seed] if t == last else 0.5)
            rows.append(row)
    return rows


def test_balance_claims_need_every_seed_balanced_by_trial_10_and_kept():
    from lazyrl.experiments.figure3_analysis import balance_claims, balanced_from

    rows = _balance_rows({0: [0, 0, 0], 1: [2, 0, 0], 2: [0, 0, 0]},
                         fails={0: 1, 1: 10, 2: 3}, scores={0: 0.95, 1: 0.93, 2: 0.80})
    per_seed = {s: [r for r in rows if r["seed"] == s] for s in (0, 1, 2)}
    assert [balanced_from(per_seed[s]) for s in (0, 1, 2)] == [10, 20, 10]
    balance, failures, score = balance_claims(rows)
    # seed 1 first balanced at trial 20: the claim fails
    assert balance["holds"] is False and "10, 20, 10 (3 seeds)" in balance["measured"]
    assert failures["holds"] is True and failures["measured"].endswith("1, 10, 3")
    assert score["holds"] is True and "median 0.93" in score["measured"]

    # balanced by trial 10 everywhere, but a later evaluation fails: not kept
    rows = _balance_rows({0: [0, 1, 0], 1: [0, 0, 0]}, fails={0: 0, 1: 11},
                         scores={0: 0.5, 1: 0.6})
    balance, failures, score = balance_claims(rows)
    assert balance["holds"] is False and "30, 10" in balance["measured"]
    assert failures["holds"] is False and score["holds"] is False
    # the last evaluation failing: never balanced
    rows = _balance_rows({0: [0, 0, 1]}, fails={0: 0}, scores={0: 0.9})
    assert "never" in balance_claims(rows)[0]["measured"]

    # a run from before eval_failures was recorded: untested, not failed
    for r in rows:
        r["eval_failures"] = None
    assert balance_claims(rows)[0]["holds"] is None
    assert balance_claims(rows, agent="kr-q") == []
