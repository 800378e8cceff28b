"""Helpers every benchmark shares: machine info, timing, an aligned text table.

docs/design.md §2.1 (``bench/``): speed, scaling and sample-efficiency benchmarks ship
inside the package so ``lazyrl bench`` works after ``pip install .``; docs/design.md §8.5:
keep a benchmark beside every hot path. Each benchmark module exposes
``run(quick: bool = False) -> dict`` returning ``{"name", "machine", "rows", "notes"}``.
"""

from __future__ import annotations

import datetime as _dt
import math
import os
import platform
import statistics
import time
from collections.abc import Callable, Mapping, Sequence
from typing import Any, NamedTuple


class Timing(NamedTuple):
    """Seconds per call of a timed function."""

    best: float
    """The fastest repeat (the least disturbed by other load)."""
    median: float
    """The median repeat."""


def timeit(fn: Callable[[], Any], repeat: int = 5, number: int = 1) -> Timing:
    """Time ``fn()``: ``repeat`` rounds of ``number`` calls, in seconds per call.

    Parameters
    ----------
    fn : callable with no arguments
    repeat : int
        Rounds; the best and the median over rounds are returned.
    number : int
        Calls per round (raise it for functions faster than about 1 ms).

    Returns
    -------
    Timing
        ``(best, median)`` seconds per call, measured with :func:`time.perf_counter`.
    """
    for value, what in ((repeat, "repeat"), (number, "number")):
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise ValueError(f"{what} must be a positive integer, got {value!r}")
    per_call = []
    for _ in range(repeat):
        start = time.perf_counter()
        for _ in range(number):
            fn()
        per_call.append((time.perf_counter() - start) / number)
    return Timing(min(per_call), statistics.median(per_call))


def machine_info() -> dict[str, Any]:
    """Python, numpy and scipy versions, CPU count, platform and the date (ISO 8601)."""
    import numpy
    import scipy

    from lazyrl._version import __version__

    return {
        "python": platform.python_version(),
        "numpy": numpy.__version__,
        "scipy": scipy.__version__,
        "lazyrl": __version__,
        "cpu_count": os.cpu_count(),
        "platform": platform.platform(),
        "processor": platform.processor() or platform.machine(),
        "date": _dt.datetime.now().astimezone().isoformat(timespec="seconds"),
    }


def _text(value: Any) -> str:
    if value is None:
        return "-"
    if isinstance(value, bool):
        return str(value)
    if isinstance(value, float):
        if not math.isfinite(value):
            return str(value)
        return f"{value:.4g}"
    return str(value)


TABLE_WIDTH = 100
"""The widest line a printed table may have; wider tables are split into column blocks."""


def format_table(rows: Sequence[Mapping[str, Any]], width: int = TABLE_WIDTH) -> str:
    """Rows as an aligned text table: columns are the union of keys in first-seen order,
    numbers right-aligned (floats to 4 significant digits), text left-aligned.

    A table wider than ``width`` is printed as blocks of columns, one under the other, each
    starting with the first column (the row's name), so no line is wider than ``width``
    unless a single column is.
    """
    if not rows:
        return "(no rows)"
    columns = list(dict.fromkeys(k for r in rows for k in r))
    cells = [[_text(r.get(c)) for c in columns] for r in rows]
    numeric = [
        all(isinstance(r.get(c), (int, float)) or r.get(c) is None for r in rows) for c in columns
    ]
    widths = [max(len(c), *(len(row[i]) for row in cells)) for i, c in enumerate(columns)]

    def block(idx: Sequence[int]) -> list[str]:
        def line(values: Sequence[str]) -> str:
            parts = [values[i].rjust(widths[i]) if numeric[i] else values[i].ljust(widths[i])
                     for i in idx]
            return "  ".join(parts).rstrip()

        out = [line(columns), line(["-" * w for w in widths])]
        out.extend(line(row) for row in cells)
        return out

    if sum(widths) + 2 * (len(widths) - 1) <= width or len(columns) < 3:
        return "\n".join(block(range(len(columns))))
    groups: list[list[int]] = [[]]
    used = widths[0]
    for i in range(1, len(columns)):
        if groups[-1] and used + 2 + widths[i] > width:
            groups.append([])
            used = widths[0]
        groups[-1].append(i)
        used += 2 + widths[i]
    return "\n\n".join("\n".join(block([0, *g])) for g in groups)
