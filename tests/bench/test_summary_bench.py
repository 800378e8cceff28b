"""``lazyrl bench summary``: every figure beside its numpy path, in a table ≤ 100 columns."""

from __future__ import annotations

import io

import numpy as np
import pytest

from lazyrl.bench import run_benchmark, summary
from lazyrl.memory import InstanceQ
from lazyrl.planning import backup


def test_numpy_rounds_switches_the_compiled_round_off_and_back(monkeypatch):
    calls = []
    real = backup.backup_round

    def spy(*args, **kw):
        calls.append(1)
        return real(*args, **kw)

    monkeypatch.setattr(backup, "backup_round", spy)

    class Model:
        def mean_next(self, obs, act):
            return obs, np.zeros(len(obs)), np.zeros(len(obs))

    mem = InstanceQ([0.0], [1.0], [0.0], [1.0])
    mem.add_instances(np.random.default_rng(0).random((50, 2)), np.zeros(50))
    with summary.numpy_rounds():
        backup.model_backup(mem, Model(), np.full((3, 1), 0.5), np.full((3, 1), 0.5), 0.9)
    assert calls == []
    backup.model_backup(mem, Model(), np.full((3, 1), 0.5), np.full((3, 1), 0.5), 0.9)
    assert calls == [1]


def test_looped_rollouts_switch_the_action_choice_to_the_loop_and_back():
    from lazyrl.model.rollout import mean_rollout
    from lazyrl.planning import shooting

    with summary.looped_rollouts():
        assert shooting.mean_rollout is not mean_rollout
        assert shooting.mean_rollout.keywords == {"compiled": False}
    assert shooting.mean_rollout is mean_rollout


def test_a_row_reports_the_ratio_and_whether_the_target_is_met():
    slow = summary._row("step", 5000.0, 250.0, "µs", 100.0)
    assert slow["x"] == 20.0 and slow["met"] is False and slow["numpy"] == 5000
    rate = summary._row("backups/s", 2000.0, 150_000.0, "1/s", 100_000.0,
                        higher_is_better=True)
    assert rate["x"] == 75.0 and rate["met"] is True
    assert summary._row("rss", None, 380.2, "MB", 400.0)["x"] is None


@pytest.mark.slow
def test_a_small_summary_runs_every_figure_in_a_narrow_table(tmp_path, monkeypatch):
    small = {"learned": 300, "uniform": 3_000, "planning": 600, "planning_trials": 1,
             "cartpole_trials": 2, "act_trials": 2}
    monkeypatch.setattr(summary, "QUICK_SIZES", small)
    out = io.StringIO()
    path = run_benchmark("summary", out=tmp_path / "s.json", quick=True, stream=out)
    assert path.exists()
    text = out.getvalue()
    table = text.split("note:")[0].splitlines()
    assert max(len(line) for line in table) <= 100
    for figure in ("kr-q step, learned CC", "dyna-10 step", "ps-10 backups/s",
                   "ps-100 step", "CartPole-v0", "act_by=model", "DPN partial_fit",
                   "peak RSS"):
        assert figure in text
