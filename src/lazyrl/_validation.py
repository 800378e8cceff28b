"""Input checks shared by envs and agents: clear errors naming the problem (STYLE.md 13)."""

from __future__ import annotations

from typing import Any

import numpy as np

from lazyrl.types import FloatArray

ACTION_TOLERANCE = 1e-6
"""Actions within this distance outside their box count as on it (float32 rounding,
DOMAINS.md §8.16)."""


def as_finite_vector(value: Any, size: int, name: str) -> FloatArray:
    """Return ``value`` as a float64 vector of ``size`` entries, or raise naming ``name``.

    Raises
    ------
    ValueError
        If the shape does not hold ``size`` values or any value is NaN or infinite.
    """
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be numeric, got {value!r}") from exc
    if arr.size != size:
        raise ValueError(f"{name} must have {size} value(s), got shape {arr.shape}")
    arr = arr.reshape(size)
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite, got {arr.tolist()}")
    return arr


def clip_action(action: Any, low: FloatArray, high: FloatArray, name: str = "action") -> FloatArray:
    """Validate an action and clip it into ``[low, high]`` (DOMAINS.md §8.16).

    NaN or infinite actions and wrong shapes raise ``ValueError``; finite values
    outside the box are clipped, as Gymnasium's continuous environments do.
    """
    arr = as_finite_vector(action, int(np.size(low)), name)
    return np.clip(arr, low, high)


def check_in_box(
    action: Any, low: FloatArray, high: FloatArray, name: str = "action"
) -> FloatArray:
    """Validate a library-side action: inside the box up to ``ACTION_TOLERANCE``.

    Returns the action clipped exactly onto the box; raises ``ValueError`` naming the
    offending coordinates when it lies further outside.
    """
    arr = as_finite_vector(action, int(np.size(low)), name)
    bad = (arr < low - ACTION_TOLERANCE) | (arr > high + ACTION_TOLERANCE)
    if np.any(bad):
        raise ValueError(
            f"{name} {arr.tolist()} lies outside its box [{np.asarray(low).tolist()}, "
            f"{np.asarray(high).tolist()}] at index {np.flatnonzero(bad).tolist()}"
        )
    return np.clip(arr, low, high)
