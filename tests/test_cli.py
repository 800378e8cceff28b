"""The ``lazyrl`` command line (as a subprocess where it matters) and the bench dispatcher."""

from __future__ import annotations

import importlib.util
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

import lazyrl
from lazyrl import bench
from lazyrl.agents.registry import agent_spec
from lazyrl.bench import run_benchmark
from lazyrl.bench._common import format_table, machine_info, timeit
from lazyrl.cli import main

_ENV_MODULES = ("cart_centering", "cart_pole", "lane_following", "tailgating")
_HAVE_ENVS = all(importlib.util.find_spec(f"lazyrl.envs.{m}") for m in _ENV_MODULES)


def _lazyrl(*args: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "PYTHONWARNINGS": "ignore::DeprecationWarning"}
    return subprocess.run(
        [sys.executable, "-m", "lazyrl", *args],
        cwd=cwd,
        capture_output=True,
        text=True,
        env=env,
        timeout=300,
        check=False,
    )


def _experiment_file(tmp_path: Path, **changes) -> Path:
    exp = {
        "name": "tiny",
        "envs": [{"id": "Pendulum-v1", "kwargs": {"max_episode_steps": 10}}],
        "agents": [{"label": "random", "agent": "random"}],
        "trials": 5,
        "seeds": 3,
    }
    exp.update(changes)
    path = tmp_path / "tiny.json"
    path.write_text(json.dumps(exp))
    return path


def test_list_shows_envs_agents_and_experiments(tmp_path):
    out = _lazyrl("list", cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    for env_id in lazyrl.ENV_IDS:
        assert env_id in out.stdout
    builtins = [n for n in lazyrl.list_agents() if isinstance(agent_spec(n).factory, str)]
    assert "random" in builtins and "lqr" in builtins
    for name in builtins:  # (agents registered by other tests live only in this process)
        assert f"{name} " in out.stdout and agent_spec(name).summary in out.stdout
    assert "references" in out.stdout and "[reproduce]" in out.stdout


def test_run_then_plot_in_separate_processes(tmp_path):
    exp = _experiment_file(tmp_path)
    out = _lazyrl(
        "run",
        str(exp),
        "--seeds",
        "2",
        "--trials",
        "2",
        "--jobs",
        "1",
        "--out",
        "run",
        cwd=tmp_path,
    )
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "results in run"
    run = tmp_path / "run"
    lines = (run / "trials.csv").read_text().splitlines()
    assert lines[0].startswith("env,agent,seed,trial,return,length,wall_s,failure")
    assert len(lines) == 1 + 2 * 2
    before = (run / "returns_Pendulum-v1.png").stat().st_mtime_ns
    plotted = _lazyrl("plot", "run", cwd=tmp_path)
    assert plotted.returncode == 0, plotted.stderr
    assert plotted.stdout.strip() == f"wrote {Path('run') / 'returns_Pendulum-v1.png'}"
    assert (run / "returns_Pendulum-v1.png").stat().st_mtime_ns >= before


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["run", "nope"], "unknown experiment 'nope'"),
        (["run", "{exp}", "--seeds", "0"], "--seeds"),
        (["run", "{exp}", "--trials", "-3"], "--trials"),
        (["run", "{exp}", "--jobs", "x"], "--jobs"),
        (["run", "{exp}", "--bogus"], "--bogus"),
        (["run", "{exp}", "--env", "Nope-v0"], "Nope-v0"),
        (["run", "{exp}", "--agent", "zz"], "zz"),
        (["run", "{bad}"], "unknown agent 'ghost'"),
        (["plot", "{empty}"], "trials.csv"),
        (["plot", "{tmp}/missing"], "does not exist"),
        (["reproduce", "--jobs", "0"], "--jobs"),
        (["bench", "nope"], "unknown benchmark 'nope'"),
        (["frobnicate"], "frobnicate"),
    ],
)
def test_bad_input_exits_2_with_one_line_and_writes_nothing(
    tmp_path, capsys, monkeypatch, args, needle
):
    monkeypatch.chdir(tmp_path)
    exp = _experiment_file(tmp_path)
    bad_dir = tmp_path / "bad"
    bad_dir.mkdir()
    bad = _experiment_file(bad_dir, agents=[{"label": "g", "agent": "ghost"}])
    (tmp_path / "empty").mkdir()
    fill = {"exp": str(exp), "bad": str(bad), "empty": "empty", "tmp": str(tmp_path)}
    argv = [a.format(**fill) for a in args]
    if argv[0] in ("run", "reproduce"):
        argv += ["--out", "out"]
    before = sorted(p.name for p in tmp_path.iterdir())
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("lazyrl: error:"), err
    assert needle in err
    assert sorted(p.name for p in tmp_path.iterdir()) == before  # nothing written


def test_bad_input_as_a_subprocess(tmp_path):
    out = _lazyrl("run", "nope", "--out", "x", cwd=tmp_path)
    assert out.returncode == 2
    assert out.stderr.count("\n") == 1 and "unknown experiment 'nope'" in out.stderr
    assert list(tmp_path.iterdir()) == []
    out = _lazyrl("run", "references", "--seeds", "0", cwd=tmp_path)
    assert out.returncode == 2 and out.stderr.count("\n") == 1
    assert list(tmp_path.iterdir()) == []


def test_help_exits_0(capsys):
    assert main(["--help"]) == 0
    assert "reproduce" in capsys.readouterr().out


@pytest.mark.skipif(not _HAVE_ENVS, reason="the lazyrl env modules are not written yet")
def test_run_references_on_one_env(tmp_path):
    out = _lazyrl(
        "run",
        "references",
        "--quick",
        "--env",
        "CartCentering-v0",
        "--jobs",
        "1",
        "--out",
        "cc",
        cwd=tmp_path,
    )
    assert out.returncode == 0, out.stderr
    summary = json.loads((tmp_path / "cc" / "summary.json").read_text())
    assert list(summary["envs"]) == ["CartCentering-v0"]
    assert sorted(summary["envs"]["CartCentering-v0"]["agents"]) == ["lqr", "random"]
    # it ends with the claims table, which analysis.md holds too; off a terminal, stderr
    # has one progress line per finished cell
    n = len(summary["claims"])
    assert n > 0 and f"Claims ({n} held, 0 failed, 0 untested):" in out.stdout
    assert "| lqr never fails on CartCentering-v0 |" in out.stdout
    assert "#### Claims (" in (tmp_path / "cc" / "analysis.md").read_text()
    lines = [x for x in out.stderr.splitlines() if x.startswith("[references] ")]
    assert len(lines) == len(list((tmp_path / "cc" / "cells").glob("*.json")))
    assert lines[-1].endswith(", done")


# -- the bench dispatcher -------------------------------------------------------------

_FAKE = """
def run(quick=False):
    n = 10 if quick else 1000
    return {"name": "fake", "machine": {"note": "from the module"},
            "rows": [{"case": "a", "n": n, "seconds": 0.00123456},
                     {"case": "longer case", "n": 2 * n, "seconds": 12.5, "extra": None}],
            "notes": ["a fake benchmark"]}
"""


@pytest.fixture
def fake_bench(tmp_path, monkeypatch):
    (tmp_path / "fake_lazyrl_bench.py").write_text(_FAKE)
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setitem(bench.BENCHMARKS, "fake", "fake_lazyrl_bench")
    return tmp_path


def test_bench_dispatches_and_writes_json(fake_bench, capsys, monkeypatch):
    monkeypatch.chdir(fake_bench)
    assert main(["bench", "fake", "--quick"]) == 0
    data = json.loads((fake_bench / "bench-fake.json").read_text())
    assert data["name"] == "fake" and data["quick"] is True
    assert data["rows"][0]["n"] == 10
    assert data["machine"]["note"] == "from the module"
    for key in ("python", "numpy", "scipy", "cpu_count", "platform", "date"):
        assert data["machine"][key]
    out = capsys.readouterr().out
    assert "longer case" in out and "note: a fake benchmark" in out
    assert out.strip().endswith("wrote bench-fake.json")
    path = run_benchmark("fake", out=fake_bench / "sub" / "b.json", echo=False)
    assert json.loads(path.read_text())["rows"][0]["n"] == 1000


def test_bench_not_written_yet_names_the_available_ones(fake_bench, monkeypatch):
    monkeypatch.setitem(bench.BENCHMARKS, "later", "lazyrl.bench.not_written_module")
    with pytest.raises(ValueError, match=r"not written yet.*available: .*fake"):
        run_benchmark("later", out=fake_bench / "x.json")
    assert not (fake_bench / "x.json").exists()
    assert "fake" in bench.available_benchmarks()


def test_format_table_aligns_columns():
    text = format_table(
        [{"case": "a", "n": 10, "s": 0.00123456}, {"case": "bbb", "n": 2000, "s": None, "x": True}]
    )
    lines = text.splitlines()
    assert lines[0].split() == ["case", "n", "s", "x"]
    assert len({len(line) for line in lines[:3]}) <= 2
    assert lines[2].startswith("a   ") and "0.001235" in lines[2]
    assert lines[3].split() == ["bbb", "2000", "-", "True"]
    # numbers right-aligned: the ends of the n column line up
    end = lines[0].index("n") + 1
    assert lines[2][:end].endswith("10") and lines[3][:end].endswith("2000")


def test_timeit_calls_the_function_repeat_times_number():
    calls = []
    t = timeit(lambda: calls.append(1), repeat=3, number=4)
    assert len(calls) == 12
    assert 0.0 <= t.best <= t.median
    with pytest.raises(ValueError, match="repeat"):
        timeit(lambda: None, repeat=0)
    assert machine_info()["cpu_count"] == os.cpu_count()


def test_version_and_no_abbreviations(tmp_path, capsys):
    assert main(["--version"]) == 0
    assert capsys.readouterr().out.strip() == f"lazyrl {lazyrl.__version__}"
    # "--seed 2" is not "--seeds 2": refused, nothing written
    out = tmp_path / "run"
    assert main(["run", "references", "--seed", "2", "--out", str(out)]) == 2
    assert "unrecognized arguments: --seed 2" in capsys.readouterr().err
    assert main(["reproduce", "--qui", "--out", str(out)]) == 2
    assert not out.exists()


def test_reproduce_refuses_a_file_or_a_run_folder_as_out(tmp_path, capsys):
    afile = tmp_path / "afile"
    afile.write_text("mine")
    run = tmp_path / "run"
    run.mkdir()
    (run / "config.json").write_text("{}")
    for out, needle in ((afile, "is not a folder"), (afile / "sub", "its parent"),
                        (run, "is a run folder (config.json)")):
        assert main(["reproduce", "--quick", "--out", str(out)]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and needle in err, err
    assert afile.read_text() == "mine" and sorted(p.name for p in run.iterdir()) == [
        "config.json"]
    assert main(["run", "references", "--out", str(afile / "x")]) == 2
    assert "its parent" in capsys.readouterr().err


def test_a_wide_table_is_split_into_blocks_of_at_most_100_columns():
    rows = [{"agent": f"agent {i}", **{f"a_long_column_name_{j}": 1234.5678 * (i + j)
                                       for j in range(12)}} for i in range(3)]
    text = format_table(rows)
    lines = text.splitlines()
    assert max(len(x) for x in lines) <= 100
    blocks = text.split("\n\n")
    assert len(blocks) > 1 and all(b.startswith("agent") for b in blocks)
    # every column is in exactly one block, every row in every block
    for j in range(12):
        assert sum(bool(re.search(rf"\ba_long_column_name_{j}\b", b)) for b in blocks) == 1
    assert all(sum(x.startswith("agent 2") for x in b.splitlines()) == 1 for b in blocks)
    narrow = format_table(rows[:1], width=10_000)
    assert "\n\n" not in narrow
