"""``lazyrl reproduce``: run the paper's experiments and write ``report.md``.

docs/design.md §7.4: ``reproduce`` runs the paper's figures (the
experiments registered with ``paper=True`` in :mod:`lazyrl.experiments.catalog`) into
``out/<experiment>/`` and writes ``out/report.md`` with the plots and a table of the
paper's claims against the measured figures. The report is written from the run folders'
files alone, so :func:`write_report` can redo it later.
"""

from __future__ import annotations

import datetime as _dt
import os
import platform
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from lazyrl._files import atomic_write_text
from lazyrl.experiments import preflight
from lazyrl.experiments.analysis import claim_counts, claims_table, fmt, markdown_table
from lazyrl.experiments.backends import Backend
from lazyrl.experiments.catalog import paper_experiments
from lazyrl.experiments.report_html import report_html
from lazyrl.experiments.runfiles import RUN_FILES, load_run
from lazyrl.experiments.runner import RunFailedError, as_backend, prepare, run_experiment

REPORT_FILE = "report.md"
HTML_FILE = "report.html"
"""The report as one self-contained HTML file (the plots inlined)."""


def reproduce(
    out: str | os.PathLike[str] | None = None,
    quick: bool = False,
    jobs: int | None = None,
    *,
    experiments: Sequence[str] | None = None,
    progress: bool | None = None,
    strict: bool = True,
    backend: str | Backend = "loky",
    scheduler: str | None = None,
) -> Path:
    """Run the paper's experiments into ``out/<experiment>/`` and write ``out/report.md``.

    Parameters
    ----------
    out : path, optional
        Default ``results/reproduce-<timestamp>``. It must not hold a report yet.
    quick : bool
        Each experiment's quick mode (fewer seeds and trials; the report says what).
    jobs : int, optional
        Parallel worker processes (default: the CPU count).
    experiments : sequence of str, optional
        Run these instead of every paper experiment.
    progress : bool, optional
        Progress bars; default only on a terminal.
    strict : bool
        Raise :class:`RunFailedError` after writing the report when a run failed.
    backend, scheduler
        The engine the cells run on and the cluster to connect to, as for
        :func:`~lazyrl.experiments.runner.run_experiment` (docs/cluster.md).

    Returns
    -------
    Path
        The report file.

    Raises
    ------
    ValueError
        On invalid input (all experiments are checked before anything is written).
    BackendUnavailableError
        When the engine cannot be used (before anything is written).
    """
    engine = as_backend(backend, scheduler)
    names = list(experiments) if experiments is not None else paper_experiments()
    if not names:
        raise ValueError("no experiments to reproduce")
    if out is None:
        out = Path("results") / f"reproduce-{_dt.datetime.now():%Y%m%d-%H%M%S}"
    out = preflight.check_folder(out)
    if (out / REPORT_FILE).exists():
        raise ValueError(f"out {str(out)!r} already holds a {REPORT_FILE}")
    taken = [f for f in RUN_FILES if (out / f).exists()]
    if taken:
        raise ValueError(f"out {str(out)!r} is a run folder ({', '.join(taken)}), not a "
                         "folder for a report; give a new or empty folder")
    for name in names:  # validate every experiment before the first is run
        prepare(name, out=out / name, jobs=jobs, quick=quick)
    t0 = time.perf_counter()
    failures: list[dict[str, Any]] = []
    for name in names:
        try:
            run_experiment(
                name, out=out / name, jobs=jobs, quick=quick, progress=progress, strict=True,
                backend=engine,
            )
        except RunFailedError as exc:
            failures.extend({**f, "run": f"{name}/{f['run']}"} for f in exc.failures)
    report = write_report(out, names, quick=quick, wall_s=time.perf_counter() - t0)
    if failures and strict:
        raise RunFailedError(out, failures)
    return report


def _machine_line() -> str:
    import numpy
    import scipy

    from lazyrl._version import __version__

    return (
        f"lazyrl {__version__}, Python {platform.python_version()}, numpy {numpy.__version__}, "
        f"scipy {scipy.__version__}, {platform.platform()}, {os.cpu_count()} CPU(s)"
    )


KEPT_RESULTS = {
    "references": "docs/results/references/",
    "fig1-forgetting": "docs/results/fig1-forgetting/",
    "fig3-prioritized-sweeping": "docs/results/fig3-prioritized-sweeping/",
    "domains": "docs/results/domains-10seeds/",
}
"""Where the repository keeps each experiment's full (10-seed) run."""


def _quick_note(name: str, claims: Sequence[dict[str, Any]]) -> str:
    """What a quick run's claims can and cannot say, and where the full figures are."""
    untested = sum(1 for c in claims if c.get("holds") is None)
    text = ("**Quick mode.** Fewer seeds and trials than the full run: a claim about "
            "learning speed or a difference between agents is expected to hold only in the "
            "full run, where the statistics have the seeds they need")
    if untested:
        text += (f"; {untested} of the {len(claims)} claims here have too few seeds to be "
                 "tested at all and are marked untested, not failed")
    where = KEPT_RESULTS.get(name)
    if where:
        text += f". The full run's figures are kept in the repository's `{where}`"
    return text + "."


def _experiment_section(out: Path, name: str) -> str:
    run = load_run(out / name)
    meta, summary = run.run, run.summary
    cfg = run.config
    trials = sorted({int(e.get("trials") or cfg["trials"]) for e in cfg["envs"]})
    lines = [f"## {name}", "", cfg.get("description", ""), ""]
    lines.append(
        f"Ran {len(meta.get('seeds', []))} seed(s) × {', '.join(map(str, trials))} trial(s) "
        f"per run on {len(cfg['envs'])} env(s) and {len(cfg['agents'])} agent(s)"
        + (f"; quick mode: {meta['quick_means']}" if meta.get("quick") else "; full run")
        + f"; wall time {summary.get('wall_s', float('nan')):.1f} s."
    )
    lines.append("")
    if meta.get("quick"):
        lines += [_quick_note(name, summary.get("claims") or []), ""]
    for plot in summary.get("plots", []):
        lines += [f"![{name}: {plot}]({name}/{plot})", ""]
    markdown = summary.get("analysis_markdown")
    if markdown:
        lines += [markdown.rstrip(), ""]
    else:
        lines += ["#### Returns per env and agent", "", markdown_table(_generic_table(summary))]
    claims = summary.get("claims")
    if claims:
        lines += [f"#### Claims ({claim_counts(claims)})", "", claims_table(claims)]
    errors = summary.get("errors")
    if errors:
        lines += [
            f"#### Failures ({len(errors)}; tracebacks in `{name}/errors.txt`)",
            "",
            markdown_table(errors),
        ]
    return "\n".join(lines).rstrip() + "\n"


def _generic_table(summary: dict[str, Any]) -> list[dict[str, Any]]:
    rows = []
    for env, block in summary.get("envs", {}).items():
        for agent, s in block.get("agents", {}).items():
            r = s["return_last"]
            rows.append(
                {
                    "env": env,
                    "agent": agent,
                    f"return, last {s['last_trials']} trials": (
                        f"{fmt(r['mean'])} ± {fmt(r['std'])}"
                    ),
                    "failures": s["failures"],
                    "eval score": (s.get("eval_score_final") or {}).get("mean"),
                }
            )
    return rows


def write_report(
    out: str | os.PathLike[str], names: Sequence[str], quick: bool, wall_s: float = np.nan
) -> Path:
    """Write ``out/report.md`` from the run folders ``out/<name>/`` (files only)."""
    out = Path(out)
    header = [
        "# lazyrl — reproduction of Forbes & Andre, “Practical reinforcement learning in "
        "continuous domains”",
        "",
        f"- Experiments: {', '.join(names)}",
        f"- Mode: {'quick' if quick else 'full'}"
        + (
            " — each experiment's quick mode runs fewer seeds and trials (listed per "
            "experiment below), so the figures are smoke-level, not the paper's statistics"
            if quick
            else ""
        ),
        f"- Date: {_dt.datetime.now().astimezone():%Y-%m-%d %H:%M %Z}",
        f"- Machine: {_machine_line()}",
        f"- Wall time: {wall_s:.1f} s",
        "",
    ]
    sections = [_experiment_section(out, n) for n in names]
    text = "\n".join(header) + "\n" + "\n".join(sections)
    atomic_write_text(out / HTML_FILE, report_html(text, out))
    return atomic_write_text(out / REPORT_FILE, text)
