"""Agent checkpoints that cannot run code: JSON and ``.npy`` arrays, checked by SHA-256.

:func:`save_agent` writes an agent's whole state — memory, model, planner, exploration,
random streams, history — so that learning continued from the file equals learning that
never stopped; :func:`load_agent` reads it back, picking the class by the agent's registered
name. Nothing in the file is ever unpickled, imported or called by name: the format
(:mod:`lazyrl.checkpoint.archive`, :mod:`lazyrl.checkpoint.state`,
:mod:`lazyrl.checkpoint.tables`; ``docs/checkpoints.md``)
holds data only, and every class and function it may name comes from a fixed table in
code. Checkpoints from lazyrl 0.1 were pickles; they are refused, never read (reading a
pickle can run code hidden in it).
"""

from __future__ import annotations

import datetime as _dt
import json
import os
import platform
from pathlib import Path
from typing import Any

import numpy as np

from lazyrl.checkpoint.archive import read_archive, write_archive
from lazyrl.checkpoint.state import arrays_equal, decode, encode
from lazyrl.checkpoint.tables import class_name, class_table, register_checkpoint_class

__all__ = [
    "FORMAT",
    "FORMAT_VERSION",
    "agent_name",
    "checkpoint_info",
    "load_agent",
    "register_checkpoint_class",
    "same_state",
    "save_agent",
]

FORMAT = "lazyrl-checkpoint"
"""The ``format`` field of every checkpoint's metadata."""
FORMAT_VERSION = 2
"""The version this lazyrl writes and reads (1 was the pickle of lazyrl 0.1)."""

def agent_name(agent: Any) -> str:
    """The registered name (:func:`lazyrl.list_agents`) a checkpoint of ``agent`` records:
    its ``checkpoint_name`` (:attr:`lazyrl.agents.BaseAgent.checkpoint_name`).

    Raises
    ------
    TypeError
        For an object that is not a lazyrl agent, or one whose name cannot be told.
    """
    name = getattr(agent, "checkpoint_name", None)
    if not isinstance(name, str):
        raise TypeError(f"cannot save a {type(agent).__qualname__}: it is not a lazyrl agent "
                        "(no checkpoint_name)")
    return name


def _document(agent: Any) -> tuple[dict[str, Any], list[np.ndarray]]:
    from lazyrl._version import __version__

    tree, arrays = encode(agent)
    return {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "lazyrl_version": __version__,
        "numpy_version": np.__version__,
        "python_version": platform.python_version(),
        "saved_at": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "agent": agent_name(agent),
        "class": class_name(type(agent)),
        "seed": agent.seed if isinstance(agent.seed, int) else None,
        "config": _readable_config(getattr(agent, "make_params_", None)),
        "env": getattr(agent, "make_env_", None),  # the env id it was made for, if known
        "n_trials": len(getattr(agent, "history_", [])),
        "state": tree,
    }, arrays


def _readable_config(params: Any) -> Any:
    """``make_agent``'s keyword arguments as plain JSON for a reader of the file, or, when
    they hold more than JSON (a structure, an array), as a state tree without arrays; the
    agent's state holds them in full either way."""
    if params is None:
        return None
    try:
        return json.loads(json.dumps(params, allow_nan=False))
    except (TypeError, ValueError):
        tree, arrays = encode(params, "make_params_")
        return None if arrays else tree


def save_agent(agent: Any, path: str | os.PathLike[str]) -> Path:
    """Write ``agent`` to ``path`` atomically (an existing file is replaced only once the new
    one is complete and on disk).

    Raises
    ------
    TypeError
        Naming the attribute that cannot be saved (e.g. a DPN feature given as a Python
        callable), before anything is written.
    """
    document, arrays = _document(agent)
    return write_archive(path, document, arrays)


def checkpoint_info(path: str | os.PathLike[str]) -> dict[str, Any]:
    """The metadata of a checkpoint (everything but the state), after verifying the file."""
    document, _ = read_archive(path)
    _check_header(Path(path), document)
    return {k: v for k, v in document.items() if k != "state"}


def _check_header(path: Path, document: dict[str, Any]) -> None:
    if document.get("format") != FORMAT:
        raise ValueError(f"{path} is not a lazyrl checkpoint")
    version = document.get("format_version")
    if version != FORMAT_VERSION:
        raise ValueError(f"{path} has checkpoint format {version!r}; this lazyrl reads "
                         f"format {FORMAT_VERSION}" + (" (upgrade lazyrl)" if isinstance(
                             version, int) and version > FORMAT_VERSION else ""))


def load_agent(path: str | os.PathLike[str]) -> Any:
    """Read an agent saved by :func:`save_agent` (or ``agent.save``).

    The file's SHA-256 is checked first; then the agent's registered name picks the class
    (:func:`lazyrl.agents.agent_spec`), and the state must rebuild an agent of that name
    and class, whose memory and model pass their consistency checks.

    Raises
    ------
    FileNotFoundError
        If there is no such file.
    ValueError
        Naming the file and the problem: not a checkpoint, a pickle from lazyrl 0.1 (never
        read), damaged or edited bytes, another format version,
        an unknown agent name, or a state that does not make a consistent agent.
    """
    from lazyrl.agents.registry import agent_spec
    from lazyrl.checkpoint.verify import check_agent

    path = Path(path)
    document, arrays = read_archive(path)
    _check_header(path, document)
    name, cls_name = document.get("agent"), document.get("class")
    try:
        agent_spec(name if isinstance(name, str) else repr(name))
    except ValueError as exc:
        raise ValueError(f"{path}: {exc}") from None
    cls = class_table().get(cls_name) if isinstance(cls_name, str) else None
    if cls is None or not hasattr(cls, "checkpoint_name"):
        raise ValueError(f"{path}: {cls_name!r} is not an agent class lazyrl loads")
    try:
        agent = decode(document["state"], arrays)
        if type(agent) is not cls:
            raise ValueError(f"its state holds a {type(agent).__qualname__}, not {cls_name}")
        if agent_name(agent) != name:
            raise ValueError(f"its state is a {agent_name(agent)!r} agent, not {name!r}")
        check_agent(agent)
    except (ValueError, TypeError, KeyError) as exc:
        raise ValueError(f"{path}: the checkpoint's state is invalid: {exc}") from exc
    return agent


def same_state(a: Any, b: Any) -> bool:
    """Whether two agents (or any encodable objects) have identical saved states: the same
    tree and bit-identical arrays. Used to test round trips and refused inputs."""
    tree_a, arrays_a = encode(a)
    tree_b, arrays_b = encode(b)
    return bool(tree_a == tree_b and arrays_equal(arrays_a, arrays_b))
