"""Run an experiment: every (env, agent, seed) cell in parallel, into a run folder.

The runner runs seeds × agents as independent tasks (:mod:`~lazyrl.experiments.tasks`)
on worker processes, one BLAS thread each, so that results do not depend on ``jobs``
(:mod:`~lazyrl.experiments.workers`); shows a progress bar; and writes ``config.json``,
one cell file per finished task (:mod:`~lazyrl.experiments.cells`), then ``trials.csv``,
``summary.json``, the plots and the analysis (:mod:`~lazyrl.experiments.results`). Cells
are named ``{env}__{agent}__{seed}``. A cell that fails does not lose the others: what
finished is written and the failures are reported. Everything is checked before anything
is written (:mod:`~lazyrl.experiments.preflight`). See docs/design.md
§7.2.
"""

from __future__ import annotations

import os
import sys
import time
import warnings
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from lazyrl.experiments import cells, preflight
from lazyrl.experiments.analysis import run_analysis
from lazyrl.experiments.backends import Backend, BackendUnavailableError, Engine, open_engine
from lazyrl.experiments.catalog import get_analysis, legacy_analysis_notice
from lazyrl.experiments.config import ExperimentConfig
from lazyrl.experiments.jsonio import write_json
from lazyrl.experiments.preflight import load_experiment
from lazyrl.experiments.results import write_analysis, write_results, write_run_config
from lazyrl.experiments.runfiles import CONFIG_FILE, SUMMARY_FILE, load_run
from lazyrl.experiments.tasks import Task, TaskResult, build_tasks
from lazyrl.experiments.warmup import warm_kernels
from lazyrl.experiments.workers import dispatch


class RunFailedError(RuntimeError):
    """Some cells of a run failed; the run folder holds everything that finished.

    Attributes
    ----------
    run_dir : Path
    failures : list of dict
        ``{"run", "kind", "error"}`` per failed cell (the tracebacks are in ``errors.txt``).
    """

    def __init__(self, run_dir: Path, failures: list[dict[str, Any]]) -> None:
        self.run_dir = run_dir
        self.failures = failures
        names = ", ".join(f["run"] for f in failures[:5]) + (" ..." if len(failures) > 5 else "")
        super().__init__(
            f"{len(failures)} run(s) failed ({names}): {failures[0]['error']}; "
            f"partial results and tracebacks in {run_dir}"
        )


@dataclass(frozen=True)
class Plan:
    """A validated run, ready to start (:func:`prepare`)."""

    config: ExperimentConfig
    """The resolved experiment (quick mode and overrides applied)."""
    run_dir: Path
    """The run folder it will write (not created yet)."""
    jobs: int
    """Worker processes."""
    tasks: tuple[Task, ...]
    """The cells, reference lines and evaluation baselines, in file order."""
    quick_means: str | None
    """What quick mode changed, against the full experiment (``None`` for a full run)."""


def prepare(name_or_config: str | os.PathLike[str] | ExperimentConfig,
            out: str | os.PathLike[str] | None = None, seeds: int | None = None,
            trials: int | None = None, jobs: int | None = None, quick: bool = False) -> Plan:
    """Validate everything a run needs, writing nothing (the CLI calls it first).

    The parameters are :func:`run_experiment`'s.

    Raises
    ------
    ValueError
        On an unknown experiment, env or agent, an out-of-range count, an env that
        cannot be made with its kwargs, an agent that cannot be built on its env, or an
        ``out`` folder that already holds a run.
    """
    full = load_experiment(name_or_config)
    cfg = full.resolve(seeds=seeds, trials=trials, quick=quick)
    n_jobs = preflight.check_jobs(jobs)
    specs = preflight.env_specs(cfg)
    preflight.check_agents(cfg, specs)
    quick_means = full.describe_quick() if quick else None
    return Plan(cfg, preflight.out_dir(cfg, out), n_jobs, tuple(build_tasks(cfg, specs)),
                quick_means)


def run_experiment(
    name_or_config: str | os.PathLike[str] | ExperimentConfig,
    out: str | os.PathLike[str] | None = None,
    seeds: int | None = None,
    trials: int | None = None,
    jobs: int | None = None,
    quick: bool = False,
    *,
    progress: bool | None = None,
    strict: bool = True,
    backend: str | Backend = "loky",
    scheduler: str | None = None,
) -> Path:
    """Run an experiment and write its run folder.

    Parameters
    ----------
    name_or_config : str, path or ExperimentConfig
        A registered experiment name (:func:`lazyrl.experiments.list_experiments`), a
        JSON file (an experiment dict, or a run's ``config.json``), or a config.
    out : path, optional
        The run folder; default ``runs/<name>-<timestamp>``. It must not hold a run.
    seeds, trials : int, optional
        Override the number of seeds (then ``0 .. seeds − 1``) and trials per run.
    jobs : int, optional
        Parallel worker processes (default: the CPU count). Results do not depend on it.
    quick : bool
        Apply the experiment's quick overrides (fewer seeds and trials) first.
    progress : bool, optional
        Show a progress bar (``True``) or nothing (``False``); default a bar when stderr
        is a terminal, else one line per finished cell with the time left.
    strict : bool
        Raise :class:`RunFailedError` after writing when a cell failed (else only warn).
    backend : {"loky", "dask", "ray"} or Backend
        The engine the cells run on (:mod:`~lazyrl.experiments.backends`, docs/cluster.md):
        local loky processes, dask.distributed, or Ray. The cells, and so the files, are
        the same on each.
    scheduler : str, optional
        The running cluster to connect to: a dask scheduler's address, or a Ray cluster's
        (``ray.init``'s ``address``). Without it, dask and Ray start a local cluster of
        ``jobs`` workers for the run.

    Returns
    -------
    Path
        The run folder: ``config.json``, ``trials.csv``, ``summary.json``, PNG plots and,
        with an analysis hook, ``analysis.md`` (``errors.txt`` when cells failed).

    Raises
    ------
    ValueError
        On invalid input (see :func:`prepare`); nothing is written then.
    BackendUnavailableError
        When the engine's package is missing or its cluster cannot be reached; nothing is
        written then.
    RunFailedError
        When ``strict`` and a cell failed (after everything that finished is written).
    """
    engine = as_backend(backend, scheduler)
    plan = prepare(name_or_config, out, seeds, trials, jobs, quick)
    return _start(plan, quick, progress, strict, engine)


def as_backend(backend: str | Backend, address: str | None = None) -> Backend:
    """``backend`` as a :class:`~lazyrl.experiments.backends.Backend` (a name and the
    cluster's address), or ``ValueError`` naming what is wrong."""
    if isinstance(backend, Backend):
        if address is not None and address != backend.address:
            raise ValueError("give the cluster's address in the Backend or as scheduler, "
                             "not both")
        return backend
    return Backend(backend, address)


def _start(plan: Plan, quick: bool, progress: bool | None, strict: bool, backend: Backend,
           extra: dict[str, Any] | None = None) -> Path:
    """Run a prepared plan into its (new) folder; ``extra`` goes into config.json's
    ``"run"`` entry. The engine starts (or is reached) before anything is written."""
    cfg, run_dir, tasks = plan.config, plan.run_dir, list(plan.tasks)
    with open_engine(backend, plan.jobs) as engine:
        t0 = time.perf_counter()
        run_dir.mkdir(parents=True, exist_ok=True)
        write_run_config(run_dir, cfg, quick=quick, quick_means=plan.quick_means,
                         jobs=plan.jobs, extra={**backend.record(), **(extra or {})})
        results = _run(tasks, engine, progress, cfg.name, run_dir)
    return _finish(cfg, run_dir, tasks, results, time.perf_counter() - t0, strict)


def _run(tasks: list[Task], engine: Engine, progress: bool | None, desc: str,
         run_dir: Path) -> list[TaskResult]:
    """Run ``tasks`` on ``engine``, saving each one's cell file as it comes back; with
    several workers on this machine, their kernels are compiled here first
    (:func:`~lazyrl.experiments.warmup.warm_kernels`), so the workers load them instead of
    each compiling the same ones (a remote cluster's workers compile their own)."""
    if progress is None:  # a bar on a terminal, else one line per finished cell (a log)
        mode = "bar" if sys.stderr.isatty() else "lines"
    else:
        mode = "bar" if progress else "off"
    if engine.local and engine.workers > 1 and len(tasks) > 1:
        seconds = warm_kernels(tasks)
        if mode != "off":
            print(f"[{desc}] kernels ready in {seconds:.1f} s", file=sys.stderr, flush=True)
    return dispatch(tasks, engine.workers, mode, desc,
                    on_done=lambda r: cells.save_cell(run_dir, r), engine=engine)


def _finish(cfg: ExperimentConfig, run_dir: Path, tasks: list[Task], results: list[TaskResult],
            wall_s: float, strict: bool, ran: bool = True) -> Path:
    """Write the run files; ``ran``: some cells ran now (a warning then says when the run's
    cells came from several platforms)."""
    failures = write_results(cfg, run_dir, tasks, results, wall_s, warn_platforms=ran)
    if failures:
        err = RunFailedError(run_dir, failures)
        if strict:
            raise err
        warnings.warn(str(err), RuntimeWarning, stacklevel=3)
    return run_dir


def resume_run(
    run_dir: str | os.PathLike[str],
    jobs: int | None = None,
    *,
    progress: bool | None = None,
    strict: bool = True,
    partial: bool = False,
    fresh: bool = False,
    out: str | os.PathLike[str] | None = None,
    backend: str | Backend = "loky",
    scheduler: str | None = None,
) -> Path:
    """Finish an interrupted or partly failed run in its own folder.

    The run's ``config.json`` fixes the experiment; every task whose cell file
    (``cells/<task>.json``, written as each task finishes) matches the task is kept, the
    others run, and the run files are rewritten from all of them. Each task seeds itself,
    so on the platform the kept cells ran on the result equals an uninterrupted run's
    (``trials.csv`` identical apart from ``wall_s``); elsewhere the new cells may differ in
    detail (:mod:`lazyrl.experiments.provenance`), a ``RuntimeWarning`` says so and
    ``summary.json`` lists each platform's cells under ``"platforms"``.

    A cell is kept only when it is the task's, ran under the task's config and holds one
    record per trial (:mod:`lazyrl.experiments.cells`); any other cell runs again, one
    ``RuntimeWarning`` names each and why, and its file is moved to ``cells/rejected/``.

    A ``config.json`` edited since the run started (its experiment no longer has the
    recorded ``config_sha256``) is refused, naming the changed keys: the kept cells would
    silently belong to another experiment. ``fresh`` starts the experiment as the edited
    file has it in a new folder instead, and leaves this one as it is.

    With ``partial``, nothing runs: the run files are written from the finished cells
    alone, ``summary.json`` lists the tasks still missing under ``"missing"``, and the run
    stays resumable (a run that takes several sessions can be read between them). A
    partial resume refuses a run with a cell file that does not match (the run files
    would silently lack its rows).

    Parameters
    ----------
    run_dir : path
        The run folder.
    jobs : int, optional
        Parallel worker processes (default: the CPU count).
    progress : bool, optional
        Show a progress bar; default only when stderr is a terminal.
    strict : bool
        Raise :class:`RunFailedError` when a task failed again (else only warn).
    partial : bool
        Run nothing; write the run files from the finished cells.
    fresh : bool
        Start the experiment of ``config.json`` afresh in a new folder.
    out : path, optional
        With ``fresh``: the new folder (default ``<name>-<timestamp>`` beside ``run_dir``).
    backend, scheduler
        The engine that runs the missing cells, as for :func:`run_experiment` (a run may
        resume on another engine than it started on: the cells are the same).

    Returns
    -------
    Path
        The run folder (with ``fresh``, the new one).

    Raises
    ------
    ValueError
        If ``run_dir`` has no readable ``config.json``, its experiment no longer validates,
        or it was edited since the run started (the message names the file and what is
        wrong); nothing is written then. Also for ``partial`` with ``fresh``, ``out``
        without ``fresh``, and a ``partial`` resume of a run whose cells do not all match.
    RunFailedError
        When ``strict`` and a task failed again.
    """
    if partial and fresh:
        raise ValueError("a resume is either partial (run nothing) or fresh (run everything "
                         "anew), not both")
    if out is not None and not fresh:
        raise ValueError("out is the folder of a fresh start; give fresh=True (--fresh) too")
    engine = as_backend(backend, scheduler)
    path = Path(run_dir)
    cfg_file, meta, cfg = preflight.read_run_config(path)
    n_jobs = preflight.check_jobs(jobs)
    if fresh:
        run = meta.get("run", {})
        quick = bool(run.get("quick"))
        where = preflight.out_dir(cfg, out, base=path.parent) if out is None else out
        plan = prepare(cfg, out=where, jobs=n_jobs)
        plan = replace(plan, quick_means=run.get("quick_means") if quick else None)
        return _start(plan, quick, progress, strict, engine, extra={"fresh_from": str(path)})
    cells.check_not_edited(cfg_file, meta, cfg, path)
    tasks = build_tasks(cfg, preflight.env_specs(cfg))
    kept = cells.load_cells(path, tasks, partial=partial)
    have = {r.task.name for r in kept}
    todo = [t for t in tasks if t.name not in have]
    t0 = time.perf_counter()
    if partial:
        done = [t for t in tasks if t.name in have]
        write_results(cfg, path, done, kept, time.perf_counter() - t0,
                      missing=[t.name for t in todo])
        return path
    if not todo:
        cells.record_resume(cfg_file, meta, cfg, kept, ran=0, jobs=n_jobs)
        return _finish(cfg, path, tasks, kept, time.perf_counter() - t0, strict, ran=False)
    with open_engine(engine, n_jobs) as running:  # reached before anything is written
        cells.record_resume(cfg_file, meta, cfg, kept, ran=len(todo), jobs=n_jobs,
                            backend=engine.record())
        results = kept + _run(todo, running, progress, cfg.name, path)
    # record_resume has warned if kept cells came from another platform than this one
    return _finish(cfg, path, tasks, results, time.perf_counter() - t0, strict, ran=False)


def reanalyze(run_dir: str | os.PathLike[str]) -> Path | None:
    """Rewrite a finished run's ``analysis.md`` and the claims in its ``summary.json`` with
    the experiment's analysis hook as the code has it now (the data files are not touched).

    The hook is the one registered with the experiment's name
    (:func:`lazyrl.experiments.catalog.get_analysis`); a ``"module:function"`` that an
    older ``config.json`` names is not imported (a ``RuntimeWarning`` says so).

    Returns the analysis file, or None when no analysis is registered with the run's
    experiment.

    Raises
    ------
    ValueError
        If ``run_dir`` is not a readable run folder (the message names the file and what is
        wrong with it), or the analysis fails on its files.
    """
    run = load_run(run_dir)
    notice = legacy_analysis_notice(run.config, str(run.path / CONFIG_FILE))
    if notice:
        warnings.warn(notice, RuntimeWarning, stacklevel=2)
    name = run.config["name"]
    hook = get_analysis(name)
    if hook is None:
        return None
    try:  # fails before anything is written
        analysis = run_analysis(hook, run.path)
    except Exception as exc:
        raise ValueError(f"the analysis of {name!r} failed on the files of {run.path}: "
                         f"{type(exc).__name__}: {exc}") from exc
    summary = dict(run.summary)
    out = write_analysis(run.path, summary, analysis)
    write_json(run.path / SUMMARY_FILE, summary)
    return out


__all__ = ["Backend", "BackendUnavailableError", "Plan", "RunFailedError", "as_backend",
           "load_experiment", "prepare", "reanalyze", "resume_run", "run_experiment"]
