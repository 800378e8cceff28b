"""Atomic, durable file writes: what lazyrl saves is either the old file or the new one.

Every file lazyrl writes for a user (checkpoints, ``config.json``, ``trials.csv``,
``summary.json``, cell files) goes through :func:`atomic_write`:

1. stale temporaries that an earlier, killed write of the same file left beside it are
   removed (a temporary is stale when the process that made it, on this host, is gone, or
   when it is older than :data:`STALE_AFTER_S` and came from another host);
2. the new bytes go to a temporary in the same directory, which is flushed and
   ``fsync``-ed;
3. the temporary is renamed over the target (``os.replace``: atomic on POSIX and Windows),
   and the directory is ``fsync``-ed so that the rename itself survives a power cut;
4. the file gets the mode a plain ``open(path, "w")`` would give it under the process's
   umask (``tempfile.mkstemp`` alone would leave it ``0600``).

A write that fails or is interrupted at any point leaves the previous file intact.
"""

from __future__ import annotations

import contextlib
import os
import socket
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import IO

__all__ = [
    "STALE_AFTER_S",
    "atomic_write",
    "atomic_write_text",
    "default_file_mode",
    "pid_alive",
    "remove_stale_temporaries",
]

STALE_AFTER_S = 24 * 3600.0
"""A temporary from another host is removed once it is this old (its writer's liveness cannot
be checked from here)."""

_TMP_SUFFIX = ".tmp"


def default_file_mode() -> int:
    """The mode ``open(path, "w")`` gives a new file: ``0o666`` less the process's umask."""
    mask = os.umask(0)
    os.umask(mask)
    return 0o666 & ~mask


def _host() -> str:
    # the host name goes into file names: keep it to safe characters
    return "".join(c if c.isalnum() or c in "-_" else "_" for c in socket.gethostname())[:64]


def _tmp_prefix(path: Path) -> str:
    return f".{path.name}."


def pid_alive(pid: int) -> bool:
    """Whether a process ``pid`` runs on this host (another user's counts as running)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # a live process of another user
        return True
    except OSError:
        return False
    return True


def remove_stale_temporaries(path: Path) -> list[Path]:
    """Remove the temporaries that killed writes of ``path`` left in its directory.

    Returns the paths removed. A temporary is named ``.<name>.<host>.<pid>.<random>.tmp``;
    it is stale when ``host`` is this host and ``pid`` is not running, or when it comes from
    another host (or has no parsable owner) and is older than :data:`STALE_AFTER_S`.
    """
    removed: list[Path] = []
    prefix, host, now = _tmp_prefix(path), _host(), time.time()
    try:
        entries = list(path.parent.iterdir())
    except OSError:
        return removed
    for entry in entries:
        name = entry.name
        if not (name.startswith(prefix) and name.endswith(_TMP_SUFFIX)):
            continue
        owner = name[len(prefix) : -len(_TMP_SUFFIX)].split(".")
        stale = False
        if len(owner) == 3 and owner[0] == host and owner[1].isdigit():
            stale = not pid_alive(int(owner[1]))
        else:
            with contextlib.suppress(OSError):
                stale = now - entry.stat().st_mtime > STALE_AFTER_S
        if stale:
            with contextlib.suppress(FileNotFoundError):
                entry.unlink()
                removed.append(entry)
    return removed


def _fsync_dir(directory: Path) -> None:
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:  # e.g. Windows, where directories cannot be opened
        return
    try:
        os.fsync(fd)
    except OSError:  # some file systems do not sync directories
        pass
    finally:
        os.close(fd)


def atomic_write(path: str | os.PathLike[str], write: Callable[[IO[bytes]], None]) -> Path:
    """Write a file atomically and durably through ``write(fh)`` (see the module docstring).

    Parameters
    ----------
    path : path-like
        The target; its directory is created if needed.
    write : callable
        Called with a binary file object open on the temporary; it writes the content.

    Returns
    -------
    pathlib.Path
        ``path``.
    """
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    remove_stale_temporaries(target)
    fd, tmp = tempfile.mkstemp(
        dir=target.parent,
        prefix=f"{_tmp_prefix(target)}{_host()}.{os.getpid()}.",
        suffix=_TMP_SUFFIX,
    )
    try:
        with os.fdopen(fd, "wb") as fh:
            write(fh)
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, default_file_mode())
        os.replace(tmp, target)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    _fsync_dir(target.parent)
    return target


def atomic_write_text(path: str | os.PathLike[str], text: str) -> Path:
    """:func:`atomic_write` of UTF-8 text (newlines written as given)."""
    data = text.encode("utf-8")

    def write(fh: IO[bytes]) -> None:
        fh.write(data)

    return atomic_write(path, write)
