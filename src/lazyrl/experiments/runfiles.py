"""A run folder's files by name, ``trials.csv`` written and read, a run folder read back.

The runner writes tidy files and everything downstream (plots, the report, the analysis
hooks) reads only them, as Stable-Baselines3's results plotter does: :func:`load_run`
reads a run folder without the code that ran it, checking what it reads and naming the
file and the line where it is not what lazyrl writes.
"""

from __future__ import annotations

import csv
import io
import math
import os
import tempfile
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from lazyrl._files import atomic_write_text
from lazyrl.experiments.jsonio import read_json, read_text

CONFIG_FILE = "config.json"
TRIALS_FILE = "trials.csv"
SUMMARY_FILE = "summary.json"
RUN_FILES = (CONFIG_FILE, TRIALS_FILE, SUMMARY_FILE)
"""The files every run folder holds (plots and the report read only these)."""
ERRORS_FILE = "errors.txt"
"""The tracebacks of the tasks that failed (only when some did)."""
ANALYSIS_FILE = "analysis.md"
"""The analysis hook's markdown (only for an experiment registered with one)."""

BASE_COLUMNS = ("env", "agent", "seed", "trial", "return", "length", "wall_s", "failure")
"""The first columns of ``trials.csv``; domain events, agent statistics and the eval
columns follow."""
EVAL_COLUMNS = ("eval_return", "eval_score", "eval_failures")
"""Columns filled on the trials after which a greedy evaluation ran: the mean greedy
return, its normalized score (where the env has a reference), and how many of the
evaluation's episodes failed (ended by ``terminated``, not by the time limit)."""
_TEXT_COLUMNS = frozenset({"env", "agent"})
_INT_COLUMNS = ("seed", "trial", "length", "failure")
_FLOAT_COLUMNS = ("return", "wall_s")


@dataclass
class RunFiles:
    """A run folder as read back from its files (never from in-memory objects)."""

    path: Path
    config: dict[str, Any]
    """``config.json``'s ``"config"`` entry: the resolved experiment, as a plain dict."""
    run: dict[str, Any]
    """``config.json``'s ``"run"`` entry: quick mode, seeds, jobs, version, start time."""
    columns: list[str]
    rows: list[dict[str, Any]]
    """``trials.csv``, one dict per trial; blank cells are ``None``."""
    summary: dict[str, Any]


# -- trials.csv ------------------------------------------------------------------


def _cell(value: Any) -> str:
    if value is None:
        return ""
    if isinstance(value, (bool, np.bool_)):
        return str(int(value))
    if isinstance(value, (int, np.integer)):
        return str(int(value))
    if isinstance(value, (float, np.floating)):
        return "" if not math.isfinite(float(value)) else repr(float(value))
    return str(value)


def write_trials(path: Path, columns: Sequence[str], rows: Iterable[Mapping[str, Any]]) -> Path:
    """Write ``trials.csv``: the given columns in order, blank where a row lacks one.

    Floats are written with ``repr`` (round-trip exact), so two runs with the same seed
    give byte-identical files apart from the ``wall_s`` column.
    """
    lines: list[list[str]] = [list(columns)]
    lines.extend([_cell(row.get(c)) for c in columns] for row in rows)
    with tempfile.SpooledTemporaryFile(mode="w+", newline="") as buf:
        csv.writer(buf, lineterminator="\n").writerows(lines)
        buf.seek(0)
        atomic_write_text(path, buf.read())
    return path


def _parse(column: str, text: str) -> Any:
    if text == "":
        return None
    if column in _TEXT_COLUMNS:
        return text
    for kind in (int, float):
        try:
            return kind(text)
        except ValueError:
            pass
    return text


def read_trials(path: str | os.PathLike[str]) -> tuple[list[str], list[dict[str, Any]]]:
    """Read ``trials.csv`` back: its columns and one dict per row (numbers parsed).

    Raises
    ------
    ValueError
        Naming the file and the line when it is not a ``trials.csv`` as the runner writes
        them: a header without the :data:`BASE_COLUMNS`, a row with more or fewer fields
        than the header, a seed, trial, length or failure that is not an integer, a return
        or wall time that is not a number, an empty env or agent, or an
        (env, agent, seed, trial) that repeats.
    """
    p = Path(path)
    reader = csv.reader(io.StringIO(read_text(p, "trials.csv"), newline=""))
    try:
        columns = next(reader)
    except StopIteration:
        raise ValueError(f"{p} is empty; a trials.csv starts with its header") from None
    except csv.Error as exc:
        raise ValueError(f"{p}, line 1: not CSV ({exc})") from None
    missing = [c for c in BASE_COLUMNS if c not in columns]
    if missing:
        raise ValueError(f"{p} lacks the column(s) {missing}")
    if len(set(columns)) != len(columns):
        raise ValueError(f"{p} repeats a column in its header")
    rows: list[dict[str, Any]] = []
    seen: dict[tuple[Any, ...], int] = {}
    try:
        for line in reader:
            if not line:  # a blank line (an editor's trailing newline) holds no trial
                continue
            row = _trial_row(p, reader.line_num, columns, line)
            key = (row["env"], row["agent"], row["seed"], row["trial"])
            if key in seen:
                raise ValueError(f"{p}, line {reader.line_num} repeats the trial of line "
                                 f"{seen[key]} (env {key[0]}, agent {key[1]}, seed {key[2]}, "
                                 f"trial {key[3]})")
            seen[key] = reader.line_num
            rows.append(row)
    except csv.Error as exc:
        raise ValueError(f"{p}, line {reader.line_num}: not CSV ({exc})") from None
    return columns, rows


def _trial_row(p: Path, n: int, columns: list[str], line: list[str]) -> dict[str, Any]:
    """Line ``n`` of ``trials.csv`` as a row, or ``ValueError`` naming what is wrong."""
    if len(line) != len(columns):
        raise ValueError(f"{p}, line {n}: {len(line)} fields, the header has {len(columns)}")
    row = {c: _parse(c, v) for c, v in zip(columns, line, strict=True)}
    for c in ("env", "agent"):
        if not row[c]:
            raise ValueError(f"{p}, line {n}: the {c} is empty")
    for c in _INT_COLUMNS:
        if not isinstance(row[c], int):
            raise ValueError(f"{p}, line {n}: {c} {line[columns.index(c)]!r} is not an integer")
    for c in _FLOAT_COLUMNS:
        if row[c] is not None and not isinstance(row[c], (int, float)):
            raise ValueError(f"{p}, line {n}: {c} {row[c]!r} is not a number")
    return row


# -- the run folder -------------------------------------------------------------------


def check_run_dir(run_dir: str | os.PathLike[str]) -> Path:
    """Return ``run_dir`` as a Path, or raise ``ValueError`` naming the missing run files."""
    path = Path(run_dir)
    if not path.is_dir():
        raise ValueError(f"run folder {str(path)!r} does not exist or is not a folder")
    missing = [f for f in RUN_FILES if not (path / f).is_file()]
    if missing:
        raise ValueError(f"{str(path)!r} is not a run folder: it lacks {', '.join(missing)}")
    return path


def load_run(run_dir: str | os.PathLike[str]) -> RunFiles:
    """Read a run folder's ``config.json``, ``trials.csv`` and ``summary.json``.

    Raises
    ------
    ValueError
        If a run file is missing or unreadable (the message names it).
    """
    path = check_run_dir(run_dir)
    meta = read_json(path / CONFIG_FILE)
    check_config_shape(meta, path / CONFIG_FILE)
    summary = read_json(path / SUMMARY_FILE)
    if not isinstance(summary, dict):
        raise ValueError(f"{path / SUMMARY_FILE} must hold a JSON object, got "
                         f"{type(summary).__name__}")
    columns, rows = read_trials(path / TRIALS_FILE)
    return RunFiles(path, meta["config"], meta.get("run", {}), columns, rows, summary)


def check_config_shape(meta: Any, path: Path) -> None:
    """Check that a ``config.json`` has the entries the plots and the report read.

    This is a check of shape, not a validation of the experiment
    (:meth:`ExperimentConfig.from_dict` does that, and needs the envs and agents
    registered): a run folder can be plotted in a process that cannot run it.

    Raises
    ------
    ValueError
        Naming ``path`` and the first entry that is missing or of the wrong kind.
    """
    if not isinstance(meta, dict):
        raise ValueError(f"{path} must hold a JSON object, got {type(meta).__name__}")
    cfg = meta.get("config")
    if not isinstance(cfg, dict):
        raise ValueError(f"{path} has no 'config' entry (the experiment as a JSON object)")
    if not isinstance(meta.get("run", {}), dict):
        raise ValueError(f"{path}: its 'run' entry must be a JSON object")
    if not isinstance(cfg.get("name"), str):
        raise ValueError(f"{path}: config.name must be a string, got {cfg.get('name')!r}")
    for key in ("envs", "agents"):
        items = cfg.get(key)
        if not isinstance(items, list) or not items:
            raise ValueError(f"{path}: config.{key} must be a non-empty list, got {items!r}")
        for i, item in enumerate(items):
            if not isinstance(item, dict) or not isinstance(item.get("label"), str):
                raise ValueError(f"{path}: config.{key}[{i}] must be an object with a string "
                                 f"'label', got {item!r}")
        if key == "agents":
            for item in items:
                if item.get("envs") is not None and not isinstance(item["envs"], list):
                    raise ValueError(f"{path}: envs of agent {item['label']!r} must be a list")
