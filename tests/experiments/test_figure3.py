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


def test_configs():
    fig3 = get_experiment("fig3-prioritized-sweeping")
    labels = [a.label for a in fig3.agents]
    assert labels[:4] == ["kr-q", "ps", "dyna", "lookahead"] and "ps-100" in labels
    timed = [a for a in fig3.agents if "ms_per_step" in a.params]
    assert {a.agent for a in timed} == {"ps", "dyna"}
    assert len({a.params["ms_per_step"] for a in timed}) == 1
    assert fig3.seeds == 10 and fig3.trials == 100 and fig3.eval_first == 20
    large = {a.label: a.params for a in fig3.agents if a.label in ("ps-100", "dyna-100")}
    assert large["ps-100"]["fallback"] is False and "fallback" not in large["dyna-100"]
    assert {k: v for k, v in large["ps-100"].items() if k != "fallback"} == large["dyna-100"]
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
    assert "| LaneFollowing-v0 | ps | 2 | 4 | 1 |" in analysis.markdown  # random always departs
    assert analysis.claims[0]["measured"] == "1 vs 1" and analysis.claims[0]["holds"] is False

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
