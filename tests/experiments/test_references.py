"""End to end on lazyrl's own envs: the ``references`` experiment and ``reproduce``.

These need the five env modules and the reference controllers; they run as soon as those
exist (and must pass then).
"""

from __future__ import annotations

import csv
import importlib.util
import json
import re

import gymnasium as gym
import pytest

import lazyrl
from lazyrl.experiments import get_experiment, paper_experiments, reproduce, run_experiment
from lazyrl.experiments.results import read_trials

_MODULES = ("cart_centering", "cart_pole", "lane_following", "tailgating")
pytestmark = pytest.mark.skipif(
    not all(importlib.util.find_spec(f"lazyrl.envs.{m}") for m in _MODULES),
    reason="the lazyrl env modules are not written yet",
)


def _without_wall(path):
    with path.open(newline="") as fh:
        rows = list(csv.reader(fh))
    i = rows[0].index("wall_s")
    return [r[:i] + r[i + 1 :] for r in rows]


@pytest.mark.slow
def test_references_quick(tmp_path):
    run = run_experiment("references", out=tmp_path / "refs", quick=True, jobs=2)
    summary = json.loads((run / "summary.json").read_text())
    assert summary["errors"] == []
    cfg = get_experiment("references")
    labels = [e.label for e in cfg.envs]
    assert sorted(summary["envs"]) == sorted(labels)
    for label in labels:
        assert (run / f"returns_{label}.png").stat().st_size > 0
    assert (run / "eval_score.png").exists()

    columns, rows = read_trials(run / "trials.csv")
    events = {e.label: tuple(gym.make(e.id).unwrapped.events) for e in cfg.envs}
    union = list(dict.fromkeys(x for ev in events.values() for x in ev))
    assert columns[8 : 8 + len(union)] == union
    for r in rows:  # blank exactly where the env lacks the event
        assert all((r[x] is None) == (x not in events[r["env"]]) for x in union)
    assert len(rows) == 2 * 2 * sum(len(cfg.agents_for(lab)) for lab in labels)

    for label, block in summary["envs"].items():
        for agent, s in block["agents"].items():
            score = s["eval_score_final"]["mean"]
            if agent in ("lqr", "idm"):
                # the score's top is this very controller on the same episodes
                assert s["failures"] == 0, (label, agent)
                assert score == pytest.approx(1.0, abs=1e-9), (label, agent)
            if agent == "time-gap":
                assert s["failures"] == 0
            if agent == "random":
                assert score < 0.5, (label, score)
    claims = summary["claims"]
    assert len(claims) >= 12
    assert [c["claim"] for c in claims if c["holds"] is not True] == []


@pytest.mark.slow
def test_references_jobs_do_not_change_a_noisy_domain(tmp_path):
    cfg = get_experiment("references").select(envs=["LaneFollowing-v0"])
    a = run_experiment(cfg, out=tmp_path / "a", quick=True, jobs=1)
    b = run_experiment(cfg, out=tmp_path / "b", quick=True, jobs=2)
    assert _without_wall(a / "trials.csv") == _without_wall(b / "trials.csv")


@pytest.mark.slow
def test_reproduce_quick_writes_the_report(tmp_path):
    # the paper's learning experiments take minutes even in quick mode: this checks the
    # report on references alone; each experiment's analysis has its own test
    assert paper_experiments()[:4] == [
        "references",
        "fig1-forgetting",
        "fig3-prioritized-sweeping",
        "domains",
    ]
    report = reproduce(out=tmp_path / "rep", quick=True, jobs=2, experiments=["references"])
    text = report.read_text()
    assert report == tmp_path / "rep" / "report.md"
    assert f"lazyrl {lazyrl.__version__}" in text
    assert "Mode: quick" in text and "2 seed(s) instead of 5" in text
    assert "## references" in text
    links = re.findall(r"!\[[^\]]*\]\(([^)]+)\)", text)
    assert len(links) >= 6
    assert all((tmp_path / "rep" / link).is_file() for link in links)
    assert "#### Claims (" in text and "#### Failures" not in text
    # a quick report says what its claims can say and where the full run is kept
    assert "**Quick mode.**" in text and "docs/results/references/" in text
    # report.html: the same report in one file, every plot inlined
    page = (tmp_path / "rep" / "report.html").read_text(encoding="utf-8")
    assert page.startswith("<!DOCTYPE html>") and "<h2>references</h2>" in page
    assert page.count('src="data:image/png;base64,') == len(links)
    assert "<table>" in page and "<td>held</td>" in page and "image not found" not in page
    with pytest.raises(ValueError, match="already holds"):
        reproduce(out=tmp_path / "rep", quick=True, experiments=["references"])
