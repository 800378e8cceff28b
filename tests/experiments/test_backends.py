"""The runner on dask.distributed and Ray: the same files as loky's, nothing lost when a
worker is killed, one clear error when the cluster cannot be reached (real engines, no
mocks)."""

from __future__ import annotations

import csv
import json
import os
import signal
import socket
import threading
import time
from pathlib import Path

import pytest

from lazyrl.cli import main
from lazyrl.experiments.backends import Backend, BackendUnavailableError, open_engine
from lazyrl.experiments.runner import run_experiment

distributed = pytest.importorskip("distributed")

# the equal-time agents plan for a wall-clock budget: their numbers depend on the load
_TIMED = ("ps@3ms", "dyna@3ms")


def _comparable(run: Path) -> list[list[str]]:
    """trials.csv without its wall-time columns and without the equal-time agents' rows."""
    with (run / "trials.csv").open(newline="") as fh:
        rows = list(csv.reader(fh))
    header = rows[0]
    keep = [i for i, c in enumerate(header)
            if c != "wall_s" and not c.endswith("_s") and c != "plan_ms_per_step"]
    agent = header.index("agent")
    return [[r[i] for i in keep] for r in rows if r[agent] not in _TIMED]


def _cells(run: Path) -> set[str]:
    return {p.stem for p in (run / "cells").glob("*.json")}


@pytest.fixture(scope="module")
def loky_runs(tmp_path_factory) -> dict[str, Path]:
    """The seeded references --quick and a small fig3 run on loky, the reference files."""
    root = tmp_path_factory.mktemp("loky")
    return {
        "references": run_experiment("references", out=root / "references", quick=True,
                                     jobs=2, progress=False),
        "fig3": run_experiment("fig3-prioritized-sweeping", out=root / "fig3", seeds=2,
                               trials=3, jobs=2, progress=False),
    }


@pytest.mark.slow
def test_dask_local_cluster_gives_loky_s_files(loky_runs, tmp_path):
    cluster = distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                       dashboard_address=None)
    with cluster:
        address = cluster.scheduler_address
        refs = run_experiment("references", out=tmp_path / "references", quick=True,
                              progress=False, backend="dask", scheduler=address)
        fig3 = run_experiment("fig3-prioritized-sweeping", out=tmp_path / "fig3", seeds=2,
                              trials=3, progress=False, backend="dask", scheduler=address)
    for name, run in (("references", refs), ("fig3", fig3)):
        assert _comparable(run) == _comparable(loky_runs[name]), name
        assert _cells(run) == _cells(loky_runs[name])
        meta = json.loads((run / "config.json").read_text())["run"]
        assert meta["backend"] == "dask" and meta["address"] == address
        summary = json.loads((run / "summary.json").read_text())
        assert summary["hosts"] == {socket.gethostname(): len(_cells(run))}
        assert len(summary["platforms"]) == 1


@pytest.mark.slow
def test_dask_without_a_scheduler_starts_its_own_cluster(loky_runs, tmp_path):
    run = run_experiment("references", out=tmp_path / "run", quick=True, jobs=2,
                         progress=False, backend="dask")
    assert _comparable(run) == _comparable(loky_runs["references"])
    assert json.loads((run / "config.json").read_text())["run"]["address"] is None


@pytest.mark.slow
def test_a_worker_killed_mid_cell_loses_no_cell(loky_runs, tmp_path):
    """SIGKILL one dask worker process while it runs a cell: the scheduler reruns that cell
    on the other worker (the nanny restarts the killed one) and the run ends with every
    cell and loky's trials.csv."""
    out = tmp_path / "run"
    cluster = distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                       dashboard_address=None)
    killed: dict[str, object] = {}
    with cluster, distributed.Client(cluster) as client:
        pids = client.run(os.getpid)

        def kill_one_mid_cell() -> None:
            deadline = time.monotonic() + 120
            while time.monotonic() < deadline and not killed:
                # a worker busy with a cell whose file is not written yet
                for worker, keys in client.processing().items():
                    mine = [k for k in keys if str(k).startswith("lazyrl-")
                            and "Tailgating" in str(k)]
                    if mine and len(_cells(out) if out.exists() else ()) > 0:
                        cell = str(mine[0]).split("-", 2)[2]
                        if cell not in (_cells(out)):
                            os.kill(pids[worker], signal.SIGKILL)
                            killed.update(pid=pids[worker], cell=cell)
                            return
                time.sleep(0.05)

        killer = threading.Thread(target=kill_one_mid_cell, daemon=True)
        killer.start()
        run = run_experiment("references", out=out, quick=True, progress=False,
                             backend="dask", scheduler=cluster.scheduler_address)
        killer.join(timeout=5)
        after = client.run(os.getpid)
    assert killed, "no worker was killed: the test did not test anything"
    assert killed["pid"] not in after.values()  # that process is gone, replaced
    assert killed["cell"] in _cells(run)  # the killed cell ran again elsewhere
    assert _cells(run) == _cells(loky_runs["references"])
    assert _comparable(run) == _comparable(loky_runs["references"])
    summary = json.loads((run / "summary.json").read_text())
    assert summary["errors"] == []


def test_an_unreachable_scheduler_is_one_line_and_exit_2_before_any_work(tmp_path, capsys):
    with socket.socket() as s:  # a port nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    out = tmp_path / "run"
    rc = main(["run", "references", "--quick", "--out", str(out), "--backend", "dask",
               "--scheduler", f"tcp://127.0.0.1:{port}", "--quiet"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2
    assert len(err) == 1 and err[0].startswith("lazyrl: error: cannot reach the dask "
                                               f"scheduler at tcp://127.0.0.1:{port}")
    assert not out.exists()  # nothing written


@pytest.mark.parametrize(("args", "names"), [
    (["--scheduler", "tcp://h:8786"], "--scheduler"),
    (["--backend", "ray", "--scheduler", "tcp://h:8786"], "--scheduler"),
    (["--backend", "dask", "--address", "h:6379"], "--address"),
    (["--backend", "spark"], "invalid choice"),
])
def test_engine_options_that_do_not_go_together_are_refused(args, names, tmp_path, capsys):
    out = tmp_path / "run"
    rc = main(["run", "references", "--quick", "--out", str(out), *args])
    assert rc == 2 and names in capsys.readouterr().err
    assert not out.exists()


def test_backend_names_and_addresses_are_checked():
    with pytest.raises(ValueError, match="backend must be one of loky, dask, ray"):
        Backend("spark")
    with pytest.raises(ValueError, match="loky runs on this machine"):
        Backend("loky", "tcp://h:8786")
    with pytest.raises(ValueError, match="non-empty"):
        Backend("dask", " ")
    assert Backend("dask", "tcp://h:8786").record() == {"backend": "dask",
                                                        "address": "tcp://h:8786"}


def test_a_missing_engine_package_names_its_extra(monkeypatch):
    import builtins

    real = builtins.__import__

    def no_ray(name, *a, **kw):
        if name == "ray" or name.startswith("ray."):
            raise ImportError("No module named 'ray'")
        return real(name, *a, **kw)

    monkeypatch.setattr(builtins, "__import__", no_ray)
    with pytest.raises(BackendUnavailableError, match=r"pip install 'lazyrl\[ray\]'"):
        with open_engine(Backend("ray"), 1):
            pass


@pytest.mark.slow
def test_ray_local_gives_loky_s_files(loky_runs, tmp_path):
    pytest.importorskip("ray")
    runs = {
        "references": run_experiment("references", out=tmp_path / "references", quick=True,
                                     jobs=2, progress=False, backend="ray"),
        "fig3": run_experiment("fig3-prioritized-sweeping", out=tmp_path / "fig3", seeds=2,
                               trials=3, jobs=2, progress=False, backend="ray"),
    }
    for name, run in runs.items():
        assert _comparable(run) == _comparable(loky_runs[name]), name
        assert json.loads((run / "config.json").read_text())["run"]["backend"] == "ray"
