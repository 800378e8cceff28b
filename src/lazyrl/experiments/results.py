"""The files of a run folder: ``trials.csv``, ``summary.json``, ``config.json`` (STYLE.md 20).

The runner writes tidy files and everything downstream (plots, the report, the analysis
hooks of later experiments) reads only them, as Stable-Baselines3's results plotter
does. This module holds the writers, the readers and the statistics they share: the mean
and 95% t-interval over seeds (DOMAINS.md §8.15).
"""

from __future__ import annotations

import csv
import hashlib
import io
import json
import math
import os
import tempfile
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike
from scipy import stats

from lazyrl._files import atomic_write_text
from lazyrl.experiments.config import ExperimentConfig
from lazyrl.types import FloatArray

CONFIG_FILE = "config.json"
TRIALS_FILE = "trials.csv"
SUMMARY_FILE = "summary.json"
RUN_FILES = (CONFIG_FILE, TRIALS_FILE, SUMMARY_FILE)
"""The files every run folder holds (plots and the report read only these)."""

BASE_COLUMNS = ("env", "agent", "seed", "trial", "return", "length", "wall_s", "failure")
"""The first columns of ``trials.csv``; domain events, agent statistics and the eval
columns follow."""
EVAL_COLUMNS = ("eval_return", "eval_score")
"""Columns filled on the trials after which a greedy evaluation ran."""
_TEXT_COLUMNS = frozenset({"env", "agent"})


@dataclass
class Analysis:
    """What an experiment's analysis hook returns (DESIGN.md: the paper's claims table)."""

    claims: list[dict[str, Any]] = field(default_factory=list)
    """The claims table: one row (column → value) per claim or measured figure."""
    markdown: str = ""
    """A markdown section for the report (tables, comments)."""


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


# -- statistics ----------------------------------------------------------------


def mean_ci(values: ArrayLike, level: float = 0.95) -> dict[str, Any]:
    """Mean, sample standard deviation and the t-interval of the mean over seeds.

    Returns
    -------
    dict
        ``{"mean", "std", "ci95": [low, high], "n"}``; ``std`` and ``ci95`` are ``None``
        with fewer than two values, everything ``None`` with none (NaNs are dropped).
    """
    x = np.asarray(values, dtype=np.float64).ravel()
    x = x[np.isfinite(x)]
    n = int(x.size)
    if n == 0:
        return {"mean": None, "std": None, "ci95": None, "n": 0}
    mean = float(x.mean())
    if n < 2:
        return {"mean": mean, "std": None, "ci95": None, "n": 1}
    std = float(x.std(ddof=1))
    half = float(stats.t.ppf(0.5 + level / 2, n - 1)) * std / math.sqrt(n)
    return {"mean": mean, "std": std, "ci95": [mean - half, mean + half], "n": n}


def band(matrix: ArrayLike, level: float = 0.95) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Per-column mean and t-interval over rows (seeds), ignoring NaNs.

    Parameters
    ----------
    matrix : array_like, shape (n_seeds, n_trials)

    Returns
    -------
    mean, low, high : ndarray, shape (n_trials,)
        ``low == high == mean`` where fewer than two seeds have a value; NaN where none.
    """
    m = np.asarray(matrix, dtype=np.float64)
    if m.ndim != 2:
        raise ValueError(f"matrix must be 2-D (n_seeds, n_trials), got shape {m.shape}")
    out = np.full((3, m.shape[1]), np.nan)
    for j in range(m.shape[1]):
        s = mean_ci(m[:, j], level)
        if s["mean"] is not None:
            lo, hi = s["ci95"] if s["ci95"] is not None else (s["mean"], s["mean"])
            out[:, j] = (s["mean"], lo, hi)
    return out[0], out[1], out[2]


def agent_summary(
    rows: Sequence[Mapping[str, Any]], last_trials: int, events: Sequence[str] = ()
) -> dict[str, Any]:
    """The ``summary.json`` block of one (env, agent): statistics over its seeds.

    Parameters
    ----------
    rows : the ``trials.csv`` rows of one env and one agent (all seeds)
    last_trials : int
        ``return_last`` is over each seed's mean return of its last this many trials.
    events : the env's domain event names (their totals are reported)

    Returns
    -------
    dict
        ``seeds``, ``trials`` (per seed), ``return_all`` and ``return_last`` (each
        :func:`mean_ci` over seeds of the per-seed mean), ``failures`` (total),
        ``events`` (totals), ``learn_wall_s`` (sum of trial wall times) and, when
        evaluation ran, ``eval_return_final`` and ``eval_score_final`` (over seeds of
        each seed's last evaluation).
    """
    by_seed: dict[int, list[Mapping[str, Any]]] = {}
    for r in rows:
        by_seed.setdefault(int(r["seed"]), []).append(r)
    seeds = sorted(by_seed)
    last_trials = min(last_trials, max((len(v) for v in by_seed.values()), default=1))
    per_all, per_last, final_ret, final_score = [], [], [], []
    for s in seeds:
        trial_rows = sorted(by_seed[s], key=lambda r: int(r["trial"]))
        ret = [float(r["return"]) for r in trial_rows]
        per_all.append(float(np.mean(ret)))
        per_last.append(float(np.mean(ret[-last_trials:])))
        evals = [r for r in trial_rows if r.get("eval_return") is not None]
        if evals:
            final_ret.append(float(evals[-1]["eval_return"]))
            score = evals[-1].get("eval_score")
            final_score.append(np.nan if score is None else float(score))
    out: dict[str, Any] = {
        "seeds": seeds,
        "trials": {str(s): len(by_seed[s]) for s in seeds},
        "return_all": mean_ci(per_all),
        "return_last": mean_ci(per_last),
        "last_trials": last_trials,
        "failures": int(sum(int(r.get("failure") or 0) for r in rows)),
        "events": {e: int(sum(int(r.get(e) or 0) for r in rows)) for e in events},
        "learn_wall_s": float(sum(float(r.get("wall_s") or 0.0) for r in rows)),
    }
    if final_ret:
        out["eval_return_final"] = mean_ci(final_ret)
        out["eval_score_final"] = mean_ci(final_score)
    return out


def run_summary(
    cfg: ExperimentConfig,
    rows: Sequence[Mapping[str, Any]],
    line_rows: Sequence[Mapping[str, Any]],
    baselines: Mapping[str, Mapping[str, Any]],
    events: Mapping[str, Sequence[str]],
    cell_wall: Mapping[tuple[str, str], float],
    wall_s: float,
) -> dict[str, Any]:
    """The ``summary.json`` of a run (before the analysis hook adds its claims).

    Parameters
    ----------
    cfg : the resolved experiment
    rows : the ``trials.csv`` rows; ``line_rows`` the reference lines' trial rows
    baselines : per env, the evaluation baseline (``r_zero``, ``r_ref``, their episodes)
    events : per env, its domain event names
    cell_wall : per (env, agent label), the wall time of its cells summed over seeds
    wall_s : the run's wall time
    """
    envs: dict[str, Any] = {}
    for e in cfg.envs:
        lab = str(e.label)
        agents = {}
        for a in cfg.agents_for(lab):
            sel = [r for r in rows if r["env"] == lab and r["agent"] == a.label]
            s = agent_summary(sel, cfg.last_trials, events.get(lab, ()))
            agents[a.label] = {"agent": a.agent, **s, "cell_wall_s": cell_wall.get((lab, a.label))}
        lines = {}
        for ref in e.reference_lines:
            _, m = matrix(line_rows, lab, str(ref.label))
            per_trial = band(m)[0] if m.size else np.zeros(0)
            lines[str(ref.label)] = {
                "agent": ref.agent,
                "return_per_trial": per_trial,
                "return_all": mean_ci(np.nanmean(m, axis=1) if m.size else []),
            }
        envs[lab] = {
            "id": e.id,
            "kwargs": e.kwargs,
            "trials": cfg.trials_for(lab),
            "events": list(events.get(lab, ())),
            "eval": dict(baselines[lab]) if baselines.get(lab) else None,
            "agents": agents,
            "reference_lines": lines,
        }
    return {
        "experiment": cfg.name,
        "seeds": list(cfg.seed_list),
        "last_trials": cfg.last_trials,
        "eval_every": cfg.eval_every,
        "wall_s": wall_s,
        "envs": envs,
    }


# -- writing -------------------------------------------------------------------


def _clean(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, np.generic):
        return _clean(value.item())
    if isinstance(value, np.ndarray):
        return [_clean(v) for v in value.tolist()]
    if isinstance(value, Mapping):
        return {str(k): _clean(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_clean(v) for v in value]
    if isinstance(value, Path):
        return str(value)
    return value


def json_ready(data: Any) -> Any:
    """``data`` as plain JSON values: tuples and arrays as lists, NumPy scalars as Python
    numbers, NaN and inf as None, keys as strings."""
    return _clean(data)


def write_json(path: Path, data: Any) -> Path:
    """Write ``data`` as indented JSON (NaN and inf become ``null``), atomically."""
    atomic_write_text(path, json.dumps(_clean(data), indent=2, allow_nan=False) + "\n")
    return path


def canonical_json(data: Any) -> str:
    """``data`` as canonical JSON: sorted keys, no spaces, tuples as lists, NaN as null.

    Two values that read back from JSON as equal give the same text, so its hash
    (:func:`sha256_of`) identifies a config whichever file or process it came from.
    """
    return json.dumps(_clean(data), sort_keys=True, separators=(",", ":"), allow_nan=False,
                      ensure_ascii=True)


def sha256_of(data: Any) -> str:
    """The SHA-256 (hex) of :func:`canonical_json` of ``data``."""
    return hashlib.sha256(canonical_json(data).encode("ascii")).hexdigest()


def config_changes(old: Any, new: Any, limit: int = 8) -> list[str]:
    """The differences between two JSON values, as ``"path (old → new)"`` strings.

    Paths are dotted keys; list items are named by their ``"label"`` (or ``"id"``) when
    every item has a distinct one — ``agents[kr-q].params.k`` — else by their index. At
    most ``limit`` entries, then one ``"... and N more"``.
    """
    out: list[str] = []

    def short(v: Any) -> str:
        text = "absent" if v is _ABSENT else json.dumps(_clean(v), ensure_ascii=False)
        return text if len(text) <= 40 else text[:37] + "..."

    def same(a: Any, b: Any) -> bool:
        if a is _ABSENT or b is _ABSENT:
            return a is b
        return canonical_json(a) == canonical_json(b)

    def walk(a: Any, b: Any, path: str) -> None:
        if same(a, b):
            return
        if isinstance(a, Mapping) and isinstance(b, Mapping):
            for k in dict.fromkeys([*a, *b]):
                walk(a.get(k, _ABSENT), b.get(k, _ABSENT), f"{path}.{k}" if path else str(k))
            return
        if isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)):
            la, lb = _item_labels(a), _item_labels(b)
            if la is not None and lb is not None:
                da, db = dict(zip(la, a, strict=True)), dict(zip(lb, b, strict=True))
                for k in dict.fromkeys([*la, *lb]):
                    walk(da.get(k, _ABSENT), db.get(k, _ABSENT), f"{path}[{k}]")
                return
            if len(a) == len(b):
                for i, (x, y) in enumerate(zip(a, b, strict=True)):
                    walk(x, y, f"{path}[{i}]")
                return
        out.append(f"{path or 'the whole value'} ({short(a)} → {short(b)})")

    walk(old, new, "")
    if len(out) > limit:
        out = [*out[:limit], f"... and {len(out) - limit} more"]
    return out


_ABSENT: Any = type("_Absent", (), {"__repr__": lambda self: "absent"})()


def _item_labels(items: Sequence[Any]) -> list[str] | None:
    """The ``label`` (else ``id``) of every item, when each has a distinct one."""
    labels = []
    for item in items:
        label = None
        if isinstance(item, Mapping):
            label = next((item[k] for k in ("label", "id") if isinstance(item.get(k), str)), None)
        if label is None:
            return None
        labels.append(label)
    return labels if len(set(labels)) == len(labels) else None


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


# -- reading -------------------------------------------------------------------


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


_INT_COLUMNS = ("seed", "trial", "length", "failure")
_FLOAT_COLUMNS = ("return", "wall_s")


def read_text(path: str | os.PathLike[str], what: str | None = None) -> str:
    """A run file's text; ``ValueError`` naming the file when it cannot be read as UTF-8."""
    p = Path(path)
    try:
        return p.read_text(encoding="utf-8")
    except UnicodeDecodeError as exc:
        raise ValueError(f"{p} is not UTF-8 text ({exc.reason} at byte {exc.start}); "
                         f"it is not a {what or p.name} lazyrl wrote") from None
    except OSError as exc:
        raise ValueError(f"{p} cannot be read ({exc.strerror or exc})") from None


def read_json(path: str | os.PathLike[str], what: str | None = None) -> Any:
    """A run file's JSON; ``ValueError`` naming the file and where the JSON breaks."""
    p = Path(path)
    try:
        return json.loads(read_text(p, what))
    except json.JSONDecodeError as exc:
        raise ValueError(f"{p} is not valid JSON ({exc.msg} at line {exc.lineno} column "
                         f"{exc.colno}); was its write cut short, or was it edited?") from None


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
    text = read_text(p, "trials.csv")
    reader = csv.reader(io.StringIO(text, newline=""))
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
            n = reader.line_num
            if not line:  # a blank line (an editor's trailing newline) holds no trial
                continue
            if len(line) != len(columns):
                raise ValueError(f"{p}, line {n}: {len(line)} fields, the header has "
                                 f"{len(columns)}")
            row = {c: _parse(c, v) for c, v in zip(columns, line, strict=True)}
            for c in ("env", "agent"):
                if not row[c]:
                    raise ValueError(f"{p}, line {n}: the {c} is empty")
            for c in _INT_COLUMNS:
                if not isinstance(row[c], int):
                    raise ValueError(f"{p}, line {n}: {c} {line[columns.index(c)]!r} is not "
                                     "an integer")
            for c in _FLOAT_COLUMNS:
                if row[c] is not None and not isinstance(row[c], (int, float)):
                    raise ValueError(f"{p}, line {n}: {c} {row[c]!r} is not a number")
            key = (row["env"], row["agent"], row["seed"], row["trial"])
            if key in seen:
                raise ValueError(f"{p}, line {n} repeats the trial of line {seen[key]} "
                                 f"(env {key[0]}, agent {key[1]}, seed {key[2]}, trial {key[3]})")
            seen[key] = n
            rows.append(row)
    except csv.Error as exc:
        raise ValueError(f"{p}, line {reader.line_num}: not CSV ({exc})") from None
    return columns, rows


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


def matrix(
    rows: Sequence[Mapping[str, Any]], env: str, agent: str, column: str = "return"
) -> tuple[list[int], FloatArray]:
    """One column of one (env, agent) as a seeds × trials array (NaN where missing).

    Returns
    -------
    seeds : list of int
        The seeds, sorted (the array's rows).
    values : ndarray, shape (n_seeds, max_trial)
        ``values[i, t - 1]`` is ``column`` at trial ``t`` of ``seeds[i]``.
    """
    sel = [r for r in rows if r["env"] == env and r["agent"] == agent]
    seeds = sorted({int(r["seed"]) for r in sel})
    n_trials = max((int(r["trial"]) for r in sel), default=0)
    out = np.full((len(seeds), n_trials), np.nan)
    where = {s: i for i, s in enumerate(seeds)}
    for r in sel:
        v = r.get(column)
        if v is not None:
            out[where[int(r["seed"])], int(r["trial"]) - 1] = float(v)
    return seeds, out


# -- analysis hooks and tables ---------------------------------------------------


def run_analysis(hook: Callable[[Path], Any], run_dir: Path) -> Analysis:
    """Call an analysis hook (from the experiment registry:
    :func:`lazyrl.experiments.catalog.get_analysis`) with ``run_dir``.

    The hook returns an :class:`Analysis`, or a ``(claims, markdown)`` pair, or a dict
    with those keys.
    """
    out = hook(run_dir)
    if isinstance(out, Analysis):
        return out
    if isinstance(out, tuple) and len(out) == 2:
        return Analysis(list(out[0]), str(out[1]))
    if isinstance(out, Mapping):
        return Analysis(list(out.get("claims", [])), str(out.get("markdown", "")))
    name = getattr(hook, "__qualname__", repr(hook))
    raise TypeError(f"analysis hook {name} returned {type(out).__name__}, not an Analysis")


def fmt(value: Any, digits: int = 4) -> str:
    """A table cell: floats to ``digits`` significant digits, ``None`` as a dash."""
    if value is None:
        return "–"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, (float, np.floating)):
        return "–" if not math.isfinite(float(value)) else f"{float(value):.{digits}g}"
    return str(value)


def markdown_table(rows: Sequence[Mapping[str, Any]], columns: Sequence[str] | None = None) -> str:
    """Render rows as a GitHub markdown table (columns: the union, in first-seen order)."""
    if not rows:
        return "(no rows)\n"
    cols = list(columns) if columns is not None else list(dict.fromkeys(k for r in rows for k in r))
    lines = ["| " + " | ".join(cols) + " |", "|" + "|".join("---" for _ in cols) + "|"]
    for r in rows:
        cells = [fmt(r.get(c)).replace("|", "\\|") for c in cols]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"
