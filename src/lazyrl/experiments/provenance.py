"""Where a run's numbers were computed: the platform each cell ran on.

Each cell seeds itself, so on one machine with one set of libraries a cell's trials are
bit-for-bit repeatable (``lazyrl resume`` relies on it). Across machines they need not be:
NumPy's OpenBLAS picks its kernels at run time from the CPU (``DYNAMIC_ARCH``) and library
releases change summation orders, and a learning run amplifies a last-bit difference into a
different trajectory after a few trials. Measured: ``LaneFollowing-v0``/``kr-q`` seed 0, the
same lazyrl code run in two sessions (each a fresh machine and virtual environment), agreed for
12 trials and then diverged (48 vs 46 departures in 50 trials). So every cell file records
its platform, and a run's summary lists the platforms its cells came from: a run resumed on
another machine says so.
"""

from __future__ import annotations

import functools
import platform as _platform
import sys
from collections.abc import Iterable, Mapping
from typing import Any

LIBRARIES = ("numpy", "scipy", "gymnasium")
"""The libraries whose versions decide a cell's floating-point results."""


def _cpu_model() -> str:
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as fh:
            for line in fh:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return _platform.processor() or "unknown"


def _blas() -> str:
    import numpy as np

    try:
        info = np.show_config(mode="dicts")["Build Dependencies"]["blas"]
    except Exception:  # older NumPy has no dict mode; its version is recorded beside this
        return "unknown"
    return str(info.get("openblas configuration") or f"{info.get('name')} {info.get('version')}")


def platform_info() -> dict[str, str]:
    """This process's platform: Python, lazyrl and :data:`LIBRARIES` versions, machine
    architecture, CPU model and NumPy's BLAS build (a flat dict of strings, JSON-ready; a
    fresh copy on each call, read once per process)."""
    return dict(_platform_once())


@functools.lru_cache(maxsize=1)
def _platform_once() -> dict[str, str]:
    from importlib.metadata import PackageNotFoundError, version

    from lazyrl._version import __version__

    info = {
        "python": _platform.python_version(),
        "lazyrl": __version__,
        "machine": _platform.machine(),
        "cpu": _cpu_model(),
        "os": sys.platform,
    }
    for lib in LIBRARIES:
        try:
            info[lib] = version(lib)
        except PackageNotFoundError:
            info[lib] = "not installed"
    info["blas"] = _blas()
    return info


def platforms_of(cells: Iterable[tuple[str, Mapping[str, Any] | None]]) -> list[dict[str, Any]]:
    """Group cells by platform, for a run's ``summary.json``.

    Parameters
    ----------
    cells : (cell name, its platform or None for a cell file written before platforms
        were recorded) pairs.

    Returns
    -------
    list of dict
        One entry per distinct platform, in order of first appearance:
        ``{"platform": dict or None, "cells": n, "examples": first three cell names}``.
    """
    groups: dict[str, dict[str, Any]] = {}
    for name, plat in cells:
        key = repr(sorted(plat.items())) if plat is not None else "None"
        g = groups.setdefault(
            key, {"platform": dict(plat) if plat is not None else None, "cells": 0,
                  "examples": []}
        )
        g["cells"] += 1
        if len(g["examples"]) < 3:
            g["examples"].append(name)
    return list(groups.values())


def hosts_of(hosts: Iterable[str | None]) -> dict[str, int]:
    """How many cells each machine ran, for a run's ``summary.json`` (``"unrecorded"``
    for cell files written before hosts were recorded)."""
    out: dict[str, int] = {}
    for h in hosts:
        key = h if h else "unrecorded"
        out[key] = out.get(key, 0) + 1
    return out


__all__ = ["LIBRARIES", "hosts_of", "platform_info", "platforms_of"]
