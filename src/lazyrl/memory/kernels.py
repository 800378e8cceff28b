"""Kernel weight functions of the instance memory: pure functions of distances.

Distances are in scaled (unit-box) units and ``tau`` is the kernel width in the same units
(docs/design.md §3.1–§3.2). Every kernel has a form taking the distance ``d`` and
a form taking the *squared* distance ``d2`` (the smoothers work with squared distances and
the Gaussian and Epanechnikov kernels need no square root).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from numpy.typing import ArrayLike

from lazyrl.types import FloatArray

KernelFn = Callable[[FloatArray, float], FloatArray]


def _check_tau(tau: float) -> float:
    t = float(tau)
    if not np.isfinite(t) or t <= 0:
        raise ValueError(f"tau must be a positive finite number, got {tau!r}")
    return t


def gaussian(d: ArrayLike, tau: float) -> FloatArray:
    """Gaussian kernel ``exp(−(d/τ)²)``.

    Notes
    -----
    The library's default (docs/domains.md §6.2, docs/design.md §3.2). Paper §2 calls
    ``exp(−d/τ)`` "the Gaussian"; that one is :func:`exponential`.
    """
    t = _check_tau(tau)
    x = np.asarray(d, dtype=np.float64) / t
    return np.exp(-(x * x))


def exponential(d: ArrayLike, tau: float) -> FloatArray:
    """The paper's kernel ``exp(−d/τ)`` (paper §2, printed as the "Gaussian" weighting)."""
    t = _check_tau(tau)
    return np.exp(-np.asarray(d, dtype=np.float64) / t)


def epanechnikov(d: ArrayLike, tau: float) -> FloatArray:
    """Epanechnikov kernel ``¾(1 − (d/τ)²)`` for ``d < τ``, else 0 (paper §2).

    The paper prints ``¾(1 − d²)`` without a width; the width τ scales the distance as for
    the other kernels (docs/design.md §3.2).
    """
    t = _check_tau(tau)
    x = np.asarray(d, dtype=np.float64) / t
    return np.where(x < 1.0, 0.75 * (1.0 - x * x), 0.0)


def gaussian_sq(d2: ArrayLike, tau: float) -> FloatArray:
    """:func:`gaussian` from squared distances ``d2``: ``exp(−d2/τ²)``."""
    t = _check_tau(tau)
    return np.exp(np.asarray(d2, dtype=np.float64) * (-1.0 / (t * t)))


def exponential_sq(d2: ArrayLike, tau: float) -> FloatArray:
    """:func:`exponential` from squared distances ``d2``: ``exp(−√d2/τ)``."""
    t = _check_tau(tau)
    return np.exp(np.sqrt(np.asarray(d2, dtype=np.float64)) * (-1.0 / t))


def epanechnikov_sq(d2: ArrayLike, tau: float) -> FloatArray:
    """:func:`epanechnikov` from squared distances ``d2``."""
    t = _check_tau(tau)
    x2 = np.asarray(d2, dtype=np.float64) * (1.0 / (t * t))
    return np.where(x2 < 1.0, 0.75 * (1.0 - x2), 0.0)


KERNELS: dict[str, KernelFn] = {
    "gaussian": gaussian,
    "exponential": exponential,
    "epanechnikov": epanechnikov,
}
"""Kernels of distances, by name."""

KERNELS_SQ: dict[str, KernelFn] = {
    "gaussian": gaussian_sq,
    "exponential": exponential_sq,
    "epanechnikov": epanechnikov_sq,
}
"""The same kernels as functions of squared distances, by name."""


def get_kernel(name: str, squared: bool = False) -> KernelFn:
    """Return the kernel called ``name`` (of squared distances when ``squared``).

    Raises
    ------
    ValueError
        For an unknown name, listing the known ones.
    """
    table = KERNELS_SQ if squared else KERNELS
    try:
        return table[name]
    except (KeyError, TypeError):
        raise ValueError(f"kernel must be one of {sorted(table)}, got {name!r}") from None
