"""The runner: the run folder's files, determinism across jobs, failures, invalid input."""

from __future__ import annotations

import csv
import json
import shutil

import lazyrl_testkit
import pytest
from lazyrl_testkit import DRIFT_ID, drift_config, install

from lazyrl.experiments import (
    AgentConfig,
    EnvConfig,
    ExperimentConfig,
    catalog,
    plot_run,
    register_experiment,
    run_experiment,
)
from lazyrl.experiments.results import BASE_COLUMNS, read_trials
from lazyrl.experiments.runner import RunFailedError


@pytest.fixture(autouse=True)
def _kit(monkeypatch):
    install()
    monkeypatch.setattr(catalog, "_EXPERIMENTS", dict(catalog._EXPERIMENTS))


def _pendulum(**kw) -> ExperimentConfig:
    base = dict(
        name="pend",
        envs=(EnvConfig("Pendulum-v1", kwargs={"max_episode_steps": 12}),),
        agents=(AgentConfig("random", "random"), AgentConfig("steady", "steady")),
        trials=3,
        seeds=2,
    )
    base.update(kw)
    return ExperimentConfig(**base)


def _without_wall(path):
    with path.open(newline="") as fh:
        rows = list(csv.reader(fh))
    i = rows[0].index("wall_s")
    return [r[:i] + r[i + 1 :] for r in rows]


def test_run_folder_holds_every_file_and_column(tmp_path):
    register_experiment("drift", drift_config(), analysis=lazyrl_testkit.analysis)
    run = run_experiment(drift_config(), out=tmp_path / "run", jobs=1)
    names = {p.name for p in run.iterdir()}
    assert {
        "config.json",
        "trials.csv",
        "summary.json",
        "returns_Drift-v0.png",
        "eval_score.png",
        "analysis.md",
    } <= names
    assert "errors.txt" not in names
    columns, rows = read_trials(run / "trials.csv")
    assert columns[: len(BASE_COLUMNS)] == list(BASE_COLUMNS)
    assert columns[len(BASE_COLUMNS) :] == [
        "out",
        "near",
        "steps_seen",
        "first_obs",
        "eval_return",
        "eval_score",
        "eval_failures",
    ]
    assert len(rows) == 2 * 2 * 3
    assert [(r["agent"], r["seed"], r["trial"]) for r in rows[:4]] == [
        ("steady", 0, 1),
        ("steady", 0, 2),
        ("steady", 0, 3),
        ("steady", 1, 1),
    ]
    steady = [r for r in rows if r["agent"] == "steady"]
    # the start schedule reached the agent: trials 1, 2, 3 start at 0.4, -0.3, 0.4
    assert [round(r["first_obs"], 6) for r in steady[:3]] == [0.4, -0.3, 0.4]
    assert all(r["first_obs"] is None for r in rows if r["agent"] == "random")
    # evaluation after trials 2 and 3 (every 2, and after the last)
    assert [r["trial"] for r in rows if r["eval_return"] is not None][:2] == [2, 3]
    assert all((r["eval_score"] is None) == (r["eval_return"] is None) for r in rows)
    assert all((r["eval_failures"] is None) == (r["eval_return"] is None) for r in rows)
    assert all(r["eval_failures"] in (0, 1, 2) for r in rows if r["eval_return"] is not None)

    summary = json.loads((run / "summary.json").read_text())
    env = summary["envs"]["Drift-v0"]
    assert env["eval"]["episodes"] == 2 and env["eval"]["reference"] == "steady"
    assert env["eval"]["r_ref"] > env["eval"]["r_zero"]  # pushing back beats holding still
    assert len(env["reference_lines"]["best"]["return_per_trial"]) == 3
    s = env["agents"]["steady"]
    assert s["return_all"]["n"] == 2 and s["failures"] == sum(r["failure"] for r in steady)
    assert set(s["events"]) == {"out", "near"}
    assert summary["claims"] == [
        {"claim": "steady ran", "measured": 2, "holds": True},
        {"claim": "random ran", "measured": 2, "holds": True},
    ]
    assert summary["errors"] == []
    meta = json.loads((run / "config.json").read_text())
    assert ExperimentConfig.from_dict(meta["config"]) == drift_config()
    assert meta["run"]["seeds"] == [0, 1] and meta["run"]["quick"] is False


def test_same_seed_same_trials_and_jobs_do_not_matter(tmp_path):
    cfg = drift_config()
    a = run_experiment(cfg, out=tmp_path / "a", jobs=1)
    b = run_experiment(cfg, out=tmp_path / "b", jobs=1)
    c = run_experiment(cfg, out=tmp_path / "c", jobs=2)
    assert _without_wall(a / "trials.csv") == _without_wall(b / "trials.csv")
    assert _without_wall(a / "trials.csv") == _without_wall(c / "trials.csv")
    # the control: other seeds give other returns
    d = run_experiment(drift_config(seed_values=(5, 6)), out=tmp_path / "d", jobs=1)
    ret = lambda p: [r["return"] for r in read_trials(p / "trials.csv")[1]]  # noqa: E731
    assert ret(a) != ret(d)


def test_pendulum_with_random_is_deterministic_across_jobs(tmp_path):
    a = run_experiment(_pendulum(), out=tmp_path / "a", jobs=1)
    b = run_experiment(_pendulum(), out=tmp_path / "b", jobs=2)
    assert _without_wall(a / "trials.csv") == _without_wall(b / "trials.csv")
    columns, rows = read_trials(a / "trials.csv")
    assert "steps_seen" in columns and len(rows) == 12
    assert all(r["length"] == 12 and r["failure"] == 0 for r in rows)


def test_plots_are_drawn_from_the_files_alone(tmp_path):
    run = run_experiment(drift_config(), out=tmp_path / "run", jobs=1)
    copy = tmp_path / "copy"
    copy.mkdir()
    for name in ("config.json", "trials.csv", "summary.json"):
        shutil.copy(run / name, copy / name)
    paths = plot_run(copy)
    assert sorted(p.name for p in paths) == ["eval_score.png", "returns_Drift-v0.png"]
    for p in paths:
        assert p.parent == copy and p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_a_failed_cell_keeps_the_others(tmp_path):
    cfg = drift_config(
        agents=(
            AgentConfig("bad", "steady", {"fail_at_trial": 2}),
            AgentConfig("random", "random"),
        ),
    )
    with pytest.raises(RunFailedError, match="planned failure") as info:
        run_experiment(cfg, out=tmp_path / "run", jobs=2)
    run = info.value.run_dir
    assert sorted(f["run"] for f in info.value.failures) == ["Drift-v0__bad__0", "Drift-v0__bad__1"]
    _, rows = read_trials(run / "trials.csv")
    assert len([r for r in rows if r["agent"] == "random"]) == 6
    assert [r["trial"] for r in rows if r["agent"] == "bad"] == [1, 1]  # what finished
    assert "planned failure" in (run / "errors.txt").read_text()
    summary = json.loads((run / "summary.json").read_text())
    assert len(summary["errors"]) == 2
    assert (run / "returns_Drift-v0.png").exists()


def test_non_strict_run_warns_and_returns(tmp_path):
    cfg = drift_config(agents=(AgentConfig("bad", "steady", {"fail_at_trial": 1}),))
    with pytest.warns(RuntimeWarning, match="failed"):
        run = run_experiment(cfg, out=tmp_path / "run", jobs=1, strict=False)
    assert (run / "summary.json").exists()


@pytest.mark.parametrize(
    ("cfg", "message"),
    [
        (lambda: drift_config(agents=(AgentConfig("s", "steady", {"speed": 1}),)), "speed"),
        (lambda: _pendulum(envs=(EnvConfig("Pendulum-v1", kwargs={"bogus": 1}),)), "bogus"),
        (lambda: drift_config(envs=(EnvConfig(DRIFT_ID, start_states=((0.1, 0.2),)),)),
         "start_states"),
    ],
)
def test_invalid_input_writes_nothing(tmp_path, cfg, message):
    with pytest.raises(ValueError, match=message):
        run_experiment(cfg(), out=tmp_path / "run", jobs=1)
    assert not (tmp_path / "run").exists()


def test_other_bad_arguments(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(ValueError, match="unknown experiment 'nope'"):
        run_experiment("nope")
    with pytest.raises(ValueError, match="jobs"):
        run_experiment(_pendulum(), jobs=0)
    with pytest.raises(ValueError, match="seeds"):
        run_experiment(_pendulum(), seeds=0)
    assert list(tmp_path.iterdir()) == []
    run = run_experiment(_pendulum(), seeds=1, trials=1, jobs=1)
    assert run.parent.name == "runs" and run.name.startswith("pend-")
    with pytest.raises(ValueError, match="already holds a run"):
        run_experiment(_pendulum(), out=run, jobs=1)


def test_a_json_file_is_an_experiment(tmp_path):
    path = tmp_path / "exp.json"
    path.write_text(json.dumps(_pendulum(name="fromfile").to_dict()))
    run = run_experiment(str(path), out=tmp_path / "run", trials=1, seeds=1, jobs=1)
    assert len(read_trials(run / "trials.csv")[1]) == 2
    # a run's config.json is an experiment too
    again = run_experiment(str(run / "config.json"), out=tmp_path / "again", jobs=1)
    assert _without_wall(again / "trials.csv") == _without_wall(run / "trials.csv")


def test_evaluation_without_a_reference_records_returns_only(tmp_path):
    run = run_experiment(_pendulum(eval_every=2, trials=3), out=tmp_path / "run", jobs=1)
    _, rows = read_trials(run / "trials.csv")
    assert [r["trial"] for r in rows if r["eval_return"] is not None][:2] == [2, 3]
    assert all(r["eval_score"] is None for r in rows)
    ev = json.loads((run / "summary.json").read_text())["envs"]["Pendulum-v1"]["eval"]
    assert ev["episodes"] == 5 and "r_ref" not in ev and ev["r_zero"] < 0
    assert (run / "eval_score.png").exists()


def test_an_interrupted_run_resumes_to_the_same_files(tmp_path):
    """Every finished task leaves a cell file; a resume keeps those, runs the rest (one of
    them from a corrupt file, reported) and rewrites the run files: trials.csv equals an
    uninterrupted run's."""
    from lazyrl.experiments import resume_run

    cfg = drift_config()
    whole = run_experiment(cfg, out=tmp_path / "whole", jobs=1)
    run = run_experiment(cfg, out=tmp_path / "cut", jobs=1)
    cells = sorted((run / "cells").glob("*.json"))
    assert [c.stem for c in cells] == sorted(
        ["Drift-v0__eval-baseline", *(f"Drift-v0__{a}__{s}" for a in ("steady", "random")
                                      for s in (0, 1)), "Drift-v0__ref-best__0",
         "Drift-v0__ref-best__1"])
    for name in ("trials.csv", "summary.json"):  # as if the run had been killed
        (run / name).unlink()
    (run / "cells" / "Drift-v0__random__1.json").unlink()
    (run / "cells" / "Drift-v0__steady__0.json").write_text("{not json")
    with pytest.warns(RuntimeWarning, match=r"Drift-v0__steady__0 \(it is not valid JSON"):
        resume_run(run, jobs=2)
    assert _without_wall(run / "trials.csv") == _without_wall(whole / "trials.csv")
    meta = json.loads((run / "config.json").read_text())
    assert meta["run"]["resumed"][-1]["kept"] == 5 and meta["run"]["resumed"][-1]["ran"] == 2
    # a second resume runs nothing and changes nothing
    resume_run(run, jobs=1)
    assert json.loads((run / "config.json").read_text())["run"]["resumed"][-1]["ran"] == 0
    assert _without_wall(run / "trials.csv") == _without_wall(whole / "trials.csv")


def test_a_partial_resume_writes_the_finished_cells_and_runs_nothing(tmp_path):
    from lazyrl.cli import main
    from lazyrl.experiments import resume_run

    cfg = drift_config()
    whole = run_experiment(cfg, out=tmp_path / "whole", jobs=1)
    run = run_experiment(cfg, out=tmp_path / "cut", jobs=1)
    for name in ("trials.csv", "summary.json"):
        (run / name).unlink()
    (run / "cells" / "Drift-v0__random__1.json").unlink()
    cells_before = sorted(p.name for p in (run / "cells").iterdir())
    assert main(["resume", str(run), "--partial"]) == 0
    assert sorted(p.name for p in (run / "cells").iterdir()) == cells_before  # ran nothing
    summary = json.loads((run / "summary.json").read_text())
    assert summary["missing"] == ["Drift-v0__random__1"]
    assert summary["envs"]["Drift-v0"]["agents"]["random"]["seeds"] == [0]
    rows = (run / "trials.csv").read_text().splitlines()
    whole_rows = (whole / "trials.csv").read_text().splitlines()
    assert len(rows) == len(whole_rows) - cfg.trials  # one seed's trials short
    resume_run(run, jobs=1)  # and it still finishes
    assert "missing" not in json.loads((run / "summary.json").read_text())
    assert _without_wall(run / "trials.csv") == _without_wall(whole / "trials.csv")


def test_failed_cells_are_not_kept_and_resume_refuses_a_folder_without_a_run(tmp_path):
    from lazyrl.cli import main
    from lazyrl.experiments import resume_run

    cfg = drift_config(agents=(AgentConfig("bad", "steady", {"fail_at_trial": 2}),))
    with pytest.raises(RunFailedError):
        run_experiment(cfg, out=tmp_path / "run", jobs=1)
    kept = {c.stem for c in (tmp_path / "run" / "cells").glob("*.json")}
    assert not any("__bad__" in k for k in kept) and "Drift-v0__eval-baseline" in kept
    with pytest.raises(RunFailedError, match="planned failure"):  # re-run, and fails again
        resume_run(tmp_path / "run", jobs=1)
    with pytest.raises(ValueError, match="no run to resume"):
        resume_run(tmp_path / "nothing")
    assert main(["resume", str(tmp_path / "nothing")]) == 2


def test_cells_record_their_platform_and_a_resume_elsewhere_says_so(tmp_path):
    """A cell is bit-for-bit repeatable only on one platform: each cell file records where
    it ran, the summary groups the cells by platform, and a resume that keeps cells from
    another platform (or from before platforms were recorded) warns."""
    from lazyrl.experiments import resume_run
    from lazyrl.experiments.provenance import platform_info

    here = platform_info()
    assert {"python", "numpy", "scipy", "gymnasium", "cpu", "blas"} <= set(here)
    run = run_experiment(drift_config(), out=tmp_path / "run", jobs=1)
    cell = run / "cells" / "Drift-v0__steady__0.json"
    assert json.loads(cell.read_text())["platform"] == here
    summary = json.loads((run / "summary.json").read_text())
    assert summary["platforms"] == [
        {"platform": here, "cells": 7, "examples": summary["platforms"][0]["examples"]}
    ]
    assert json.loads((run / "config.json").read_text())["run"]["platform"] == here

    data = json.loads(cell.read_text())
    data["platform"] = {**here, "cpu": "another CPU"}
    cell.write_text(json.dumps(data))
    old = run / "cells" / "Drift-v0__steady__1.json"
    data = json.loads(old.read_text())
    del data["platform"]  # a cell file from before platforms were recorded
    old.write_text(json.dumps(data))
    (run / "cells" / "Drift-v0__random__1.json").unlink()
    with pytest.warns(RuntimeWarning, match="2 of the 6 kept cells ran on another platform"):
        resume_run(run, jobs=1)
    groups = json.loads((run / "summary.json").read_text())["platforms"]
    assert sorted(g["cells"] for g in groups) == [1, 1, 5]
    assert {(g["platform"] or {}).get("cpu") for g in groups} == {here["cpu"], "another CPU",
                                                                 None}
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        resume_run(run, jobs=1)  # nothing left to run: no warning needed, none given


def test_platform_info_is_a_fresh_copy():
    from lazyrl.experiments.provenance import platform_info

    first = platform_info()
    first["cpu"] = "changed by a caller"
    assert platform_info()["cpu"] != "changed by a caller"


def test_cells_record_their_host_and_the_summary_counts_them(tmp_path):
    """Each cell names the machine it ran on; the summary counts cells per host and says
    when the cells came from several platforms (a fresh run on such a cluster warns too)."""
    import socket

    from lazyrl.experiments import resume_run

    run = run_experiment(drift_config(), out=tmp_path / "run", jobs=1)
    cell = run / "cells" / "Drift-v0__steady__0.json"
    assert json.loads(cell.read_text())["host"] == socket.gethostname()
    summary = json.loads((run / "summary.json").read_text())
    assert summary["hosts"] == {socket.gethostname(): 7}
    assert "platform_warning" not in summary

    data = json.loads(cell.read_text())
    data["host"], data["platform"]["cpu"] = "node-7", "another CPU"
    cell.write_text(json.dumps(data))
    (run / "cells" / "Drift-v0__random__1.json").unlink()
    with pytest.warns(RuntimeWarning, match="1 of the 6 kept cells ran on another platform"):
        resume_run(run, jobs=1)
    summary = json.loads((run / "summary.json").read_text())
    assert summary["hosts"] == {socket.gethostname(): 6, "node-7": 1}
    assert summary["platform_warning"].startswith("the cells ran on 2 different platforms")

    from lazyrl.experiments import preflight
    from lazyrl.experiments.cells import load_cells
    from lazyrl.experiments.results import write_results
    from lazyrl.experiments.runfiles import load_run
    from lazyrl.experiments.tasks import build_tasks

    cfg = drift_config()
    tasks = build_tasks(cfg.resolve(), preflight.env_specs(cfg.resolve()))
    kept = load_cells(run, tasks, partial=True)
    with pytest.warns(RuntimeWarning, match="the cells ran on 2 different platforms"):
        write_results(cfg.resolve(), run, tasks, kept, 0.0, warn_platforms=True)
    assert load_run(run).summary["hosts"]["node-7"] == 1
