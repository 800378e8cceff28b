"""Run folders are data: they name no code, lose no rows and say what is wrong with them.

Each test crafts the file a careless or hostile user could hand over (a ``config.json``
naming a module, a cell cut short, an edited config, a strict umask, a truncated file) and
checks what the runner, ``lazyrl plot`` and ``lazyrl resume`` make of it. (A killed parallel
run: ``test_workers.py``.)
"""

from __future__ import annotations

import json
import os
import stat
import subprocess
import sys
from pathlib import Path

import pytest
from lazyrl_testkit import drift_config, install

from lazyrl.cli import main
from lazyrl.experiments import (
    AgentConfig,
    EnvConfig,
    ExperimentConfig,
    catalog,
    register_experiment,
    resume_run,
    run_experiment,
)
from lazyrl.experiments.results import read_trials


@pytest.fixture(autouse=True)
def _kit(monkeypatch):
    install()
    # experiments registered here stay in this test
    monkeypatch.setattr(catalog, "_EXPERIMENTS", dict(catalog._EXPERIMENTS))


def _drift(**kw) -> ExperimentConfig:
    return drift_config(**{"trials": 5, **kw})


def _pendulum(name: str = "pend") -> ExperimentConfig:
    return ExperimentConfig(
        name,
        envs=(EnvConfig("Pendulum-v1", kwargs={"max_episode_steps": 5}),),
        agents=(AgentConfig("random", "random"),),
        trials=2,
        seeds=1,
    )


def _lazyrl(*args: str, cwd: Path, timeout: float = 120) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "PYTHONWARNINGS": "ignore::DeprecationWarning"}
    return subprocess.run(
        [sys.executable, "-m", "lazyrl", *args],
        cwd=cwd, capture_output=True, text=True, env=env, timeout=timeout, check=False,
    )


def _without_wall(path: Path) -> list[list[str]]:
    rows = [line.split(",") for line in path.read_text().splitlines()]
    i = rows[0].index("wall_s")
    return [r[:i] + r[i + 1 :] for r in rows]


def _snapshot(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*"))
            if p.is_file()}


# -- 1. a run folder names no code ------------------------------------------------------


def _plant(folder: Path, marker: Path) -> None:
    """A ``.pth`` file whose import line creates ``marker``: ``site.addsitedir(folder)``
    would run it."""
    (folder / "evil.pth").write_text(
        f"import pathlib; pathlib.Path({str(marker)!r}).write_text('ran')\n")


def test_a_run_folder_naming_a_module_as_its_analysis_runs_no_code(tmp_path):
    """``"analysis": "site:addsitedir"`` in config.json, a ``.pth`` beside it: neither
    ``lazyrl plot``, ``lazyrl resume`` nor ``lazyrl run`` of that config imports it."""
    run = run_experiment(_pendulum(), out=tmp_path / "run", jobs=1, progress=False)
    marker = tmp_path / "MARKER"
    _plant(run, marker)
    meta = json.loads((run / "config.json").read_text())
    meta["config"]["analysis"] = "site:addsitedir"
    (run / "config.json").write_text(json.dumps(meta))

    plotted = _lazyrl("plot", str(run), cwd=tmp_path)
    assert not marker.exists(), "lazyrl plot ran the code a run folder named"
    assert plotted.returncode == 0, plotted.stderr
    assert "'site:addsitedir'" in plotted.stderr and "not imported" in plotted.stderr
    assert "returns_Pendulum-v1.png" in plotted.stdout

    resumed = _lazyrl("resume", str(run), cwd=tmp_path)
    assert not marker.exists(), "lazyrl resume ran the code a run folder named"
    assert resumed.returncode == 0, resumed.stderr
    assert "'site:addsitedir'" in resumed.stderr and "not imported" in resumed.stderr

    # a config file given to `lazyrl run`, into a folder that holds the .pth
    exp = tmp_path / "exp.json"
    exp.write_text(json.dumps(meta["config"]))
    target = tmp_path / "target"
    target.mkdir()
    _plant(target, marker)
    ran = _lazyrl("run", str(exp), "--out", str(target), "--quiet", cwd=tmp_path)
    assert not marker.exists(), "lazyrl run ran the code its config file named"
    assert ran.returncode == 0, ran.stderr
    assert "not imported" in ran.stderr
    # the control: the .pth does run code when its folder is added as a site directory
    subprocess.run([sys.executable, "-c", f"import site; site.addsitedir({str(target)!r})"],
                   check=True)
    assert marker.read_text() == "ran"


def test_analyses_are_found_by_experiment_name_in_the_registry(tmp_path):
    from lazyrl.experiments.runner import reanalyze

    def hook(run_dir):
        return [{"claim": "hooked", "holds": True}], "from the registry\n"

    register_experiment("pend", _pendulum(), analysis=hook)
    run = run_experiment(_pendulum(), out=tmp_path / "a", jobs=1, progress=False)
    text = (run / "analysis.md").read_text()
    assert text.startswith("from the registry\n")  # the hook's markdown, then its claims
    assert "#### Claims (1 held, 0 failed, 0 untested)" in text and "| hooked | held |" in text
    meta = json.loads((run / "config.json").read_text())
    assert "analysis" not in meta["config"]  # the file names no code
    # the same experiment under a name with no registered analysis gets none
    other = run_experiment(_pendulum("other"), out=tmp_path / "b", jobs=1, progress=False)
    assert not (other / "analysis.md").exists()
    assert reanalyze(other) is None
    assert reanalyze(run) == run / "analysis.md"
    # a built-in experiment's registered analysis is the one a run folder of it gets
    assert catalog.get_analysis("references") is catalog.analyze_references
    assert catalog.get_analysis("nope") is None


# -- 2. a cell that does not match its run is run again -----------------------------------


def test_a_cell_that_does_not_match_the_run_is_run_again_with_a_warning(tmp_path):
    cfg = _drift()
    whole = run_experiment(cfg, out=tmp_path / "whole", jobs=1, progress=False)
    run = run_experiment(cfg, out=tmp_path / "cut", jobs=1, progress=False)
    cells = run / "cells"

    def edit(name, change):
        path = cells / f"{name}.json"
        data = json.loads(path.read_text())
        change(data)
        path.write_text(json.dumps(data))

    edit("Drift-v0__steady__0", lambda d: d.update(records=d["records"][:3]))  # 3 of 5
    edit("Drift-v0__steady__1", lambda d: d.update(seed=7))
    edit("Drift-v0__random__0", lambda d: d.update(agent="steady"))
    edit("Drift-v0__random__1", lambda d: d["config"]["agent"]["params"].update(level=0.9))
    edit("Drift-v0__ref-best__0", lambda d: d.pop("config_sha256"))  # as older cells were
    edit("Drift-v0__eval-baseline", lambda d: d.update(baseline={}))
    untouched = (cells / "Drift-v0__ref-best__1.json").read_bytes()
    before = _snapshot(run)
    # a partial resume runs nothing: it would drop their rows, so it refuses
    with pytest.raises(ValueError, match=r"6 cell file\(s\) in .* do not match the run: .*"
                                         r"Drift-v0__steady__0 \(it holds 3 of 5 trials\)"):
        resume_run(run, jobs=1, partial=True)
    assert _snapshot(run) == before
    with pytest.warns(RuntimeWarning) as caught:
        resume_run(run, jobs=1, progress=False)
    text = " ".join(str(w.message) for w in caught)
    assert "6 cell file(s) do not match the run" in text
    assert "Drift-v0__steady__0 (it holds 3 of 5 trials)" in text
    assert "Drift-v0__steady__1 (it is seed 7, not 1)" in text
    assert "Drift-v0__random__0 (it is agent 'steady'" in text
    assert "Drift-v0__random__1 (it ran under another config" in text
    assert "Drift-v0__ref-best__0 (it records no config hash" in text
    assert "Drift-v0__eval-baseline (" in text
    # every row is back, as in the uninterrupted run, and the kept cell was not rewritten
    assert _without_wall(run / "trials.csv") == _without_wall(whole / "trials.csv")
    assert (cells / "Drift-v0__ref-best__1.json").read_bytes() == untouched
    # nothing saved is lost: the rejected files are kept aside
    assert sorted(p.name for p in (cells / "rejected").iterdir()) == sorted(
        f"{n}.json" for n in ("Drift-v0__steady__0", "Drift-v0__steady__1",
                              "Drift-v0__random__0", "Drift-v0__random__1",
                              "Drift-v0__ref-best__0", "Drift-v0__eval-baseline"))
    summary = json.loads((run / "summary.json").read_text())
    assert summary["envs"]["Drift-v0"]["agents"]["steady"]["trials"] == {"0": 5, "1": 5}


def test_a_cell_records_the_hash_of_what_it_ran(tmp_path):
    """The hash covers what decides a cell's numbers, not where or when it ran."""
    from lazyrl.experiments.results import sha256_of

    a = run_experiment(_drift(), out=tmp_path / "a", jobs=1, progress=False)
    b = run_experiment(_drift(description="other words", last_trials=3), out=tmp_path / "b",
                       jobs=1, progress=False)
    c = run_experiment(_drift(agents=(AgentConfig("steady", "steady", {"level": 0.4}),
                                      AgentConfig("random", "random"))),
                       out=tmp_path / "c", jobs=1, progress=False)
    cell = lambda d, n: json.loads((d / "cells" / f"{n}.json").read_text())  # noqa: E731
    steady, rnd = "Drift-v0__steady__0", "Drift-v0__random__0"
    assert cell(a, steady)["config_sha256"] == sha256_of(cell(a, steady)["config"])
    assert cell(a, steady)["config_sha256"] == cell(b, steady)["config_sha256"]
    assert cell(a, steady)["config_sha256"] != cell(c, steady)["config_sha256"]
    assert cell(a, rnd)["config_sha256"] == cell(c, rnd)["config_sha256"]
    assert cell(a, steady)["config_sha256"] != cell(a, "Drift-v0__steady__1")["config_sha256"]
    assert "platform" not in cell(a, steady)["config"]


# -- 3. an edited config.json is refused ------------------------------------------------


def test_resume_refuses_an_edited_config_and_fresh_starts_a_new_folder(tmp_path, capsys):
    run = run_experiment(_drift(), out=tmp_path / "run", jobs=1, progress=False)
    (run / "cells" / "Drift-v0__random__1.json").unlink()  # as if killed
    meta = json.loads((run / "config.json").read_text())
    meta["config"]["trials"] = 7
    meta["config"]["agents"][0]["params"]["level"] = 0.5
    (run / "config.json").write_text(json.dumps(meta, indent=2))
    before = _snapshot(run)

    assert main(["resume", str(run)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("lazyrl: error:"), err
    assert "config.json" in err and "edited" in err
    assert "trials (5 → 7)" in err and "agents[steady].params.level (0.3 → 0.5)" in err
    assert "--fresh" in err
    assert _snapshot(run) == before  # refused: nothing deleted, nothing rewritten
    with pytest.raises(ValueError, match="edited"):
        resume_run(run, jobs=1, partial=True)
    assert _snapshot(run) == before

    fresh = tmp_path / "fresh"
    assert main(["resume", str(run), "--fresh", "--out", str(fresh), "--quiet"]) == 0
    assert capsys.readouterr().out.strip() == f"results in {fresh}"
    _, rows = read_trials(fresh / "trials.csv")
    assert {r["trial"] for r in rows} == set(range(1, 8)) and len(rows) == 2 * 2 * 7
    new_meta = json.loads((fresh / "config.json").read_text())
    assert new_meta["config"]["trials"] == 7 and new_meta["run"]["fresh_from"] == str(run)
    assert _snapshot(run) == before  # the old folder is left as it was
    assert main(["resume", str(fresh)]) == 0  # and the new one resumes normally
    assert "--fresh" in _help(capsys, "resume")


def _help(capsys, command: str) -> str:
    assert main([command, "--help"]) == 0
    return capsys.readouterr().out


def test_resume_options_that_do_not_go_together_are_refused(tmp_path, capsys):
    run = run_experiment(_drift(trials=2), out=tmp_path / "run", jobs=1, progress=False)
    assert main(["resume", str(run), "--fresh", "--partial"]) == 2
    assert "--partial" in capsys.readouterr().err
    assert main(["resume", str(run), "--out", str(tmp_path / "x")]) == 2
    assert "--fresh" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()


# -- 5. every file is written atomically, with the umask's modes --------------------------


@pytest.mark.parametrize("umask", [0o022, 0o027])
def test_every_file_of_a_run_is_written_atomically_with_the_umask_modes(
    tmp_path, monkeypatch, umask
):
    import lazyrl._files as files
    from lazyrl.experiments import plots
    from lazyrl.experiments.report import write_report

    written: list[Path] = []
    real = files.atomic_write

    def spy(path, write):
        written.append(Path(path).resolve())
        return real(path, write)

    monkeypatch.setattr(files, "atomic_write", spy)  # what atomic_write_text calls
    monkeypatch.setattr(plots, "atomic_write", spy, raising=False)  # the PNGs
    register_experiment("drift", _drift(), analysis=lambda d: ([], "analysed\n"))
    cfg = _drift(agents=(AgentConfig("steady", "steady", {"level": 0.3}),
                         AgentConfig("bad", "steady", {"fail_at_trial": 2})), seeds=1)
    old = os.umask(umask)
    try:
        with pytest.warns(RuntimeWarning, match="failed"):
            run = run_experiment(cfg, out=tmp_path / "drift", jobs=1, progress=False,
                                 strict=False)
        with pytest.warns(RuntimeWarning, match="failed"):
            resume_run(run, jobs=1, progress=False, strict=False)
        write_report(tmp_path, ["drift"], quick=False)
    finally:
        os.umask(old)
    files_made = sorted(p for p in tmp_path.rglob("*") if p.is_file())
    names = {p.name for p in files_made}
    assert {"config.json", "trials.csv", "summary.json", "analysis.md", "errors.txt",
            "returns_Drift-v0.png", "eval_score.png", "report.md",
            "Drift-v0__steady__0.json"} <= names
    modes = {str(p.relative_to(tmp_path)): oct(stat.S_IMODE(p.stat().st_mode))
             for p in files_made}
    assert set(modes.values()) == {oct(0o666 & ~umask)}, modes
    not_atomic = [str(p) for p in files_made if p.resolve() not in written]
    assert not not_atomic, f"written without lazyrl._files: {not_atomic}"
    assert not [p for p in files_made if p.name.endswith(".tmp")]


# -- 6. bad files are refused, naming the file -------------------------------------------


def test_bad_run_files_are_refused_naming_the_file_and_nothing_is_lost(tmp_path, capsys):
    run = run_experiment(_drift(trials=2), out=tmp_path / "run", jobs=1, progress=False)
    good = {name: (run / name).read_bytes() for name in ("config.json", "trials.csv",
                                                         "summary.json")}

    def refused(command: str, *needles: str) -> None:
        before = _snapshot(run)
        assert main([command, str(run)]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and err.startswith("lazyrl: error:"), err
        for needle in needles:
            assert needle in err, err
        assert _snapshot(run) == before  # nothing deleted, nothing rewritten

    def restore() -> None:
        for name, data in good.items():
            (run / name).write_bytes(data)

    (run / "config.json").write_bytes(good["config.json"][:40])  # cut short
    refused("plot", "config.json", "not valid JSON")
    refused("resume", "config.json", "not valid JSON")
    (run / "config.json").write_bytes(b"\xff\xfe binary")
    refused("plot", "config.json", "UTF-8")
    refused("resume", "config.json", "UTF-8")
    meta = json.loads(good["config.json"])
    meta["config"]["trials"] = "many"
    (run / "config.json").write_text(json.dumps(meta))
    refused("resume", "config.json", "trials")
    meta = json.loads(good["config.json"])
    meta["config"]["envs"] = "Drift"
    (run / "config.json").write_text(json.dumps(meta))
    refused("plot", "config.json", "envs")
    restore()

    lines = good["trials.csv"].decode().splitlines()
    (run / "trials.csv").write_text("\n".join([*lines[:2], lines[2] + ",1,2", *lines[3:]]))
    refused("plot", "trials.csv", "line 3", "fields")
    (run / "trials.csv").write_text("\n".join([*lines[:2], lines[2].replace(",0,", ",x,", 1),
                                               *lines[3:]]))
    refused("plot", "trials.csv", "line 3")
    (run / "trials.csv").write_text("\n".join([*lines, lines[1]]))
    refused("plot", "trials.csv", "repeats")
    restore()
    (run / "summary.json").write_text("[1, 2]")
    refused("plot", "summary.json", "object")
    restore()

    # a cell file that is not JSON: a warning naming it, the task runs again, the bytes kept
    cell = run / "cells" / "Drift-v0__steady__0.json"
    cell.write_bytes(b'{"name": "Drift-v0__ste')
    with pytest.warns(RuntimeWarning, match=r"Drift-v0__steady__0 \(it is not valid JSON"):
        resume_run(run, jobs=1, progress=False)
    assert json.loads(cell.read_text())["name"] == "Drift-v0__steady__0"
    assert (run / "cells" / "rejected" / cell.name).read_bytes() == b'{"name": "Drift-v0__ste'
