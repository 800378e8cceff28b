"""JSON of the run files: plain values, atomic writes, canonical hashes, readable diffs.

Every JSON file of a run folder goes through here: :func:`write_json` writes it
atomically with NaN and inf as ``null``; :func:`read_json` reads it back and names the
file and the place where it breaks; :func:`sha256_of` hashes the canonical JSON of a
config, which is how a resume tells that a config or a cell is still the one it ran with;
:func:`config_changes` says what differs when it is not.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from lazyrl._files import atomic_write_text


def _clean(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, np.generic):
        return _clean(value.item())
    if isinstance(value, np.ndarray):
        return [_clean(v) for v in value.tolist()]
    if isinstance(value, Mapping):
        return {str(k): _clean(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_clean(v) for v in value]
    if isinstance(value, Path):
        return str(value)
    return value


def json_ready(data: Any) -> Any:
    """``data`` as plain JSON values: tuples and arrays as lists, NumPy scalars as Python
    numbers, NaN and inf as None, keys as strings."""
    return _clean(data)


def write_json(path: Path, data: Any) -> Path:
    """Write ``data`` as indented JSON (NaN and inf become ``null``), atomically."""
    atomic_write_text(path, json.dumps(_clean(data), indent=2, allow_nan=False) + "\n")
    return path


def canonical_json(data: Any) -> str:
    """``data`` as canonical JSON: sorted keys, no spaces, tuples as lists, NaN as null.

    Two values that read back from JSON as equal give the same text, so its hash
    (:func:`sha256_of`) identifies a config whichever file or process it came from.
    """
    return json.dumps(_clean(data), sort_keys=True, separators=(",", ":"), allow_nan=False,
                      ensure_ascii=True)


def sha256_of(data: Any) -> str:
    """The SHA-256 (hex) of :func:`canonical_json` of ``data``."""
    return hashlib.sha256(canonical_json(data).encode("ascii")).hexdigest()


def config_changes(old: Any, new: Any, limit: int = 8) -> list[str]:
    """The differences between two JSON values, as ``"path (old → new)"`` strings.

    Paths are dotted keys; list items are named by their ``"label"`` (or ``"id"``) when
    every item has a distinct one — ``agents[kr-q].params.k`` — else by their index. At
    most ``limit`` entries, then one ``"... and N more"``.
    """
    out: list[str] = []

    def short(v: Any) -> str:
        text = "absent" if v is _ABSENT else json.dumps(_clean(v), ensure_ascii=False)
        return text if len(text) <= 40 else text[:37] + "..."

    def same(a: Any, b: Any) -> bool:
        if a is _ABSENT or b is _ABSENT:
            return a is b
        return canonical_json(a) == canonical_json(b)

    def walk(a: Any, b: Any, path: str) -> None:
        if same(a, b):
            return
        if isinstance(a, Mapping) and isinstance(b, Mapping):
            for k in dict.fromkeys([*a, *b]):
                walk(a.get(k, _ABSENT), b.get(k, _ABSENT), f"{path}.{k}" if path else str(k))
            return
        if isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)):
            la, lb = _item_labels(a), _item_labels(b)
            if la is not None and lb is not None:
                da, db = dict(zip(la, a, strict=True)), dict(zip(lb, b, strict=True))
                for k in dict.fromkeys([*la, *lb]):
                    walk(da.get(k, _ABSENT), db.get(k, _ABSENT), f"{path}[{k}]")
                return
            if len(a) == len(b):
                for i, (x, y) in enumerate(zip(a, b, strict=True)):
                    walk(x, y, f"{path}[{i}]")
                return
        out.append(f"{path or 'the whole value'} ({short(a)} → {short(b)})")

    walk(old, new, "")
    if len(out) > limit:
        out = [*out[:limit], f"... and {len(out) - limit} more"]
    return out


_ABSENT: Any = type("_Absent", (), {"__repr__": lambda self: "absent"})()


def _item_labels(items: Sequence[Any]) -> list[str] | None:
    """The ``label`` (else ``id``) of every item, when each has a distinct one."""
    labels = []
    for item in items:
        label = None
        if isinstance(item, Mapping):
            label = next((item[k] for k in ("label", "id") if isinstance(item.get(k), str)), None)
        if label is None:
            return None
        labels.append(label)
    return labels if len(set(labels)) == len(labels) else None


def read_text(path: str | os.PathLike[str], what: str | None = None) -> str:
    """A run file's text; ``ValueError`` naming the file when it cannot be read as UTF-8."""
    p = Path(path)
    try:
        return p.read_text(encoding="utf-8")
    except UnicodeDecodeError as exc:
        raise ValueError(f"{p} is not UTF-8 text ({exc.reason} at byte {exc.start}); "
                         f"it is not a {what or p.name} lazyrl wrote") from None
    except OSError as exc:
        raise ValueError(f"{p} cannot be read ({exc.strerror or exc})") from None


def read_json(path: str | os.PathLike[str], what: str | None = None) -> Any:
    """A run file's JSON; ``ValueError`` naming the file and where the JSON breaks."""
    p = Path(path)
    try:
        return json.loads(read_text(p, what))
    except json.JSONDecodeError as exc:
        raise ValueError(f"{p} is not valid JSON ({exc.msg} at line {exc.lineno} column "
                         f"{exc.colno}); was its write cut short, or was it edited?") from None
