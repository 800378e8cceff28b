"""Results files and statistics: the t-interval, the bootstrap band, CSV round-trip, run
checks."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy import stats

from lazyrl.experiments import results as res


def test_mean_ci_matches_scipy():
    x = [1.0, 2.0, 4.0, 7.0]
    s = res.mean_ci(x)
    lo, hi = stats.t.interval(0.95, len(x) - 1, loc=np.mean(x), scale=stats.sem(x))
    assert s["mean"] == pytest.approx(3.5)
    assert s["std"] == pytest.approx(np.std(x, ddof=1))
    assert s["ci95"] == pytest.approx([lo, hi])
    assert res.mean_ci([2.0])["ci95"] is None and res.mean_ci([2.0])["mean"] == 2.0
    assert res.mean_ci([np.nan, 1.0, 3.0])["n"] == 2
    assert res.mean_ci([])["mean"] is None


def test_band_is_the_bootstrap_ci_per_column():
    from lazyrl.experiments.stats import bootstrap_ci

    rng = np.random.default_rng(0)
    m = rng.normal(size=(5, 4))
    m[1, 2] = np.nan
    mean, lo, hi = res.band(m)
    for j in range(4):
        s = bootstrap_ci(m[:, j])
        assert mean[j] == pytest.approx(np.nanmean(m[:, j]))
        assert [lo[j], hi[j]] == pytest.approx(s["ci95"])
    one = res.band(m[:1])
    assert np.array_equal(one[0], one[1]) and np.array_equal(one[0], one[2])


def test_bootstrap_intervals_stay_in_the_values_range_where_t_intervals_do_not():
    from lazyrl.experiments.stats import bootstrap_ci

    rates = [0.0, 0.0, 1.0]  # failures per trial of three seeds: within [0, 1]
    t = res.mean_ci(rates)["ci95"]
    assert t[0] < 0.0 and t[1] > 1.0  # the t-interval leaves the feasible range
    b = bootstrap_ci(rates)
    assert b["mean"] == pytest.approx(1 / 3) and 0.0 <= b["ci95"][0] <= b["ci95"][1] <= 1.0
    returns = np.array([[-3.0, -0.1], [-1.0, -0.2], [-0.5, -8.0]])  # never above 0
    mean, lo, hi = res.band(returns)
    assert np.all(hi <= 0.0) and np.all(lo >= returns.min(axis=0))
    assert np.all((lo <= mean) & (mean <= hi))
    # a function of the values: the same interval every time
    assert bootstrap_ci(rates) == bootstrap_ci(list(rates))
    # enough seeds: close to the t-interval
    x = np.random.default_rng(1).normal(size=40)
    assert bootstrap_ci(x)["ci95"] == pytest.approx(res.mean_ci(x)["ci95"], abs=0.1)


def test_trials_csv_round_trip(tmp_path):
    rows = [
        {
            "env": "e",
            "agent": "1",
            "seed": 0,
            "trial": 1,
            "return": -0.1 / 3,
            "length": 5,
            "wall_s": 0.5,
            "failure": 0,
            "crash": True,
            "extra": "x",
        },
        {
            "env": "e",
            "agent": "1",
            "seed": 0,
            "trial": 2,
            "return": float("nan"),
            "length": 5,
            "wall_s": 0.5,
            "failure": 1,
        },
    ]
    cols = [*res.BASE_COLUMNS, "crash", "extra"]
    res.write_trials(tmp_path / "t.csv", cols, rows)
    columns, back = res.read_trials(tmp_path / "t.csv")
    assert columns == cols
    assert back[0]["return"] == rows[0]["return"]  # repr round-trips exactly
    assert back[0]["agent"] == "1"  # labels stay text
    assert back[0]["crash"] == 1 and back[0]["extra"] == "x"
    assert back[1]["return"] is None and back[1]["crash"] is None


def test_agent_summary_counts_and_last_trials():
    rows = [
        {
            "seed": s,
            "trial": t,
            "return": float(10 * s + t),
            "failure": int(t == 1),
            "wall_s": 0.1,
            "hit": 1,
        }
        for s in (0, 1)
        for t in (1, 2, 3)
    ]
    rows[2]["eval_return"], rows[2]["eval_score"] = -1.0, 0.5
    rows[5]["eval_return"], rows[5]["eval_score"] = -3.0, 0.7
    s = res.agent_summary(rows, last_trials=2, events=("hit",))
    assert s["return_all"]["mean"] == pytest.approx(np.mean([2.0, 12.0]))
    assert s["return_last"]["mean"] == pytest.approx(np.mean([2.5, 12.5]))
    assert s["failures"] == 2 and s["events"] == {"hit": 6}
    assert s["eval_score_final"]["mean"] == pytest.approx(0.6)
    assert res.agent_summary(rows, last_trials=50)["last_trials"] == 3


def test_check_run_dir_names_what_is_missing(tmp_path):
    with pytest.raises(ValueError, match="does not exist"):
        res.check_run_dir(tmp_path / "nope")
    (tmp_path / "config.json").write_text(json.dumps({"config": {}}))
    with pytest.raises(ValueError, match=r"trials\.csv, summary\.json"):
        res.check_run_dir(tmp_path)


def test_json_has_no_nan(tmp_path):
    res.write_json(tmp_path / "s.json", {"a": float("nan"), "b": np.float64(2.0), "c": (1, 2)})
    assert json.loads((tmp_path / "s.json").read_text()) == {"a": None, "b": 2.0, "c": [1, 2]}


def test_markdown_table():
    text = res.markdown_table([{"a": 1.23456789, "b": None}, {"a": True, "c": "x|y"}])
    lines = text.splitlines()
    assert lines[0] == "| a | b | c |"
    assert lines[2] == "| 1.235 | – | – |"
    assert lines[3] == "| yes | – | x\\|y |"


def test_claims_count_untested_apart_from_failed():
    from lazyrl.experiments.analysis import claim_counts, claims_table

    claims = [{"claim": "a", "holds": True}, {"claim": "b", "holds": False},
              {"claim": "c", "holds": None}, {"claim": "d", "holds": None}]
    assert claim_counts(claims) == "1 held, 1 failed, 2 untested"
    table = claims_table(claims)
    assert "| a | held |" in table and "| b | failed |" in table and "| c | untested |" in table
    assert claim_counts([]) == "0 held, 0 failed, 0 untested"


def test_a_run_with_failures_gets_a_failures_plot(tmp_path):
    """failures.png: failures so far per env where a learner failed (a kept 10-seed run's
    files, copied)."""
    import shutil
    from pathlib import Path

    from lazyrl.experiments.plots import FAILURES_PLOT, plot_run

    kept = Path(__file__).resolve().parents[2] / "docs" / "results" / "domains-10seeds"
    run = tmp_path / "run"
    run.mkdir()
    for name in ("config.json", "trials.csv", "summary.json"):
        shutil.copy(kept / name, run / name)
    paths = plot_run(run)
    assert run / FAILURES_PLOT in paths and (run / FAILURES_PLOT).stat().st_size > 10_000
