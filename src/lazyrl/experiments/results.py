"""The files of a run folder, written from the tasks' results.

A run folder holds (docs/design.md §7.3):

- ``config.json``: the resolved experiment (``"config"``) and how it ran (``"run"``:
  quick mode, seeds, jobs, version, start time, platform, and the config record that a
  resume checks, :func:`lazyrl.experiments.cells.config_record`);
- ``cells/<task>.json``: one per finished task (:mod:`lazyrl.experiments.cells`);
- ``trials.csv``, ``summary.json``, ``analysis.md``, ``errors.txt`` and PNG plots,
  written here from the tasks' results (:func:`write_results`), atomically
  (:mod:`lazyrl._files`), with the umask's modes.

Everything downstream reads only these files. This module is also where their readers,
writers and statistics are found by name: :mod:`~lazyrl.experiments.runfiles` (the file
names, ``trials.csv``, :func:`load_run`), :mod:`~lazyrl.experiments.jsonio` (JSON and
config hashes), :mod:`~lazyrl.experiments.stats` (means and 95 % intervals over seeds)
and :mod:`~lazyrl.experiments.analysis` (the analysis hooks and their tables).
"""

from __future__ import annotations

import datetime as _dt
import traceback
import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from lazyrl._files import atomic_write_text
from lazyrl.experiments.analysis import (
    Analysis,
    ci_text,
    claim_counts,
    claims_table,
    fmt,
    markdown_table,
    run_analysis,
)
from lazyrl.experiments.catalog import get_analysis
from lazyrl.experiments.cells import config_record
from lazyrl.experiments.config import ExperimentConfig
from lazyrl.experiments.evaluation import normalized_score
from lazyrl.experiments.jsonio import (
    canonical_json,
    config_changes,
    json_ready,
    read_json,
    read_text,
    sha256_of,
    write_json,
)
from lazyrl.experiments.provenance import hosts_of, platform_info, platforms_of
from lazyrl.experiments.runfiles import (
    ANALYSIS_FILE,
    BASE_COLUMNS,
    CONFIG_FILE,
    ERRORS_FILE,
    EVAL_COLUMNS,
    RUN_FILES,
    SUMMARY_FILE,
    TRIALS_FILE,
    RunFiles,
    check_config_shape,
    check_run_dir,
    load_run,
    read_trials,
    write_trials,
)
from lazyrl.experiments.stats import agent_summary, band, matrix, mean_ci, run_summary
from lazyrl.experiments.tasks import BaselineTask, CellTask, Task, TaskResult


def write_run_config(run_dir: Path, cfg: ExperimentConfig, *, quick: bool,
                     quick_means: str | None, jobs: int,
                     extra: dict[str, Any] | None = None) -> Path:
    """Write ``config.json`` as a run starts: the resolved experiment (``"config"``) and
    how it runs (``"run"``: these parameters, the seeds, lazyrl's version, the start time,
    the platform and the config record that a resume checks).

    Parameters
    ----------
    run_dir : Path
    cfg : ExperimentConfig
        The resolved experiment.
    quick : bool
        Whether quick mode is on; ``quick_means`` says what it changed.
    quick_means : str or None
    jobs : int
        Worker processes.
    extra : dict, optional
        More entries of ``"run"`` (a fresh start's ``fresh_from``).
    """
    from lazyrl._version import __version__

    started = _dt.datetime.now().astimezone()
    resolved = cfg.to_dict()
    return write_json(run_dir / CONFIG_FILE, {"config": resolved, "run": {
        "quick": bool(quick), "quick_means": quick_means, "seeds": list(cfg.seed_list),
        "jobs": jobs, "lazyrl": __version__,
        "started": started.isoformat(timespec="seconds"), "platform": platform_info(),
        **config_record(resolved), **(extra or {}),
    }})


def write_results(
    cfg: ExperimentConfig,
    run_dir: Path,
    tasks: Sequence[Task],
    results: list[TaskResult],
    wall_s: float,
    missing: Sequence[str] = (),
    warn_platforms: bool = False,
) -> list[dict[str, Any]]:
    """Write ``trials.csv``, ``summary.json``, the plots, the analysis and ``errors.txt``.

    Parameters
    ----------
    cfg : ExperimentConfig
        The resolved experiment.
    run_dir : Path
    tasks : sequence of Task
        The run's tasks, in file order (the rows follow it, whatever order the results
        came back in).
    results : list of TaskResult
        One per finished or failed task.
    wall_s : float
        The run's wall time.
    missing : sequence of str
        Tasks not run yet (a partial resume): listed under ``"missing"`` in the summary.
    warn_platforms : bool
        Warn (``RuntimeWarning``) when the cells came from more than one platform; the
        summary's ``"platform_warning"`` says so either way.

    Returns
    -------
    list of dict
        The failures, ``{"run", "kind", "error"}`` each: the failed tasks, then a failed
        plot or analysis (the files that finished are written all the same).
    """
    order = {t.name: i for i, t in enumerate(tasks)}
    results = sorted(results, key=lambda r: order[r.task.name])
    failures = [{"run": r.task.name, "kind": r.task.kind, "error": r.error}
                for r in results if r.error]
    baselines = {r.task.env.label: r.baseline for r in results
                 if isinstance(r.task, BaselineTask)}
    events: dict[str, tuple[str, ...]] = {}
    for r in results:
        if r.events:
            events.setdefault(r.task.env.label, r.events)
    rows, line_rows = _trial_rows(results, baselines)
    write_trials(run_dir / TRIALS_FILE, _columns(cfg, rows, events), rows)

    summary = run_summary(cfg, rows, line_rows, baselines, events, _cell_wall(results), wall_s)
    summary["errors"] = failures
    summary["platforms"] = platforms_of((r.task.name, r.platform) for r in results
                                        if r.error is None)
    summary["hosts"] = hosts_of(r.host for r in results if r.error is None)
    if len(summary["platforms"]) > 1:
        summary["platform_warning"] = (
            f"the cells ran on {len(summary['platforms'])} different platforms; their "
            "numbers may differ in detail from a run on one")
        if warn_platforms:
            warnings.warn(f"{run_dir}: {summary['platform_warning']} (summary.json lists "
                          "each platform's cells under 'platforms')", RuntimeWarning,
                          stacklevel=3)
    if missing:
        summary["missing"] = list(missing)
    traces = [f"== {r.task.name}\n{r.trace}" for r in results if r.error]
    if traces:  # written now, in case plots or the analysis are killed
        atomic_write_text(run_dir / ERRORS_FILE, "\n".join(traces))
    write_json(run_dir / SUMMARY_FILE, summary)
    _plot(run_dir, summary, failures)
    _analyze(cfg, run_dir, summary, failures, traces)
    summary["errors"] = failures
    write_json(run_dir / SUMMARY_FILE, summary)
    return failures


def _trial_rows(results: Sequence[TaskResult], baselines: dict[str, dict[str, Any]]
                ) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """The rows of ``trials.csv`` (learning cells) and of the reference lines, with each
    evaluation's normalized score where the env has a reference."""
    rows: list[dict[str, Any]] = []
    line_rows: list[dict[str, Any]] = []
    for r in results:
        t = r.task
        if isinstance(t, BaselineTask):
            continue
        base = baselines.get(t.env.label, {})
        for rec in r.records:
            row = {**rec, "env": t.env.label, "agent": t.label, "seed": t.seed}
            if row.get("eval_return") is not None and "r_ref" in base:
                row["eval_score"] = float(
                    normalized_score(row["eval_return"], base["r_zero"], base["r_ref"])
                )
            (rows if isinstance(t, CellTask) else line_rows).append(row)
    return rows, line_rows


def _columns(cfg: ExperimentConfig, rows: Sequence[dict[str, Any]],
             events: dict[str, tuple[str, ...]]) -> list[str]:
    """``trials.csv``'s columns: the base ones, the domain events, the agents' statistics
    in first-seen order, and the eval columns when the experiment evaluates."""
    all_events = list(dict.fromkeys(e for ev in events.values() for e in ev))
    fixed = set(BASE_COLUMNS) | set(all_events) | set(EVAL_COLUMNS)
    stat_cols = list(dict.fromkeys(k for row in rows for k in row if k not in fixed))
    columns = [*BASE_COLUMNS, *all_events, *stat_cols]
    if cfg.eval_every:
        columns += list(EVAL_COLUMNS)
    return columns


def _cell_wall(results: Sequence[TaskResult]) -> dict[tuple[str, str], float]:
    """Per (env, agent label), the wall time of its learning cells summed over seeds."""
    out: dict[tuple[str, str], float] = {}
    for r in results:
        if isinstance(r.task, CellTask):
            key = (r.task.env.label, r.task.label)
            out[key] = out.get(key, 0.0) + r.wall_s
    return out


def _failure(what: str, exc: Exception) -> dict[str, Any]:
    return {"run": what, "kind": what, "error": f"{type(exc).__name__}: {exc}"}


def _plot(run_dir: Path, summary: dict[str, Any], failures: list[dict[str, Any]]) -> None:
    """Draw the plots, listing them in ``summary``; a failure is added to ``failures``."""
    from lazyrl.experiments.plots import plot_run

    try:
        summary["plots"] = [p.name for p in plot_run(run_dir)]
    except Exception as exc:
        failures.append(_failure("plots", exc))


def _analyze(cfg: ExperimentConfig, run_dir: Path, summary: dict[str, Any],
             failures: list[dict[str, Any]], traces: list[str]) -> None:
    """Run the analysis registered with the experiment's name (config.json names no
    code); a failure is added to ``failures`` and its traceback to ``errors.txt``."""
    hook = get_analysis(cfg.name)
    if hook is None:
        return
    try:
        write_analysis(run_dir, summary, run_analysis(hook, run_dir))
    except Exception as exc:
        failures.append(_failure("analysis", exc))
        traces.append(f"== analysis\n{traceback.format_exc()}")
        atomic_write_text(run_dir / ERRORS_FILE, "\n".join(traces))


def write_analysis(run_dir: Path, summary: dict[str, Any], analysis: Analysis) -> Path:
    """Write ``analysis.md`` and put the claims and the markdown into ``summary`` (the
    caller writes ``summary.json``); return the analysis file."""
    summary["claims"] = analysis.claims
    summary["analysis_markdown"] = analysis.markdown
    text = analysis.markdown.rstrip() + "\n"
    if analysis.claims:
        text += (f"\n#### Claims ({claim_counts(analysis.claims)})\n\n"
                 + claims_table(analysis.claims))
    return atomic_write_text(run_dir / ANALYSIS_FILE, text)


__all__ = [
    "ANALYSIS_FILE", "BASE_COLUMNS", "CONFIG_FILE", "ERRORS_FILE", "EVAL_COLUMNS", "RUN_FILES",
    "SUMMARY_FILE", "TRIALS_FILE", "Analysis", "RunFiles", "agent_summary", "band",
    "canonical_json", "check_config_shape", "check_run_dir", "ci_text", "config_changes",
    "fmt", "json_ready", "load_run", "markdown_table", "matrix", "mean_ci", "read_json",
    "read_text", "read_trials", "run_analysis", "run_summary", "sha256_of", "write_analysis",
    "write_json", "write_results", "write_run_config", "write_trials",
]
