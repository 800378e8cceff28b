"""Cell files and config hashes: what a resume may keep of a run, and what it refuses.

Every task that finishes leaves ``cells/<task>.json``: its identity (kind, env, agent
label, seed, trials), ``config`` (everything that decides its numbers,
:func:`cell_config`) and its SHA-256 ``config_sha256``, then its records, events,
baseline, wall time and platform. A resume keeps a cell only when all of these match the
run's task and it holds one record per trial (:func:`load_cells`); any other cell runs
again, with a warning naming it and why, and its file is moved to ``cells/rejected/``.

The run's ``config.json`` records the experiment it started with (:func:`config_record`);
a resume refuses a ``config.json`` edited since (:func:`check_not_edited`), naming the
changed keys: the kept cells would silently belong to another experiment.
"""

from __future__ import annotations

import datetime as _dt
import json
import math
import os
import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from lazyrl.experiments.config import ExperimentConfig
from lazyrl.experiments.jsonio import config_changes, json_ready, sha256_of, write_json
from lazyrl.experiments.provenance import platform_info
from lazyrl.experiments.tasks import BaselineTask, CellTask, Task, TaskResult

CELLS_DIR = "cells"
"""Sub-folder of a run holding one JSON file per finished task (what a resume keeps)."""
REJECTED_DIR = "rejected"
"""Sub-folder of :data:`CELLS_DIR` where a resume moves the cell files it does not keep."""
CELL_FORMAT = 1
"""Version of the cell files' content; part of every cell's config hash, so a change of
what a cell holds or means makes older cells run again."""


def cell_path(run_dir: Path, task: Task) -> Path:
    """Where ``task``'s cell file is in ``run_dir``."""
    return run_dir / CELLS_DIR / f"{task.name}.json"


def _identity(task: Task) -> dict[str, Any]:
    """What a cell file says it is: kind, env, agent label and seed (a baseline has no
    agent and seed 0)."""
    if isinstance(task, BaselineTask):
        return {"kind": task.kind, "env": task.env.label, "agent": "", "seed": 0}
    return {"kind": task.kind, "env": task.env.label, "agent": task.label, "seed": task.seed}


def cell_config(task: Task) -> dict[str, Any]:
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
        "env": {"id": task.env.spec.id, "kwargs": task.env.kwargs},
        "seed": _identity(task)["seed"],
    }
    if isinstance(task, BaselineTask):
        ev, ref = task.evaluation, task.evaluation.reference
        out["evaluation"] = {"starts": ev.starts, "seeds": ev.seeds}
        out["reference"] = None if ref is None else {"agent": ref.agent, "params": ref.params}
        return json_ready(out)
    out["env"]["start_states"] = task.env.start_states
    out["trials"] = task.env.trials
    out["agent"] = {"name": task.agent.spec.name, "params": task.agent.params}
    if isinstance(task, CellTask) and task.evaluation is not None:
        s = task.evaluation
        out["evaluation"] = {"starts": s.config.starts, "seeds": s.config.seeds,
                             "every": s.every, "first": s.first}
    return json_ready(out)


def save_cell(run_dir: Path, r: TaskResult) -> None:
    """Keep a finished task's output (failed tasks are not kept: a resume re-runs them)."""
    if r.error is not None:
        return
    t, config = r.task, cell_config(r.task)
    who = _identity(t)
    write_json(cell_path(run_dir, t), {
        "format": CELL_FORMAT, "name": t.name, "kind": who["kind"], "env": who["env"],
        "agent": who["agent"], "seed": who["seed"],
        "trials": None if isinstance(t, BaselineTask) else t.env.trials,
        "config": config, "config_sha256": sha256_of(config),
        "records": r.records, "events": list(r.events), "baseline": r.baseline,
        "wall_s": r.wall_s, "platform": r.platform, "host": r.host,
    })


# -- does a cell file hold the finished task? -------------------------------------


def _cell_mismatch(data: Any, task: Task) -> str | None:
    """Why a cell file's content is not the finished ``task``; None when it is."""
    if not isinstance(data, dict):
        return f"it holds a JSON {type(data).__name__}, not an object"
    if data.get("name") != task.name:
        return f"it names the task {data.get('name')!r}"
    if not isinstance(data.get("config_sha256"), str):
        return ("it records no config hash, as cells written before lazyrl recorded the "
                "config they ran under do")
    for key, want in _identity(task).items():
        if data.get(key) != want:
            return f"it is {key} {data.get(key)!r}, not {want!r}"
    expected = cell_config(task)
    ran = data.get("config")
    if not isinstance(ran, dict) or sha256_of(ran) != data["config_sha256"] or (
        data["config_sha256"] != sha256_of(expected)
    ):
        changes = config_changes(ran, expected, limit=4) if isinstance(ran, dict) else []
        return ("it ran under another config ("
                + ("; ".join(changes) if changes else "its config_sha256 differs") + ")")
    records = data.get("records")
    if not isinstance(records, list) or not all(isinstance(r, dict) for r in records):
        return "its records are not a list of objects"
    why = (_baseline_mismatch(data.get("baseline"), task) if isinstance(task, BaselineTask)
           else _records_mismatch(records, task.env.trials))
    return why if why is not None else _trailer_mismatch(data)


def _baseline_mismatch(base: Any, task: BaselineTask) -> str | None:
    ev = task.evaluation
    if not isinstance(base, dict) or not isinstance(base.get("r_zero"), (int, float)):
        return "its baseline has no zero-action return"
    if base.get("episodes") != ev.episodes:
        return f"its baseline has {base.get('episodes')!r} episodes, not {ev.episodes}"
    if ev.reference is not None and not isinstance(base.get("r_ref"), (int, float)):
        return "its baseline has no reference return"
    return None


def _records_mismatch(records: list[dict[str, Any]], trials: int) -> str | None:
    if len(records) != trials:
        return f"it holds {len(records)} of {trials} trials"
    numbers = [r.get("trial") for r in records]
    if numbers != list(range(1, trials + 1)):
        return f"its trials are numbered {numbers[:5]}..., not 1 to {trials}"
    lacking = next((k for r in records for k in ("return", "length") if k not in r), None)
    if lacking is not None:
        return f"a record lacks its {lacking!r}"
    return None


def _trailer_mismatch(data: dict[str, Any]) -> str | None:
    """What is wrong with the fields after the records (events, wall time, platform)."""
    events = data.get("events")
    if not isinstance(events, list) or not all(isinstance(e, str) for e in events):
        return "its events are not a list of names"
    if not isinstance(data.get("wall_s"), (int, float)):
        return "its wall_s is not a number"
    plat = data.get("platform")
    if plat is not None and not isinstance(plat, dict):
        return "its platform is not an object"
    host = data.get("host")
    if host is not None and not isinstance(host, str):
        return "its host is not a string"
    return None


def load_cell(run_dir: Path, task: Task) -> tuple[TaskResult | None, str | None]:
    """A finished task's output from its cell file.

    Returns
    -------
    (result, None)
        When the file matches the task.
    (None, None)
        When there is no file.
    (None, why)
        When the file is unreadable or does not match: the task must run again.
    """
    path = cell_path(run_dir, task)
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
    return TaskResult(task, records, tuple(data["events"]), dict(data["baseline"]),
                      float(data["wall_s"]), platform=dict(plat) if plat else None,
                      host=data.get("host")), None


# -- what a resume keeps ---------------------------------------------------------------


def load_cells(run_dir: Path, tasks: Sequence[Task], *, partial: bool) -> list[TaskResult]:
    """The cells a resume keeps.

    A full resume warns once, naming each rejected cell and why, and moves the rejected
    files to ``cells/rejected/`` (they are about to be replaced), so that nothing saved is
    lost. A partial resume runs nothing, so it would write ``trials.csv`` without the
    rejected cells' rows: it refuses (``ValueError``), and writes nothing.
    """
    kept: list[TaskResult] = []
    rejected: list[tuple[Task, str]] = []
    for t in tasks:
        r, why = load_cell(run_dir, t)
        if r is not None:
            kept.append(r)
        elif why is not None:
            rejected.append((t, why))
    if not rejected:
        return kept
    listing = _rejection_listing(rejected)
    if partial:
        raise ValueError(
            f"{len(rejected)} cell file(s) in {run_dir / CELLS_DIR} do not match the run: "
            f"{listing}. A partial resume would write the run files without them; "
            "`lazyrl resume` runs them again (keeping the files in "
            f"{CELLS_DIR}/{REJECTED_DIR}/)")
    for t, _ in rejected:
        _set_aside(cell_path(run_dir, t))
    warnings.warn(f"{len(rejected)} cell file(s) do not match the run and run again: "
                  f"{listing}; the files are kept in {CELLS_DIR}/{REJECTED_DIR}/",
                  RuntimeWarning, stacklevel=3)
    return kept


def _rejection_listing(rejected: list[tuple[Task, str]]) -> str:
    """The rejected cells grouped by reason: ``a, b (why); c (why)`` (six names a reason)."""
    by_reason: dict[str, list[str]] = {}
    for t, why in rejected:
        by_reason.setdefault(why, []).append(t.name)
    parts = []
    for why, names in by_reason.items():
        more = f" and {len(names) - 6} more" if len(names) > 6 else ""
        parts.append(", ".join(names[:6]) + more + f" ({why})")
    return "; ".join(parts)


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


def record_resume(cfg_file: Path, meta: dict[str, Any], cfg: ExperimentConfig,
                  kept: Sequence[TaskResult], ran: int, jobs: int,
                  backend: dict[str, Any] | None = None) -> None:
    """Add this resume to ``config.json``'s ``"run"`` entry and rewrite the file.

    A run from before the config record gets it now (edits are seen from then on). When
    cells kept from another platform (or an unrecorded one) are joined by new ones, a
    ``RuntimeWarning`` says that the new cells' numbers may differ in detail.
    """
    here = platform_info()
    run = meta.setdefault("run", {})
    if "config_sha256" not in run:
        run.update(config_record(cfg.to_dict()))
    run.setdefault("resumed", []).append({
        "at": _dt.datetime.now().astimezone().isoformat(timespec="seconds"),
        "kept": len(kept), "ran": ran, "jobs": jobs, "platform": here, **(backend or {}),
    })
    other = [c.task.name for c in kept if c.platform != here]
    if other and ran:
        warnings.warn(
            f"{len(other)} of the {len(kept)} kept cells ran on another platform or an "
            f"unrecorded one (e.g. {other[0]}); the new cells' numbers may differ in detail "
            "from what an uninterrupted run there would give (summary.json lists the "
            "platforms)", RuntimeWarning, stacklevel=3)
    write_json(cfg_file, meta)


# -- the run's config record -------------------------------------------------------------


def config_record(resolved: dict[str, Any]) -> dict[str, Any]:
    """What ``config.json``'s ``"run"`` entry records of the experiment it started with:
    a resume compares the ``"config"`` entry against it (:func:`check_not_edited`)."""
    return {"config_sha256": sha256_of(resolved), "config_at_start": resolved}


def check_not_edited(cfg_file: Path, meta: dict[str, Any], cfg: ExperimentConfig,
                     run_dir: Path) -> None:
    """Refuse a ``config.json`` whose experiment is not the one its run started with.

    The record is ``config_sha256`` (of the canonical JSON of the resolved experiment)
    and ``config_at_start`` in the ``"run"`` entry; a run from before the record cannot
    be checked here, and its cells (which carry no config hash either) all run again.

    Raises
    ------
    ValueError
        Naming the file and the changed keys.
    """
    run = meta.get("run", {})
    recorded = run.get("config_sha256")
    if recorded is None:
        return
    now = cfg.to_dict()
    if sha256_of(now) == recorded:
        return
    start = run.get("config_at_start")
    changes = (config_changes(start, now)
               if isinstance(start, dict) and sha256_of(start) == recorded else [])
    what = "; ".join(changes) if changes else (
        "its experiment no longer has the config_sha256 recorded when the run started")
    raise ValueError(
        f"{cfg_file} was edited after the run started: {what}. A resume keeps cells only "
        "under the config they ran with: undo the edit, or start the edited experiment in "
        f"a new folder with `lazyrl resume {run_dir} --fresh`")
