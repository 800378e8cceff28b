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
from lazyrl_testkit import DRIFT_ID, install

from lazyrl.experiments import (
    AgentConfig,
    EnvConfig,
    EvalConfig,
    ExperimentConfig,
    ReferenceConfig,
    catalog,
    register_experiment,
    resume_run,
    run_experiment,
)


@pytest.fixture(autouse=True)
def _kit(monkeypatch):
    install()
    # experiments registered here stay in this test
    monkeypatch.setattr(catalog, "_EXPERIMENTS", dict(catalog._EXPERIMENTS))


def _drift(**kw) -> ExperimentConfig:
    base = dict(
        name="drift",
        envs=(
            EnvConfig(
                DRIFT_ID,
                start_states=((0.4,), (-0.3,)),
                evaluation=EvalConfig(
                    starts=((0.5,), (-0.5,)), reference=ReferenceConfig("steady", {"level": 1.0})
                ),
                reference_lines=(ReferenceConfig("steady", {"level": 1.0}, label="best"),),
            ),
        ),
        agents=(AgentConfig("steady", "steady", {"level": 0.3}), AgentConfig("random", "random")),
        trials=5,
        seeds=2,
        eval_every=2,
    )
    base.update(kw)
    return ExperimentConfig(**base)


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
    assert (run / "analysis.md").read_text() == "from the registry\n"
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
    monkeypatch.setattr(plots, "atomic_write", spy)  # the plots' PNGs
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


