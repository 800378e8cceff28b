"""The library's input checks: one module, one message form, no coercion.

Every check returns the value as a plain Python (or float64 NumPy) value, or raises naming
the parameter, the bad value and what is accepted::

    k must be an integer >= 1, got 2.7 (float)

``TypeError`` when the value is of the wrong kind (a string, a list, a bool for a number, a
float for an integer), ``ValueError`` when it is of the right kind but out of range (NaN and
infinities included). Nothing is coerced: ``"0.5"`` is not a number and ``2.7`` is not an
integer. NumPy integers, floats and bools are accepted wherever Python ones are; ``bool``
is not a number here (``True`` for ``k`` is a mistake, not 1).

The agents, memories, models, planners and environments all check their inputs here, so a
setting means the same thing (and is refused with the same words) wherever it is given.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any, Literal, TypeVar, overload

import numpy as np

from lazyrl.types import FloatArray

_T = TypeVar("_T")

ACTION_TOLERANCE = 1e-6
"""Actions within this distance outside their box count as on it: a float32 action space's
bound (``float32(0.03) > 0.03``) lies just outside the float64 box it stands for."""

_REPR_LIMIT = 120


def describe(value: Any) -> str:
    """``value`` as the checks quote it: its repr (shortened) and its type's name."""
    text = repr(value)
    if len(text) > _REPR_LIMIT:
        text = text[: _REPR_LIMIT - 3] + "..."
    return f"{text} ({type(value).__name__})"


def _error(kind: type[Exception], name: str, accepts: str, value: Any) -> Exception:
    return kind(f"{name} must be {accepts}, got {describe(value)}")


def is_integer(value: Any) -> bool:
    """Whether ``value`` is a Python or NumPy integer (``bool`` is not one)."""
    return isinstance(value, (int, np.integer)) and not isinstance(value, bool)


def is_real(value: Any) -> bool:
    """Whether ``value`` is a Python or NumPy integer or float (``bool`` is not one)."""
    return isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(
        value, bool)


def _number(x: float) -> str:
    """A bound as a message shows it: ``0`` and ``1`` rather than ``0.0`` and ``1.0``."""
    return repr(int(x)) if float(x).is_integer() and abs(x) < 1e15 else repr(float(x))


def _bounds_text(low: float | None, high: float | None, low_open: bool, high_open: bool) -> str:
    if low is None:
        return "" if high is None else f" {'<' if high_open else '<='} {_number(high)}"
    if high is None:
        return f" {'>' if low_open else '>='} {_number(low)}"
    lo, hi = _number(low), _number(high)
    return f" in {'(' if low_open else '['}{lo}, {hi}{')' if high_open else ']'}"


def _outside(x: float, low: float | None, high: float | None, low_open: bool,
             high_open: bool) -> bool:
    too_low = low is not None and (x <= low if low_open else x < low)
    too_high = high is not None and (x >= high if high_open else x > high)
    return too_low or too_high


def _admit(value: Any, name: str, accepts: str, allow_none: bool,
           is_kind: Callable[[Any], bool]) -> str | None:
    """What ``name`` accepts, or ``None`` when ``value`` is an allowed ``None``; a
    ``TypeError`` when ``value`` is not of the kind ``is_kind`` tests."""
    if allow_none:
        if value is None:
            return None
        accepts = "None or " + accepts
    if not is_kind(value):
        raise _error(TypeError, name, accepts, value)
    return accepts


@overload
def check_int(value: Any, name: str, *, low: int | None = ..., high: int | None = ...,
              allow_none: Literal[False] = ...) -> int: ...
@overload
def check_int(value: Any, name: str, *, low: int | None = ..., high: int | None = ...,
              allow_none: Literal[True]) -> int | None: ...
def check_int(value: Any, name: str, *, low: int | None = None, high: int | None = None,
              allow_none: bool = False) -> int | None:
    """Return ``value`` as an ``int`` in ``[low, high]`` (``None`` too with ``allow_none``).

    Raises
    ------
    TypeError
        If ``value`` is not a Python or NumPy integer (a float such as ``2.0`` or ``2.7``,
        a bool or a string is refused).
    ValueError
        If it lies outside ``[low, high]``.

    Examples
    --------
    >>> check_int(2.7, "k", low=1)
    Traceback (most recent call last):
        ...
    TypeError: k must be an integer >= 1, got 2.7 (float)
    """
    accepts = _admit(value, name, "an integer" + _bounds_text(low, high, False, False),
                     allow_none, is_integer)
    if accepts is None:
        return None
    if _outside(int(value), low, high, False, False):
        raise _error(ValueError, name, accepts, value)
    return int(value)


@overload
def check_real(value: Any, name: str, *, low: float | None = ..., high: float | None = ...,
               low_open: bool = ..., high_open: bool = ...,
               allow_none: Literal[False] = ...) -> float: ...
@overload
def check_real(value: Any, name: str, *, low: float | None = ..., high: float | None = ...,
               low_open: bool = ..., high_open: bool = ...,
               allow_none: Literal[True]) -> float | None: ...
def check_real(value: Any, name: str, *, low: float | None = None, high: float | None = None,
               low_open: bool = False, high_open: bool = False,
               allow_none: bool = False) -> float | None:
    """Return ``value`` as a finite ``float`` in the given range, or raise naming ``name``.

    The range is ``[low, high]``, either end open with ``low_open``/``high_open`` and
    missing when ``None``; ``None`` itself is accepted with ``allow_none``.

    Raises
    ------
    TypeError
        If ``value`` is not a Python or NumPy number (a string, a list or a bool).
    ValueError
        If it is NaN, infinite or outside the range.
    """
    accepts = _admit(value, name,
                     "a finite real number" + _bounds_text(low, high, low_open, high_open),
                     allow_none, is_real)
    if accepts is None:
        return None
    try:
        out = float(value)
    except OverflowError:  # an int beyond float64's range
        raise _error(ValueError, name, accepts, value) from None
    if not math.isfinite(out) or _outside(out, low, high, low_open, high_open):
        raise _error(ValueError, name, accepts, value)
    return out


@overload
def check_positive(value: Any, name: str, *, allow_zero: bool = ...,
                   allow_none: Literal[False] = ...) -> float: ...
@overload
def check_positive(value: Any, name: str, *, allow_zero: bool = ...,
                   allow_none: Literal[True]) -> float | None: ...
def check_positive(value: Any, name: str, *, allow_zero: bool = False,
                   allow_none: bool = False) -> float | None:
    """Return ``value`` as a finite float ``> 0`` (``>= 0`` with ``allow_zero``); see
    :func:`check_real` for what is refused."""
    if allow_none:
        return check_real(value, name, low=0.0, low_open=not allow_zero, allow_none=True)
    return check_real(value, name, low=0.0, low_open=not allow_zero)


def check_bool(value: Any, name: str) -> bool:
    """Return ``value`` if it is a ``bool`` (or ``numpy.bool_``), as a ``bool``.

    ``1``, ``"yes"`` and ``None`` are refused: a flag given as anything else is more likely
    a misplaced argument than a deliberate truth value.

    Raises
    ------
    TypeError
        If ``value`` is not a bool.
    """
    if not isinstance(value, (bool, np.bool_)):
        raise _error(TypeError, name, "a bool (True or False)", value)
    return bool(value)


def _same(value: Any, choice: object) -> bool:
    """Whether ``value`` is ``choice``: equal and of the same kind (1 is not True, an array
    is nothing), without the broadcasting or errors of ``value == choice``."""
    if isinstance(choice, str):
        return isinstance(value, str) and value == choice
    if value is choice:
        return True
    try:
        return type(value) is type(choice) and bool(value == choice)
    except (TypeError, ValueError):
        return False


def check_choice(value: _T, name: str, choices: Sequence[object]) -> _T:
    """Return ``value`` if it is one of ``choices``, else raise naming ``name`` and them.

    Raises
    ------
    ValueError
        If ``value`` is not among ``choices``.
    """
    if not any(_same(value, c) for c in choices):
        listed = ", ".join(repr(c) for c in choices)
        raise _error(ValueError, name, f"one of {listed}", value)
    return value


def check_seed(value: Any, name: str = "seed") -> int | None:
    """Return a seed as ``None`` or an ``int >= 0`` (what ``numpy.random.SeedSequence``
    takes), or raise naming ``name``.

    Raises
    ------
    TypeError
        If ``value`` is neither ``None`` nor an integer (a bool, float or string).
    ValueError
        If it is negative.
    """
    return check_int(value, name, low=0, allow_none=True)


def check_range(value: Any, name: str) -> tuple[float, float]:
    """Return ``value`` as a range ``(low, high)`` of finite floats with ``0 < low <= high``.

    Used for the uniform ranges the domains draw from (segment lengths, speeds, times).

    Raises
    ------
    TypeError
        If ``value`` is not a pair of numbers.
    ValueError
        If they are not finite and in that order.
    """
    accepts = "a range (low, high) of numbers with 0 < low <= high"
    try:
        items = () if isinstance(value, (str, bytes)) else tuple(value)
    except TypeError:
        items = ()
    if len(items) != 2 or not all(is_real(v) for v in items):
        raise _error(TypeError, name, accepts, value)
    low, high = float(items[0]), float(items[1])
    if not (math.isfinite(low) and math.isfinite(high) and 0.0 < low <= high):
        raise _error(ValueError, name, accepts, value)
    return low, high


def check_discount(value: Any, name: str = "gamma") -> float:
    """Return ``value`` as a discount factor in ``(0, 1]``; see :func:`check_real`."""
    return check_real(value, name, low=0.0, high=1.0, low_open=True)


# -- arrays ----------------------------------------------------------------------------


def as_finite_vector(
    value: Any, size: int, name: str, *, allow_scalar: bool = False
) -> FloatArray:
    """Return ``value`` as a new float64 vector of shape ``(size,)``, or raise naming ``name``.

    The value must already have that shape — nothing is reshaped, so a ``(1, 2)`` or
    ``(2, 1)`` array is refused rather than read as one vector — and hold real numbers:
    integers or floats of any width, not bools, complex numbers, strings or objects.
    ``allow_scalar`` also accepts a single number when ``size`` is 1 (what a Gymnasium
    user passes as a one-dimensional action).

    Raises
    ------
    TypeError
        If the values are not real numbers.
    ValueError
        If the shape is not ``(size,)`` or any value is NaN or infinite.
    """
    try:
        arr = np.asarray(value)
    except (TypeError, ValueError):  # ragged nested sequences
        raise _error(ValueError, name, f"an array of shape ({size},)", value) from None
    if arr.dtype.kind not in "iuf":
        raise TypeError(f"{name} must hold real numbers (integers or floats), got "
                        f"{describe(value)} of dtype {arr.dtype}")
    if arr.shape != (size,) and not (allow_scalar and size == 1 and arr.shape == ()):
        scalar = " or a single number" if allow_scalar and size == 1 else ""
        raise ValueError(f"{name} must have shape ({size},){scalar}, got shape {arr.shape}: "
                         f"{describe(value)}")
    out = arr.astype(np.float64).reshape(size)
    if not np.all(np.isfinite(out)):
        raise ValueError(f"{name} must be finite, got {out.tolist()}")
    return out


def clip_action(action: Any, low: FloatArray, high: FloatArray, name: str = "action") -> FloatArray:
    """Validate an action given to an env and clip it into ``[low, high]``.

    What Gymnasium users pass is accepted: shape ``(act_dim,)``, or a single number when
    the action space is one-dimensional. NaN or infinite actions, other shapes and
    non-numbers raise; finite values outside the box are clipped, as Gymnasium's
    continuous environments do.
    """
    arr = as_finite_vector(action, int(np.size(low)), name, allow_scalar=True)
    return np.clip(arr, low, high)


def check_in_box(
    action: Any, low: FloatArray, high: FloatArray, name: str = "action"
) -> FloatArray:
    """Validate a library-side action: shape ``(act_dim,)``, inside the box up to
    ``ACTION_TOLERANCE``.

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


_C = TypeVar("_C")


def check_config(cls: type[_C], value: Any, name: str, **overrides: Any) -> _C:
    """Return a settings dataclass: ``value`` (an instance of ``cls``, a mapping of its
    fields, or ``None`` for its defaults) with ``overrides`` applied.

    The dataclass checks every field when it is made; this checks the names.

    Raises
    ------
    TypeError
        If ``value`` is neither ``None``, a ``cls`` nor a mapping.
    ValueError
        Naming the unknown field(s) and listing the known ones.
    """
    import dataclasses

    known = [f.name for f in dataclasses.fields(cls)]  # type: ignore[arg-type]
    if value is None:
        given: dict[str, Any] = {}
    elif isinstance(value, cls):
        given = {k: getattr(value, k) for k in known}
    elif isinstance(value, dict) or hasattr(value, "keys"):
        given = dict(value)
    else:
        raise TypeError(f"{name} must be a {cls.__name__}, a mapping of its fields or None, "
                        f"got {describe(value)}")
    given.update(overrides)
    unknown = sorted(set(given) - set(known))
    if unknown:
        raise ValueError(f"{name} has no setting(s) {unknown}; it takes: {', '.join(known)}")
    if isinstance(value, cls) and not overrides:
        return value
    return cls(**given)
