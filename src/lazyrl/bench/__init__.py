"""``lazyrl bench NAME``: run a benchmark module and write its JSON.

Each benchmark lives in its own module (``BENCHMARKS``) exposing
``run(quick: bool = False) -> dict`` that returns ``{"name": str, "machine": {...},
"rows": [dict, ...], "notes": [str, ...]}``; :func:`run_benchmark` imports it, adds the
machine info (:func:`lazyrl.bench._common.machine_info`), writes the JSON and prints the
rows as an aligned table.
"""

from __future__ import annotations

import importlib
import importlib.util
import json
import os
import sys
import textwrap
from pathlib import Path
from typing import Any, TextIO

from lazyrl.bench._common import TABLE_WIDTH, Timing, format_table, machine_info, timeit

BENCHMARKS: dict[str, str] = {
    "forest": "lazyrl.bench.forest",
    "learned": "lazyrl.bench.learned",
    "memory": "lazyrl.bench.memory",
    "model": "lazyrl.bench.model",
    "planning": "lazyrl.bench.planning",
    "summary": "lazyrl.bench.summary",
}
"""Benchmark name → module; each module has ``run(quick=False) -> dict``."""


def _exists(module: str) -> bool:
    try:
        return importlib.util.find_spec(module) is not None
    except ModuleNotFoundError:  # a missing parent package
        return False


def available_benchmarks() -> list[str]:
    """The names in :data:`BENCHMARKS` whose module is installed."""
    return [name for name, module in BENCHMARKS.items() if _exists(module)]


def _load(name: str) -> Any:
    available = ", ".join(available_benchmarks()) or "(none yet)"
    if name not in BENCHMARKS:
        raise ValueError(f"unknown benchmark {name!r}; available: {available}")
    if not _exists(BENCHMARKS[name]):
        raise ValueError(
            f"benchmark {name!r} is not written yet (no module {BENCHMARKS[name]}); "
            f"available: {available}"
        )
    module = importlib.import_module(BENCHMARKS[name])
    if not callable(getattr(module, "run", None)):
        raise ValueError(f"benchmark module {BENCHMARKS[name]} has no run(quick) function")
    return module


def _check_result(name: str, result: Any) -> dict[str, Any]:
    if not isinstance(result, dict):
        raise TypeError(f"benchmark {name!r} returned {type(result).__name__}, not a dict")
    rows = result.get("rows")
    if not isinstance(rows, list) or not all(isinstance(r, dict) for r in rows):
        raise TypeError(f"benchmark {name!r} must return 'rows' as a list of dicts")
    notes = result.get("notes", [])
    if not isinstance(notes, list) or not all(isinstance(n, str) for n in notes):
        raise TypeError(f"benchmark {name!r} must return 'notes' as a list of strings")
    return result


def run_benchmark(
    name: str,
    out: str | os.PathLike[str] | None = None,
    quick: bool = False,
    stream: TextIO | None = None,
    echo: bool = True,
) -> Path:
    """Run the benchmark ``name``, write its JSON and print its table.

    Parameters
    ----------
    name : str
        A key of :data:`BENCHMARKS`.
    out : path, optional
        The JSON file; default ``bench-<name>.json`` in the working directory.
    quick : bool
        Passed to the module's ``run`` (a smaller benchmark, for CI).
    stream : text stream, optional
        Where the table goes (default: the current ``sys.stdout``).
    echo : bool
        ``False`` prints nothing.

    Returns
    -------
    Path
        The JSON written: the module's result with ``"name"``, ``"quick"`` and
        ``"machine"`` (the module's own machine entries kept, ours added).

    Raises
    ------
    ValueError
        For an unknown benchmark or one whose module is not written yet (naming the
        available ones).
    """
    module = _load(name)
    path = Path(out) if out is not None else Path(f"bench-{name}.json")
    if path.is_dir():
        raise ValueError(f"out {str(path)!r} is a folder; give a file name")
    result = _check_result(name, module.run(quick=quick))
    result = {
        **result,
        "name": result.get("name") or name,
        "quick": bool(quick),
        "machine": {**machine_info(), **(result.get("machine") or {})},
        "notes": list(result.get("notes", [])),
    }
    if path.parent != Path():
        path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(result, indent=2, default=str) + "\n", encoding="utf-8")
    if echo:
        stream = stream if stream is not None else sys.stdout
        print(f"{result['name']} ({'quick' if quick else 'full'})", file=stream)
        print(format_table(result["rows"]), file=stream)
        for note in result["notes"]:
            print(textwrap.fill(f"note: {note}", width=TABLE_WIDTH,
                                subsequent_indent="      "), file=stream)
    return path


__all__ = [
    "BENCHMARKS",
    "Timing",
    "available_benchmarks",
    "format_table",
    "machine_info",
    "run_benchmark",
    "timeit",
]
