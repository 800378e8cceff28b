"""The checks of an experiment config's fields, as they come from code or from JSON.

Each check takes a value and the words that name it, and returns the value in the form
the frozen config dataclasses hold (tuples, plain dicts), or raises ``ValueError`` (or
``TypeError`` for a value of the wrong kind) naming it: unknown keys, duplicate labels,
non-positive counts and unknown agent or env names are refused where they are read.
Counts use the library's one integer check (:func:`lazyrl._validation.check_int`).
"""

from __future__ import annotations

import dataclasses
import json
import math
import re
from collections.abc import Mapping, Sequence
from typing import Any, TypeVar

from lazyrl._validation import check_int

_LABEL = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._+@-]*$")

_T = TypeVar("_T")


def check_label(value: Any, what: str) -> str:
    """``value`` as a label: letters, digits and ``._+-@``, not starting with a sign
    (labels name files); else ``ValueError`` naming ``what``."""
    if not isinstance(value, str) or not _LABEL.match(value):
        raise ValueError(
            f"{what} must be a non-empty name of letters, digits and ._+-@ "
            f"(it names files), got {value!r}"
        )
    return value


def check_count(value: Any, what: str, *, allow_none: bool = False) -> None:
    """Refuse a count that is not an integer ≥ 1 (``None`` too, unless ``allow_none``)."""
    if not (allow_none and value is None):
        check_int(value, what, low=1)


def check_params(value: Any, what: str) -> dict[str, Any]:
    """``value`` as a dict of parameters with string keys; ``TypeError`` unless it is a
    mapping of JSON values (a config must survive its own ``config.json``)."""
    if not isinstance(value, Mapping):
        raise TypeError(f"{what} must be a mapping of names to values, got {value!r}")
    out = {str(k): v for k, v in value.items()}
    try:
        json.dumps(out)
    except (TypeError, ValueError) as exc:
        raise TypeError(f"{what} must hold JSON values only ({exc})") from exc
    return out


def check_states(value: Any, what: str) -> tuple[tuple[float, ...], ...] | None:
    """``value`` as a tuple of finite state vectors of one length (None stays None)."""
    if value is None:
        return None
    try:
        rows = tuple(tuple(float(x) for x in row) for row in value)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{what} must be a list of state vectors, got {value!r}") from exc
    if not rows:
        raise ValueError(f"{what} must hold at least one state, got an empty list")
    if len({len(r) for r in rows}) != 1 or len(rows[0]) == 0:
        raise ValueError(f"{what} must be state vectors of one non-zero length, got {value!r}")
    if not all(math.isfinite(x) for r in rows for x in r):
        raise ValueError(f"{what} must be finite, got {value!r}")
    return rows


def check_ints(value: Any, what: str) -> tuple[int, ...] | None:
    """``value`` as a non-empty tuple of distinct integers (None stays None)."""
    if value is None:
        return None
    if isinstance(value, (str, bytes)) or not isinstance(value, Sequence):
        raise ValueError(f"{what} must be a list of integers, got {value!r}")
    out = tuple(value)
    if not out or not all(isinstance(v, int) and not isinstance(v, bool) for v in out):
        raise ValueError(f"{what} must be a non-empty list of integers, got {value!r}")
    if len(set(out)) != len(out):
        raise ValueError(f"{what} must not repeat a value, got {list(out)}")
    return out


def check_unique(labels: Sequence[str], what: str) -> None:
    """Refuse repeated labels, naming them."""
    dupes = sorted({x for x in labels if list(labels).count(x) > 1})
    if dupes:
        raise ValueError(f"duplicate {what} label(s) {dupes}; each label must be unique")


def known_keys(cls: type[_T], data: Any, what: str) -> dict[str, Any]:
    """``data`` as a dict of ``cls``'s fields; ``ValueError`` naming unknown keys."""
    if not isinstance(data, Mapping):
        raise TypeError(f"{what} must be a mapping, got {data!r}")
    names = {f.name for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    unknown = sorted(set(data) - names)
    if unknown:
        raise ValueError(f"unknown key(s) {unknown} in {what}; known keys: {sorted(names)}")
    return dict(data)


def to_json(value: Any) -> Any:
    """A config dataclass as JSON values: fields as keys, tuples as lists."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {f.name: to_json(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, tuple):
        return [to_json(v) for v in value]
    if isinstance(value, dict):
        return {k: to_json(v) for k, v in value.items()}
    return value


def _known_agents() -> list[str]:
    from lazyrl.agents.registry import list_agents

    return list_agents()


def check_agent_name(name: Any, what: str) -> str:
    """``name`` when it is a registered agent; else ``ValueError`` listing them."""
    if not isinstance(name, str) or name not in _known_agents():
        raise ValueError(f"unknown agent {name!r} in {what}; known agents: {_known_agents()}")
    return name


def check_env_id(env_id: str) -> None:
    """Refuse an env id that Gymnasium does not know, listing lazyrl's."""
    import gymnasium as gym

    import lazyrl.envs  # noqa: F401  (registers the lazyrl ids)

    if env_id not in gym.registry:
        lazy = sorted(k for k in gym.registry if k.startswith("lazyrl/"))
        raise ValueError(f"unknown env id {env_id!r}; lazyrl's envs: {lazy}")
