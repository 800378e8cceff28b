"""Input checks shared by envs and agents: clear errors naming the problem (STYLE.md 13)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, TypeVar

import numpy as np

from lazyrl.types import FloatArray

_T = TypeVar("_T")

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


def _to_float(value: Any, message: str) -> float:
    """``float(value)``, or ``ValueError(message)`` when ``value`` is not a number."""
    try:
        return float(value)
    except (TypeError, ValueError) as exc:
        raise ValueError(message) from exc


def positive_float(value: Any, name: str, *, allow_zero: bool = False) -> float:
    """Return ``value`` as a finite float ``> 0`` (``≥ 0`` with ``allow_zero``), or raise.

    The constructor arguments of the domains and controllers go through this (STYLE.md 13).

    Raises
    ------
    ValueError
        Naming ``name`` and the bad value, if ``value`` is not a number, is NaN or
        infinite, or is out of range.
    """
    kind = "non-negative" if allow_zero else "positive"
    message = f"{name} must be a finite {kind} number, got {value!r}"
    number = _to_float(value, message)
    if not np.isfinite(number) or number < 0.0 or (number == 0.0 and not allow_zero):
        raise ValueError(message)
    return number


def negative_float(value: Any, name: str) -> float:
    """Return ``value`` as a finite float ``< 0`` (a deceleration, say), or raise.

    Raises
    ------
    ValueError
        Naming ``name`` and the bad value, if ``value`` is not a finite negative number.
    """
    message = f"{name} must be a finite negative number, got {value!r}"
    number = _to_float(value, message)
    if not (np.isfinite(number) and number < 0.0):
        raise ValueError(message)
    return number


def positive_range(value: Any, name: str) -> tuple[float, float]:
    """Return ``value`` as a range ``(low, high)`` of finite floats with ``0 < low ≤ high``.

    Used for the uniform ranges the domains draw from (segment lengths, speeds, times).

    Raises
    ------
    ValueError
        Naming ``name`` and the bad value, if ``value`` is not two numbers in that order.
    """
    message = f"{name} must be a range (low, high) with 0 < low <= high, got {value!r}"
    try:
        low, high = (float(v) for v in value)
    except (TypeError, ValueError) as exc:
        raise ValueError(message) from exc
    if not (np.isfinite(low) and np.isfinite(high) and 0.0 < low <= high):
        raise ValueError(message)
    return low, high


def discount_factor(value: Any, name: str = "gamma") -> float:
    """Return ``value`` as a discount in ``(0, 1]``, or raise naming ``name``.

    Raises
    ------
    ValueError
        If ``value`` is not a number in ``(0, 1]`` (NaN included).
    """
    number = _to_float(value, f"{name} must lie in (0, 1], got {value!r}")
    if not (0.0 < number <= 1.0):
        raise ValueError(f"{name} must lie in (0, 1], got {number!r}")
    return number


def one_of(value: _T, name: str, choices: Sequence[object]) -> _T:
    """Return ``value`` if it is one of ``choices``, else raise naming ``name`` and them.

    Raises
    ------
    ValueError
        If ``value`` is not among ``choices``.
    """
    if value not in choices:
        listed = ", ".join(repr(c) for c in choices)
        raise ValueError(f"{name} must be one of {listed}, got {value!r}")
    return value
