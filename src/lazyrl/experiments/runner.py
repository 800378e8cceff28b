"""Run an experiment: every (env, agent, seed) cell in parallel, into a run folder.

DESIGN.md "Experiments and results": the runner runs seeds × agents through joblib (loky
processes, one BLAS thread each so that results do not depend on ``jobs``), shows a
progress bar, and writes ``config.json``, ``trials.csv``, ``summary.json`` and PNG plots.
Cells are named ``{env}__{agent}__{seed}``. A cell that fails does not lose the others:
what finished is written and the failures are reported.

What a run folder may hold, and what is checked when it is read back:

- ``config.json``: the resolved experiment (``"config"``) and how it ran (``"run"``:
  quick mode, seeds, jobs, version, start time, platform, and ``config_sha256`` with
  ``config_at_start``, the experiment as the run started). :func:`resume_run` refuses a
  ``config.json`` whose experiment no longer hashes to ``config_sha256``, naming the
  changed keys. It names no code: the analysis is the one registered with the
  experiment's name (:func:`lazyrl.experiments.catalog.get_analysis`).
- ``cells/<task>.json``: one per finished task, with the task's identity (kind, env,
  agent label, seed, trials), ``config`` (what decides its numbers, :func:`_cell_config`)
  and its SHA-256 ``config_sha256``. A resume keeps a cell only when all of these match
  the run's task and it holds one record per trial; any other cell runs again, with a
  warning naming it and why, and its file is moved to ``cells/rejected/``.
- ``trials.csv``, ``summary.json``, ``analysis.md``, ``errors.txt``, PNG plots: written
  from the cells, atomically (:mod:`lazyrl._files`), with the umask's modes.

Workers are loky processes; each watches the run's process and ends itself within a
second of its death (:func:`_watch_parent`), and loky's resource trackers, which exit when
the last holder of their pipe does, follow: a killed run leaves no process behind.
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import json
import math
import os
import sys
import threading
import time
import traceback
import warnings
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from lazyrl._files import atomic_write_text, pid_alive
from lazyrl.agents.registry import AgentSpec, _check_params, agent_spec, make_agent, register_agent
from lazyrl.experiments import results as res
from lazyrl.experiments.catalog import get_analysis, legacy_analysis_notice
from lazyrl.experiments.config import EnvConfig, EvalConfig, ExperimentConfig
from lazyrl.experiments.evaluation import evaluate, normalized_score, zero_action_return
from lazyrl.experiments.provenance import platform_info, platforms_of
from lazyrl.experiments.wrappers import StartSchedule

ERRORS_FILE = "errors.txt"
ANALYSIS_FILE = "analysis.md"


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
class _Task:
    """One unit of parallel work: a learning cell, a reference line or an eval baseline."""

    kind: str  # "cell" | "line" | "baseline"
    name: str
    env_label: str
    env_spec: gym.envs.registration.EnvSpec
    env_kwargs: dict[str, Any]
    start_states: tuple[tuple[float, ...], ...] | None
    trials: int
    label: str = ""
    spec: AgentSpec | None = None
    params: dict[str, Any] = field(default_factory=dict)
    seed: int = 0
    evaluation: EvalConfig | None = None
    eval_every: int | None = None
    eval_first: int = 0


@dataclass
class _Result:
    task: _Task
    records: list[dict[str, Any]] = field(default_factory=list)
    events: tuple[str, ...] = ()
    baseline: dict[str, Any] = field(default_factory=dict)
    wall_s: float = 0.0
    error: str | None = None
    trace: str | None = None
    platform: dict[str, str] | None = None
    """Where it ran (:func:`~lazyrl.experiments.provenance.platform_info`); None for a cell
    file written before platforms were recorded."""


# -- the worker side ---------------------------------------------------------------

_WATCHED_BY: int | None = None
"""The pid of the process whose watchdog thread runs (a forked child inherits this global
but not the thread, so it compares the pid, not a flag)."""
ORPHAN_EXIT_CODE = 70
"""A worker's exit status when it ends itself because the run's process is gone."""


def _watch_parent(parent_pid: int, interval: float = 0.25) -> None:
    """Make this worker process end itself within ``interval`` of ``parent_pid``'s death.

    A loky worker blocks in its task or in its queue's ``get`` (with a 300 s idle
    timeout), and does not notice that the run's process died: after a ``SIGKILL`` of
    ``lazyrl run --jobs N`` its workers kept computing for minutes, and the two resource
    trackers (which exit on end-of-file of a pipe that the workers hold open) with them. A
    daemon thread polls the parent pid — ``os.getppid()`` changes when the parent dies and
    the worker is re-parented; a worker that is not a direct child checks that the pid is
    alive — and ends the process with :func:`os._exit` (a worker holds no file of the run:
    the parent writes every file). Polling is portable, unlike Linux's
    ``prctl(PR_SET_PDEATHSIG)``, which fires when the *thread* that forked the worker ends
    (loky also spawns from its manager thread) and so could kill a live run's workers.

    Idempotent per process: called by the worker initializer and again by each task.

    Parameters
    ----------
    parent_pid : int
        The run's process.
    interval : float
        Seconds between checks.
    """
    global _WATCHED_BY
    if _WATCHED_BY == os.getpid():
        return
    _WATCHED_BY = os.getpid()
    direct = os.getppid() == parent_pid

    def gone() -> bool:
        return os.getppid() != parent_pid if direct else not pid_alive(parent_pid)

    def watch() -> None:
        while not gone():
            time.sleep(interval)
        os._exit(ORPHAN_EXIT_CODE)

    threading.Thread(target=watch, name="lazyrl-watch-parent", daemon=True).start()



@contextlib.contextmanager
def _one_blas_thread() -> Iterator[None]:
    # loky workers get OMP/OPENBLAS/MKL_NUM_THREADS=1 before they start (see _dispatch);
    # in-process cells (jobs=1) use threadpoolctl where it is installed.
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:
        yield
        return
    with threadpool_limits(limits=1):
        yield


def _make_env(task: _Task, schedule: bool) -> gym.Env[Any, Any]:
    env = gym.make(task.env_spec, **task.env_kwargs)
    if schedule and task.start_states is not None:
        env = StartSchedule(env, task.start_states)
    return env


def _make(task: _Task, spec: AgentSpec, env: gym.Env[Any, Any], params: dict[str, Any]) -> Any:
    # The parent's registry may hold agents registered at run time (tests, notebooks):
    # a fresh worker process knows only the built-ins, so the spec travels with the task.
    register_agent(spec.name, spec.factory, spec.summary, learns=spec.learns)
    return make_agent(spec.name, env, seed=task.seed, **params)


def _eval_points(trials: int, every: int | None, first: int = 0) -> list[int]:
    """The trials after which a greedy evaluation runs (always ending at ``trials``)."""
    if every is None:
        return [trials]
    points = set(range(every, trials + 1, every)) | set(range(1, min(first, trials) + 1))
    return sorted(points | {trials})


def _run_cell(task: _Task, out: _Result) -> None:
    assert task.spec is not None
    env = _make_env(task, schedule=True)
    out.events = tuple(getattr(env.unwrapped, "events", ()))
    agent = _make(task, task.spec, env, task.params)
    ev = task.evaluation if task.kind == "cell" and task.eval_every else None
    eval_env = gym.make(task.env_spec, **task.env_kwargs) if ev is not None else None
    done = 0
    every = task.eval_every if ev is not None else None
    for point in _eval_points(task.trials, every, task.eval_first):
        before = len(out.records)
        agent.learn(env, trials=point - done, callback=lambda r: out.records.append(dict(r)))
        if len(out.records) == before and len(agent.history_) >= point - done:
            # an agent whose learn ignores callbacks: take its history
            out.records.extend(dict(r) for r in agent.history_[-(point - done) :])
        done = point
        if ev is not None and eval_env is not None:
            returns = evaluate(agent, eval_env, starts=ev.starts, seeds=ev.seeds)
            out.records[-1]["eval_return"] = float(np.mean(returns))
    env.close()


def _run_baseline(task: _Task, out: _Result) -> None:
    ev = task.evaluation
    assert ev is not None
    env = gym.make(task.env_spec, **task.env_kwargs)
    zero = zero_action_return(env, starts=ev.starts, seeds=ev.seeds)
    out.baseline = {"episodes": ev.episodes, "r_zero": float(np.mean(zero)), "zero_returns": zero}
    if ev.reference is not None:
        if task.spec is None:
            raise ValueError(f"task {task.name} has no reference agent")
        ref_agent = _make(task, task.spec, env, dict(ev.reference.params))
        ref = evaluate(ref_agent, env, starts=ev.starts, seeds=ev.seeds)
        out.baseline.update(
            reference=ev.reference.label, r_ref=float(np.mean(ref)), ref_returns=ref
        )
    env.close()


def _execute(task: _Task) -> _Result:
    """Run one task in this process; never raises (failures come back as ``error``)."""
    out = _Result(task)
    start = time.perf_counter()
    try:
        with _one_blas_thread():
            if task.kind == "baseline":
                _run_baseline(task, out)
            else:
                _run_cell(task, out)
    except Exception as exc:
        out.error = f"{type(exc).__name__}: {exc}"
        out.trace = traceback.format_exc()
    out.wall_s = time.perf_counter() - start
    out.platform = platform_info()
    return out


def _execute_in_worker(task: _Task, parent_pid: int) -> _Result:
    """:func:`_execute` in a worker process, which first makes sure it watches the run's
    process (joblib before 1.5 cannot pass loky a worker initializer)."""
    _watch_parent(parent_pid)
    return _execute(task)


def _loky_config(parent_pid: int) -> dict[str, Any]:
    """The ``parallel_config`` of the workers: one BLAS thread each (results do not depend
    on ``jobs``) and, where joblib passes it on (1.5 and later), an initializer that
    starts :func:`_watch_parent` before the worker takes its first task."""
    import joblib

    kw: dict[str, Any] = {"backend": "loky", "inner_max_num_threads": 1}
    try:
        version = tuple(int(x) for x in joblib.__version__.split(".")[:2])
    except ValueError:  # a development version string: assume a recent one
        version = (99, 0)
    if version >= (1, 5):
        kw.update(initializer=_watch_parent, initargs=(parent_pid,))
    return kw


# -- the parent side ---------------------------------------------------------------


def load_experiment(name_or_config: str | os.PathLike[str] | ExperimentConfig) -> ExperimentConfig:
    """A config from a registered name, a ``.json`` file (an experiment or a run's
    ``config.json``), or a config itself."""
    if isinstance(name_or_config, ExperimentConfig):
        return name_or_config
    text = os.fspath(name_or_config)
    if text.endswith(".json"):
        path = Path(text)
        if not path.is_file():
            raise ValueError(f"experiment file {text!r} does not exist")
        data = res.read_json(path)
        if not isinstance(data, dict):
            raise ValueError(f"experiment file {text!r} must hold a JSON object")
        return _experiment_from(data.get("config", data), path)
    from lazyrl.experiments.catalog import get_experiment

    return get_experiment(text)


def _experiment_from(data: Any, path: Path) -> ExperimentConfig:
    """The experiment of a file's mapping; errors name the file, and a hook named in it
    (older files) is reported as not imported."""
    try:
        cfg = ExperimentConfig.from_dict(data)
    except (ValueError, TypeError) as exc:
        raise ValueError(f"{path}: not a valid experiment: {exc}") from None
    notice = legacy_analysis_notice(data, str(path))
    if notice:
        warnings.warn(notice, RuntimeWarning, stacklevel=3)
    return cfg


def _check_jobs(jobs: int | None) -> int:
    if jobs is None:
        return max(1, os.cpu_count() or 1)
    if isinstance(jobs, bool) or not isinstance(jobs, int) or jobs < 1:
        raise ValueError(f"jobs must be a positive integer, got {jobs!r}")
    return jobs


def _preflight_env(e: EnvConfig) -> gym.envs.registration.EnvSpec:
    spec = gym.spec(e.id)
    try:
        env = gym.make(spec, **e.kwargs)
    except Exception as exc:
        raise ValueError(
            f"env {e.label!r} ({e.id}) cannot be made with {e.kwargs}: {type(exc).__name__}: {exc}"
        ) from exc
    try:
        # only lazyrl envs declare their state; others take what their reset accepts
        size = len(getattr(env.unwrapped, "state_names", ()))
        starts = [("start_states", e.start_states)]
        if e.evaluation is not None:
            starts.append(("evaluation starts", e.evaluation.starts))
        for what, states in starts:
            if size and states is not None and len(states[0]) != size:
                raise ValueError(
                    f"{what} of env {e.label!r} have {len(states[0])} value(s); "
                    f"its state has {size}"
                )
    finally:
        env.close()
    return spec


def _preflight_agent(env_cfg: EnvConfig, spec: Any, name: str, label: str, params: dict) -> None:
    try:
        factory = agent_spec(name).load()
        _check_params(name, factory, params)
        env = gym.make(spec, **env_cfg.kwargs)
        try:
            make_agent(name, env, seed=0, **params)
        finally:
            env.close()
    except Exception as exc:
        raise ValueError(
            f"agent {label!r} ({name}) cannot be built on env {env_cfg.label!r}: "
            f"{type(exc).__name__}: {exc}"
        ) from exc


def _tasks(cfg: ExperimentConfig, specs: dict[str, Any]) -> list[_Task]:
    tasks: list[_Task] = []
    for e in cfg.envs:
        lab = str(e.label)
        base = _Task(
            "cell", "", lab, specs[lab], dict(e.kwargs), e.start_states, cfg.trials_for(lab)
        )
        ev = (e.evaluation or EvalConfig()) if cfg.eval_every else None
        if ev is not None:
            ref = agent_spec(ev.reference.agent) if ev.reference is not None else None
            tasks.append(
                replace(
                    base, kind="baseline", name=f"{lab}__eval-baseline", spec=ref, evaluation=ev
                )
            )
        for a in cfg.agents_for(lab):
            tasks += [
                replace(
                    base,
                    name=f"{lab}__{a.label}__{seed}",
                    label=a.label,
                    seed=seed,
                    spec=agent_spec(a.agent),
                    params=dict(a.params),
                    evaluation=ev,
                    eval_every=cfg.eval_every,
                    eval_first=cfg.eval_first,
                )
                for seed in cfg.seed_list
            ]
        for r in e.reference_lines:
            tasks += [
                replace(
                    base,
                    kind="line",
                    name=f"{lab}__ref-{r.label}__{seed}",
                    seed=seed,
                    label=str(r.label),
                    spec=agent_spec(r.agent),
                    params=dict(r.params),
                )
                for seed in cfg.seed_list
            ]
    return tasks


def _dispatch(tasks: list[_Task], jobs: int, progress: bool, desc: str,
              on_done: Callable[[_Result], None] | None = None) -> list[_Result]:
    from tqdm.auto import tqdm

    bar = tqdm(total=len(tasks), desc=desc, unit="run", disable=not progress, file=sys.stderr)
    done: list[_Result] = []

    def collect(r: _Result) -> None:
        done.append(r)
        if on_done is not None:
            on_done(r)
        bar.update()
        if r.error and progress:  # a live notice; the final report repeats it
            bar.write(f"failed: {r.task.name}: {r.error}", file=sys.stderr)

    try:
        if jobs == 1 or len(tasks) == 1:
            for t in tasks:
                collect(_execute(t))
        else:
            from joblib import Parallel, delayed, parallel_config

            parent = os.getpid()
            with parallel_config(**_loky_config(parent)):
                par = Parallel(n_jobs=min(jobs, len(tasks)), return_as="generator_unordered")
                for r in par(delayed(_execute_in_worker)(t, parent) for t in tasks):
                    collect(r)
    except Exception as exc:  # a worker died (killed, out of memory): keep what finished
        finished = {r.task.name for r in done}
        for t in tasks:
            if t.name not in finished:
                done.append(
                    _Result(
                        t,
                        error=f"worker lost: {type(exc).__name__}: {exc}",
                        trace=traceback.format_exc(),
                    )
                )
    finally:
        bar.close()
    return done


CELLS_DIR = "cells"
"""Sub-folder of a run holding one JSON file per finished task (what :func:`resume_run`
keeps)."""
REJECTED_DIR = "rejected"
"""Sub-folder of :data:`CELLS_DIR` where a resume moves the cell files it does not keep."""
CELL_FORMAT = 1
"""Version of the cell files' content; part of every cell's config hash, so a change of
what a cell holds or means makes older cells run again."""


def _cell_path(run_dir: Path, task: _Task) -> Path:
    return run_dir / CELLS_DIR / f"{task.name}.json"


def _cell_config(task: _Task) -> dict[str, Any]:
    """Everything that decides a task's numbers, as JSON: the cell's config.

    A cell (or reference line) depends on its env (registered id and ``gym.make``
    keyword arguments, its start schedule), the number of trials, the agent (registered
    name and parameters), the seed and, for a learning cell with evaluation, the
    evaluation episodes and when they run; an evaluation baseline on the env, the
    evaluation episodes and the reference controller. Labels, descriptions, platform and
    provenance are not in it: they change no number (the platform is recorded beside it,
    :mod:`lazyrl.experiments.provenance`). Its SHA-256 is the cell's ``config_sha256``.
    """
    out: dict[str, Any] = {
        "format": CELL_FORMAT,
        "kind": task.kind,
        "env": {"id": task.env_spec.id, "kwargs": task.env_kwargs},
        "seed": task.seed,
    }
    ev = task.evaluation
    if task.kind == "baseline":
        assert ev is not None
        out["evaluation"] = {"starts": ev.starts, "seeds": ev.seeds}
        out["reference"] = (None if ev.reference is None else
                            {"agent": ev.reference.agent, "params": ev.reference.params})
        return res.json_ready(out)
    assert task.spec is not None
    out["env"]["start_states"] = task.start_states
    out["trials"] = task.trials
    out["agent"] = {"name": task.spec.name, "params": task.params}
    if task.kind == "cell" and task.eval_every and ev is not None:
        out["evaluation"] = {"starts": ev.starts, "seeds": ev.seeds,
                             "every": task.eval_every, "first": task.eval_first}
    return res.json_ready(out)


def _save_cell(run_dir: Path, r: _Result) -> None:
    """Keep a finished task's output (failed tasks are not kept: a resume re-runs them)."""
    if r.error is not None:
        return
    t = r.task
    config = _cell_config(t)
    res.write_json(_cell_path(run_dir, t), {
        "format": CELL_FORMAT, "name": t.name, "kind": t.kind, "env": t.env_label,
        "agent": t.label, "seed": t.seed, "trials": None if t.kind == "baseline" else t.trials,
        "config": config, "config_sha256": res.sha256_of(config),
        "records": r.records, "events": list(r.events), "baseline": r.baseline,
        "wall_s": r.wall_s, "platform": r.platform,
    })


def _cell_mismatch(data: Any, task: _Task) -> str | None:
    """Why a cell file's content is not the finished ``task``; None when it is."""
    if not isinstance(data, dict):
        return f"it holds a JSON {type(data).__name__}, not an object"
    if data.get("name") != task.name:
        return f"it names the task {data.get('name')!r}"
    if not isinstance(data.get("config_sha256"), str):
        return ("it records no config hash, as cells written before lazyrl recorded the "
                "config they ran under do")
    for key, want in (("kind", task.kind), ("env", task.env_label), ("agent", task.label),
                      ("seed", task.seed)):
        if data.get(key) != want:
            return f"it is {key} {data.get(key)!r}, not {want!r}"
    expected = _cell_config(task)
    ran = data.get("config")
    if not isinstance(ran, dict) or res.sha256_of(ran) != data["config_sha256"] or (
        data["config_sha256"] != res.sha256_of(expected)
    ):
        changes = res.config_changes(ran, expected, limit=4) if isinstance(ran, dict) else []
        return ("it ran under another config ("
                + ("; ".join(changes) if changes else "its config_sha256 differs") + ")")
    records = data.get("records")
    if not isinstance(records, list) or not all(isinstance(r, dict) for r in records):
        return "its records are not a list of objects"
    if task.kind == "baseline":
        base, ev = data.get("baseline"), task.evaluation
        assert ev is not None
        if not isinstance(base, dict) or not isinstance(base.get("r_zero"), (int, float)):
            return "its baseline has no zero-action return"
        if base.get("episodes") != ev.episodes:
            return f"its baseline has {base.get('episodes')!r} episodes, not {ev.episodes}"
        if ev.reference is not None and not isinstance(base.get("r_ref"), (int, float)):
            return "its baseline has no reference return"
    else:
        if len(records) != task.trials:
            return f"it holds {len(records)} of {task.trials} trials"
        numbers = [r.get("trial") for r in records]
        if numbers != list(range(1, task.trials + 1)):
            return f"its trials are numbered {numbers[:5]}..., not 1 to {task.trials}"
        lacking = next((k for r in records for k in ("return", "length") if k not in r), None)
        if lacking is not None:
            return f"a record lacks its {lacking!r}"
    events = data.get("events")
    if not isinstance(events, list) or not all(isinstance(e, str) for e in events):
        return "its events are not a list of names"
    if not isinstance(data.get("wall_s"), (int, float)):
        return "its wall_s is not a number"
    plat = data.get("platform")
    if plat is not None and not isinstance(plat, dict):
        return "its platform is not an object"
    return None


def _load_cell(run_dir: Path, task: _Task) -> tuple[_Result | None, str | None]:
    """A finished task's output from its cell file.

    Returns
    -------
    (result, None)
        When the file matches the task (:func:`_cell_mismatch`).
    (None, None)
        When there is no file.
    (None, why)
        When the file is unreadable or does not match: the task must run again.
    """
    path = _cell_path(run_dir, task)
    if not path.is_file():
        return None, None
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except UnicodeDecodeError as exc:
        return None, f"it is not UTF-8 text ({exc.reason} at byte {exc.start})"
    except json.JSONDecodeError as exc:
        return None, f"it is not valid JSON ({exc.msg} at line {exc.lineno} column {exc.colno})"
    why = _cell_mismatch(data, task)
    if why is not None:
        return None, why
    records = [dict(r) for r in data["records"]]
    # JSON has no NaN: missing values come back as None, which the files treat alike
    for rec in records:
        for k, v in rec.items():
            if v is None:
                rec[k] = math.nan
    plat = data.get("platform")
    return _Result(task, records, tuple(data["events"]), dict(data["baseline"]),
                   float(data["wall_s"]), platform=dict(plat) if plat else None), None


def _load_cells(run_dir: Path, tasks: Sequence[_Task], *, partial: bool) -> list[_Result]:
    """The cells a resume keeps.

    A full resume warns once, naming each rejected cell and why, and moves the rejected
    files to ``cells/rejected/`` (they are about to be replaced), so that nothing saved is
    lost. A partial resume runs nothing, so it would write ``trials.csv`` without the
    rejected cells' rows: it refuses (``ValueError``), and writes nothing.
    """
    kept: list[_Result] = []
    rejected: list[tuple[_Task, str]] = []
    for t in tasks:
        r, why = _load_cell(run_dir, t)
        if r is not None:
            kept.append(r)
        elif why is not None:
            rejected.append((t, why))
    if not rejected:
        return kept
    by_reason: dict[str, list[str]] = {}
    for t, why in rejected:
        by_reason.setdefault(why, []).append(t.name)
    parts = []
    for why, names in by_reason.items():
        more = f" and {len(names) - 6} more" if len(names) > 6 else ""
        parts.append(", ".join(names[:6]) + more + f" ({why})")
    listing = "; ".join(parts)
    if partial:
        raise ValueError(
            f"{len(rejected)} cell file(s) in {run_dir / CELLS_DIR} do not match the run: "
            f"{listing}. A partial resume would write the run files without them; "
            "`lazyrl resume` runs them again (keeping the files in "
            f"{CELLS_DIR}/{REJECTED_DIR}/)")
    for t, _ in rejected:
        _set_aside(_cell_path(run_dir, t))
    warnings.warn(f"{len(rejected)} cell file(s) do not match the run and run again: "
                  f"{listing}; the files are kept in {CELLS_DIR}/{REJECTED_DIR}/",
                  RuntimeWarning, stacklevel=3)
    return kept


def _set_aside(path: Path) -> Path:
    """Move a cell file to ``cells/rejected/`` (never over an earlier rejected file)."""
    folder = path.parent / REJECTED_DIR
    folder.mkdir(exist_ok=True)
    target, k = folder / path.name, 1
    while target.exists():
        k += 1
        target = folder / f"{path.stem}.{k}{path.suffix}"
    os.replace(path, target)
    return target


def _out_dir(cfg: ExperimentConfig, out: str | os.PathLike[str] | None,
             base: Path = Path("runs")) -> Path:
    if out is not None:
        path = Path(out)
        if path.exists() and not path.is_dir():
            raise ValueError(f"out {str(path)!r} exists and is not a folder")
        taken = [f for f in res.RUN_FILES if (path / f).exists()]
        if taken:
            raise ValueError(f"out {str(path)!r} already holds a run ({', '.join(taken)})")
        return path
    stamp = _dt.datetime.now().strftime("%Y%m%d-%H%M%S")
    path, k = base / f"{cfg.name}-{stamp}", 1
    while path.exists():
        k += 1
        path = base / f"{cfg.name}-{stamp}-{k}"
    return path


@dataclass(frozen=True)
class Plan:
    """A validated run, ready to start (:func:`prepare`)."""

    config: ExperimentConfig
    """The resolved experiment (quick mode and overrides applied)."""
    run_dir: Path
    """The run folder it will write (not created yet)."""
    jobs: int
    """Worker processes."""
    tasks: tuple[_Task, ...]
    """The cells, reference lines and evaluation baselines, in file order."""
    quick_means: str | None
    """What quick mode changed, against the full experiment (``None`` for a full run)."""


def prepare(
    name_or_config: str | os.PathLike[str] | ExperimentConfig,
    out: str | os.PathLike[str] | None = None,
    seeds: int | None = None,
    trials: int | None = None,
    jobs: int | None = None,
    quick: bool = False,
) -> Plan:
    """Validate everything a run needs, writing nothing (the CLI calls it first).

    Raises
    ------
    ValueError
        On an unknown experiment, env or agent, an out-of-range count, an env that
        cannot be made with its kwargs, an agent that cannot be built on its env, or an
        ``out`` folder that already holds a run.
    """
    full = load_experiment(name_or_config)
    cfg = full.resolve(seeds=seeds, trials=trials, quick=quick)
    n_jobs = _check_jobs(jobs)
    specs = {str(e.label): _preflight_env(e) for e in cfg.envs}
    for e in cfg.envs:
        lab = str(e.label)
        for a in cfg.agents_for(lab):
            _preflight_agent(e, specs[lab], a.agent, a.label, dict(a.params))
        refs = list(e.reference_lines)
        if cfg.eval_every and e.evaluation is not None and e.evaluation.reference is not None:
            refs.append(e.evaluation.reference)
        for r in refs:
            _preflight_agent(e, specs[lab], r.agent, str(r.label), dict(r.params))
    quick_means = full.describe_quick() if quick else None
    return Plan(cfg, _out_dir(cfg, out), n_jobs, tuple(_tasks(cfg, specs)), quick_means)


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
        Show a progress bar; default only when stderr is a terminal.
    strict : bool
        Raise :class:`RunFailedError` after writing when a cell failed (else only warn).

    Returns
    -------
    Path
        The run folder: ``config.json``, ``trials.csv``, ``summary.json``, PNG plots and,
        with an analysis hook, ``analysis.md`` (``errors.txt`` when cells failed).

    Raises
    ------
    ValueError
        On invalid input (see :func:`prepare`); nothing is written then.
    RunFailedError
        When ``strict`` and a cell failed (after everything that finished is written).
    """
    plan = prepare(name_or_config, out, seeds, trials, jobs, quick)
    return _start(plan, quick, progress, strict)


def _start(plan: Plan, quick: bool, progress: bool | None, strict: bool,
           extra: dict[str, Any] | None = None) -> Path:
    """Run a prepared plan into its (new) folder; ``extra`` goes into config.json's
    ``"run"`` entry."""
    cfg, run_dir, tasks = plan.config, plan.run_dir, list(plan.tasks)
    show = sys.stderr.isatty() if progress is None else progress
    started = _dt.datetime.now().astimezone()
    t0 = time.perf_counter()
    run_dir.mkdir(parents=True, exist_ok=True)
    from lazyrl import __version__

    resolved = cfg.to_dict()
    meta = {
        "config": resolved,
        "run": {
            "quick": bool(quick),
            "quick_means": plan.quick_means,
            "seeds": list(cfg.seed_list),
            "jobs": plan.jobs,
            "lazyrl": __version__,
            "started": started.isoformat(timespec="seconds"),
            "platform": platform_info(),
            **_config_record(resolved),
            **(extra or {}),
        },
    }
    res.write_json(run_dir / res.CONFIG_FILE, meta)
    results = _dispatch(tasks, plan.jobs, show, cfg.name,
                        on_done=lambda r: _save_cell(run_dir, r))
    return _finish(cfg, run_dir, tasks, results, time.perf_counter() - t0, strict)


def _config_record(resolved: dict[str, Any]) -> dict[str, Any]:
    """What ``config.json``'s ``"run"`` entry records of the experiment it started with:
    a resume compares the ``"config"`` entry against it (:func:`_check_not_edited`)."""
    return {"config_sha256": res.sha256_of(resolved), "config_at_start": resolved}


def _finish(cfg: ExperimentConfig, run_dir: Path, tasks: list[_Task], results: list[_Result],
            wall_s: float, strict: bool) -> Path:
    failures = _write_results(cfg, run_dir, tasks, results, wall_s)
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
) -> Path:
    """Finish an interrupted or partly failed run in its own folder.

    The run's ``config.json`` fixes the experiment; every task whose cell file
    (``cells/<task>.json``, written as each task finishes) matches the task is kept, the
    others run, and the run files are rewritten from all of them. Each task seeds itself,
    so on the platform the kept cells ran on the result equals an uninterrupted run's
    (``trials.csv`` identical apart from ``wall_s``); elsewhere the new cells may differ in
    detail (:mod:`lazyrl.experiments.provenance`), a ``RuntimeWarning`` says so and
    ``summary.json`` lists each platform's cells under ``"platforms"``.

    A cell is kept only when it is the task's (name, kind, env, agent label, seed), ran
    under the task's config (its ``config_sha256``, :func:`_cell_config`) and holds one
    record per trial; any other cell — cut short, edited, or written before cells recorded
    their config hash — runs again, one ``RuntimeWarning`` names each and why, and its
    file is moved to ``cells/rejected/``.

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
    path = Path(run_dir)
    cfg_file, meta, cfg = _read_run_config(path)
    n_jobs = _check_jobs(jobs)
    if fresh:
        run = meta.get("run", {})
        quick = bool(run.get("quick"))
        where = _out_dir(cfg, out, base=path.parent) if out is None else out
        plan = prepare(cfg, out=where, jobs=n_jobs)
        plan = replace(plan, quick_means=run.get("quick_means") if quick else None)
        return _start(plan, quick, progress, strict, extra={"fresh_from": str(path)})
    _check_not_edited(cfg_file, meta, cfg, path)
    specs = {str(e.label): _preflight_env(e) for e in cfg.envs}
    tasks = _tasks(cfg, specs)
    kept = _load_cells(path, tasks, partial=partial)
    have = {r.task.name for r in kept}
    todo = [t for t in tasks if t.name not in have]
    show = sys.stderr.isatty() if progress is None else progress
    t0 = time.perf_counter()
    if partial:
        missing = [t.name for t in todo]
        done = [t for t in tasks if t.name in have]
        _write_results(cfg, path, done, kept, time.perf_counter() - t0, missing=missing)
        return path
    here = platform_info()
    run = meta.setdefault("run", {})
    if "config_sha256" not in run:  # a run from before the record: edits are seen from now on
        run.update(_config_record(cfg.to_dict()))
    run.setdefault("resumed", []).append({
        "at": _dt.datetime.now().astimezone().isoformat(timespec="seconds"),
        "kept": len(kept), "ran": len(todo), "jobs": n_jobs, "platform": here,
    })
    other = [c.task.name for c in kept if c.platform != here]
    if other and todo:
        warnings.warn(
            f"{len(other)} of the {len(kept)} kept cells ran on another platform or an "
            f"unrecorded one (e.g. {other[0]}); the new cells' numbers may differ in detail "
            "from what an uninterrupted run there would give (summary.json lists the "
            "platforms)", RuntimeWarning, stacklevel=2)
    res.write_json(cfg_file, meta)
    results = kept + (_dispatch(todo, n_jobs, show, cfg.name,
                                on_done=lambda r: _save_cell(path, r)) if todo else [])
    return _finish(cfg, path, tasks, results, time.perf_counter() - t0, strict)


def _read_run_config(path: Path) -> tuple[Path, dict[str, Any], ExperimentConfig]:
    """A run folder's ``config.json``: its path, its content and its experiment.

    Raises
    ------
    ValueError
        Naming the file: missing, not UTF-8, not JSON, without a ``"config"`` object, or
        an experiment that does not validate.
    """
    cfg_file = path / res.CONFIG_FILE
    if not cfg_file.is_file():
        raise ValueError(f"{str(path)!r} holds no run to resume (no {res.CONFIG_FILE})")
    meta = res.read_json(cfg_file)
    res.check_config_shape(meta, cfg_file)
    cfg = _experiment_from(meta["config"], cfg_file)
    return cfg_file, meta, cfg


def _check_not_edited(cfg_file: Path, meta: dict[str, Any], cfg: ExperimentConfig,
                      run_dir: Path) -> None:
    """Refuse a ``config.json`` whose experiment is not the one its run started with.

    The record is ``config_sha256`` (of the canonical JSON of the resolved experiment)
    and ``config_at_start`` in the ``"run"`` entry; a run from before the record cannot
    be checked here, and its cells (which carry no config hash either) all run again.
    """
    run = meta.get("run", {})
    recorded = run.get("config_sha256")
    if recorded is None:
        return
    now = cfg.to_dict()
    if res.sha256_of(now) == recorded:
        return
    start = run.get("config_at_start")
    changes = (res.config_changes(start, now)
               if isinstance(start, dict) and res.sha256_of(start) == recorded else [])
    what = "; ".join(changes) if changes else (
        "its experiment no longer has the config_sha256 recorded when the run started")
    raise ValueError(
        f"{cfg_file} was edited after the run started: {what}. A resume keeps cells only "
        "under the config they ran with: undo the edit, or start the edited experiment in "
        f"a new folder with `lazyrl resume {run_dir} --fresh`")


def _write_results(
    cfg: ExperimentConfig,
    run_dir: Path,
    tasks: Sequence[_Task],
    results: list[_Result],
    wall_s: float,
    missing: Sequence[str] = (),
) -> list[dict[str, Any]]:
    # completion order varies with jobs; rows follow the (fixed) task order
    order = {t.name: i for i, t in enumerate(tasks)}
    results = sorted(results, key=lambda r: order[r.task.name])
    failures = [
        {"run": r.task.name, "kind": r.task.kind, "error": r.error} for r in results if r.error
    ]
    baselines = {r.task.env_label: r.baseline for r in results if r.task.kind == "baseline"}
    events: dict[str, tuple[str, ...]] = {}
    for r in results:
        if r.events:
            events.setdefault(r.task.env_label, r.events)
    rows: list[dict[str, Any]] = []
    line_rows: list[dict[str, Any]] = []
    for r in results:
        base = baselines.get(r.task.env_label, {})
        for rec in r.records:
            row = {**rec, "env": r.task.env_label, "agent": r.task.label, "seed": r.task.seed}
            if row.get("eval_return") is not None and "r_ref" in base:
                row["eval_score"] = float(
                    normalized_score(row["eval_return"], base["r_zero"], base["r_ref"])
                )
            (rows if r.task.kind == "cell" else line_rows).append(row)
    all_events = list(dict.fromkeys(e for ev in events.values() for e in ev))
    fixed = set(res.BASE_COLUMNS) | set(all_events) | set(res.EVAL_COLUMNS)
    stat_cols = list(dict.fromkeys(k for row in rows for k in row if k not in fixed))
    columns = [*res.BASE_COLUMNS, *all_events, *stat_cols]
    if cfg.eval_every:
        columns += list(res.EVAL_COLUMNS)
    res.write_trials(run_dir / res.TRIALS_FILE, columns, rows)

    cell_wall: dict[tuple[str, str], float] = {}
    for r in results:
        if r.task.kind == "cell":
            key = (r.task.env_label, r.task.label)
            cell_wall[key] = cell_wall.get(key, 0.0) + r.wall_s
    summary = res.run_summary(cfg, rows, line_rows, baselines, events, cell_wall, wall_s)
    summary["errors"] = failures
    summary["platforms"] = platforms_of((r.task.name, r.platform) for r in results
                                        if r.error is None)
    if missing:
        summary["missing"] = list(missing)
    traces = [f"== {r.task.name}\n{r.trace}" for r in results if r.error]
    if traces:  # written now, in case plots or the analysis are killed
        atomic_write_text(run_dir / ERRORS_FILE, "\n".join(traces))
    res.write_json(run_dir / res.SUMMARY_FILE, summary)
    from lazyrl.experiments.plots import plot_run

    try:
        summary["plots"] = [p.name for p in plot_run(run_dir)]
    except Exception as exc:
        failures.append({"run": "plots", "kind": "plots", "error": f"{type(exc).__name__}: {exc}"})
    hook = get_analysis(cfg.name)  # by name from the registry: config.json names no code
    if hook is not None:
        try:
            analysis = res.run_analysis(hook, run_dir)
            summary["claims"] = analysis.claims
            summary["analysis_markdown"] = analysis.markdown
            atomic_write_text(run_dir / ANALYSIS_FILE, analysis.markdown)
        except Exception as exc:
            failures.append(
                {"run": "analysis", "kind": "analysis", "error": f"{type(exc).__name__}: {exc}"}
            )
            traces.append(f"== analysis\n{traceback.format_exc()}")
            atomic_write_text(run_dir / ERRORS_FILE, "\n".join(traces))
    summary["errors"] = failures
    res.write_json(run_dir / res.SUMMARY_FILE, summary)
    return failures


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
    run = res.load_run(run_dir)
    notice = legacy_analysis_notice(run.config, str(run.path / res.CONFIG_FILE))
    if notice:
        warnings.warn(notice, RuntimeWarning, stacklevel=2)
    name = run.config["name"]
    hook = get_analysis(name)
    if hook is None:
        return None
    try:  # fails before anything is written
        analysis = res.run_analysis(hook, run.path)
    except Exception as exc:
        raise ValueError(f"the analysis of {name!r} failed on the files of {run.path}: "
                         f"{type(exc).__name__}: {exc}") from exc
    summary = dict(run.summary)
    summary["claims"] = analysis.claims
    summary["analysis_markdown"] = analysis.markdown
    out = run.path / ANALYSIS_FILE
    atomic_write_text(out, analysis.markdown)
    res.write_json(run.path / res.SUMMARY_FILE, summary)
    return out


__all__ = ["Plan", "RunFailedError", "load_experiment", "prepare", "reanalyze", "resume_run",
           "run_experiment"]
