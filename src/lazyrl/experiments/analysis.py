"""What an analysis hook returns, how it is called, and the tables it writes.

An experiment's analysis hook (registered with it, :mod:`lazyrl.experiments.catalog`)
reads a run folder's files and returns its claims table and a markdown section for the
report (docs/design.md §7.4); :func:`fmt`, :func:`ci_text` and
:func:`markdown_table` are the cells and tables every hook and the report write.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np


@dataclass
class Analysis:
    """What an experiment's analysis hook returns: the paper's claims table and a report
    section."""

    claims: list[dict[str, Any]] = field(default_factory=list)
    """The claims table: one row (column → value) per claim or measured figure."""
    markdown: str = ""
    """A markdown section for the report (tables, comments)."""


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


def ci_text(stats: Mapping[str, Any]) -> str:
    """A :func:`~lazyrl.experiments.stats.mean_ci` as a table cell: ``mean [low, high]``,
    the mean alone with one value, a dash with none."""
    if stats.get("mean") is None:
        return "–"
    if stats.get("ci95") is None:
        return fmt(stats["mean"])
    lo, hi = stats["ci95"]
    return f"{fmt(stats['mean'])} [{fmt(lo)}, {fmt(hi)}]"


def claim_counts(claims: Sequence[Mapping[str, Any]]) -> str:
    """"H held, F failed, U untested": a claim whose ``holds`` is None (too few seeds, a
    figure not recorded) is untested, not failed."""
    held = sum(1 for c in claims if c.get("holds") is True)
    failed = sum(1 for c in claims if c.get("holds") is False)
    return f"{held} held, {failed} failed, {len(claims) - held - failed} untested"


def claims_table(claims: Sequence[Mapping[str, Any]]) -> str:
    """The claims as a markdown table, ``holds`` spelled out (held, failed, untested)."""
    word = {True: "held", False: "failed", None: "untested"}
    rows = [{**c, "holds": word.get(c.get("holds"), str(c.get("holds")))} for c in claims]
    return markdown_table(rows)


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
