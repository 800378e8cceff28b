"""The checkpoint file: a ZIP of one JSON document and ``.npy`` arrays, with a SHA-256.

Layout (``docs/checkpoints.md``), every member stored uncompressed, in this order:

``checkpoint.json``
    The metadata (format and library versions, agent name and class, its settings) and the
    agent's state tree (:mod:`lazyrl.checkpoint.state`), UTF-8 JSON.
``arrays/000000.npy`` …
    The arrays the tree refers to, in numpy's ``.npy`` format, read with
    ``allow_pickle=False`` (so the file is also an ``.npz`` that :func:`numpy.load` opens).
``checksum.sha256``
    ``sha256 <hex>``: the SHA-256 of the member names and the SHA-256 of each member's
    bytes, in order. It is checked before anything is parsed, so a file that changed by a
    single bit after it was written is refused, whatever the bit.

Reading refuses anything else: other or missing members, another order, compressed
members (no decompression bombs), a pickle (the format before this one).
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import zipfile
from collections.abc import Iterator
from pathlib import Path
from typing import IO, Any

import numpy as np

from lazyrl._files import atomic_write

__all__ = ["ARRAY_PREFIX", "CHECKSUM_MEMBER", "JSON_MEMBER", "read_archive", "write_archive"]

JSON_MEMBER = "checkpoint.json"
CHECKSUM_MEMBER = "checksum.sha256"
ARRAY_PREFIX = "arrays/"
_PICKLE_PROTOCOL_2_PLUS = b"\x80"
_ZIP_MAGIC = b"PK\x03\x04"


class _Tee:
    """A write-only file object that also hashes what passes through it."""

    def __init__(self, fh: IO[bytes]) -> None:
        self.fh = fh
        self.hash = hashlib.sha256()

    def write(self, data: bytes | memoryview) -> int:
        self.hash.update(data)
        return self.fh.write(data)


def _array_name(i: int) -> str:
    return f"{ARRAY_PREFIX}{i:06d}.npy"


def _overall(digests: list[tuple[str, bytes]]) -> str:
    h = hashlib.sha256()
    for name, digest in digests:
        h.update(name.encode("utf-8") + b"\n" + digest)
    return h.hexdigest()


def write_archive(path: str | os.PathLike[str], document: dict[str, Any],
                  arrays: list[np.ndarray]) -> Path:
    """Write ``document`` (JSON) and ``arrays`` atomically (:func:`lazyrl._files.atomic_write`)."""
    text = json.dumps(document, allow_nan=False, separators=(",", ":")).encode("utf-8")

    def write(fh: IO[bytes]) -> None:
        digests: list[tuple[str, bytes]] = []
        with zipfile.ZipFile(fh, "w", compression=zipfile.ZIP_STORED, allowZip64=True) as zf:
            zf.writestr(JSON_MEMBER, text)
            digests.append((JSON_MEMBER, hashlib.sha256(text).digest()))
            for i, arr in enumerate(arrays):
                name = _array_name(i)
                with zf.open(name, "w", force_zip64=True) as member:
                    tee = _Tee(member)
                    np.lib.format.write_array(tee, arr, allow_pickle=False)
                digests.append((name, tee.hash.digest()))
            zf.writestr(CHECKSUM_MEMBER, f"sha256 {_overall(digests)}\n")

    return atomic_write(path, write)


def _members(path: Path, zf: zipfile.ZipFile) -> Iterator[zipfile.ZipInfo]:
    infos = zf.infolist()
    names = [i.filename for i in infos]
    if len(names) < 2 or names[0] != JSON_MEMBER or names[-1] != CHECKSUM_MEMBER:
        raise ValueError(f"{path}: not a lazyrl checkpoint (members {names[:4]}...)")
    expected = [_array_name(i) for i in range(len(names) - 2)]
    if names[1:-1] != expected:
        raise ValueError(f"{path}: unexpected members in the checkpoint")
    for info in infos:
        if info.compress_type != zipfile.ZIP_STORED:
            raise ValueError(f"{path}: member {info.filename} is compressed; lazyrl writes "
                             "checkpoints uncompressed and reads no other")
        yield info


def read_archive(path: str | os.PathLike[str]) -> tuple[dict[str, Any], list[np.ndarray]]:
    """Read and verify a checkpoint file; return its JSON document and arrays.

    Raises
    ------
    FileNotFoundError
        If there is no file at ``path``.
    ValueError
        Naming the file, when it is not a lazyrl checkpoint, is a pickle from an older
        lazyrl (never read), is truncated, or fails its checksum.
    """
    path = Path(path)
    with path.open("rb") as fh:
        head = fh.read(4)
    if head[:1] == _PICKLE_PROTOCOL_2_PLUS:
        raise ValueError(
            f"{path} is a pickle checkpoint from lazyrl 0.1: reading a pickle can run any "
            "code hidden in it, so lazyrl never reads one and cannot convert it; the file is "
            "left as it is. Save the agent again from the code that made it, or learn anew")
    if head != _ZIP_MAGIC:
        raise ValueError(f"{path} is not a lazyrl checkpoint (it does not start like one)")
    try:
        raw: list[tuple[str, bytes]] = []
        with zipfile.ZipFile(path) as zf:
            for info in _members(path, zf):
                raw.append((info.filename, zf.read(info)))
    except ValueError:
        raise
    except Exception as exc:  # zipfile raises many kinds on damaged bytes
        raise ValueError(f"{path} is not a readable lazyrl checkpoint "
                         f"({type(exc).__name__}: {exc})") from exc
    digests = [(name, hashlib.sha256(data).digest()) for name, data in raw[:-1]]
    want = f"sha256 {_overall(digests)}\n".encode("ascii")
    if raw[-1][1] != want:
        raise ValueError(f"{path} fails its SHA-256 check: the file changed after it was "
                         "written (damaged or edited); it is not loaded")
    try:
        document = json.loads(raw[0][1].decode("utf-8"))
        arrays = [np.lib.format.read_array(io.BytesIO(data), allow_pickle=False)
                  for _, data in raw[1:-1]]
    except Exception as exc:  # only a file written with a valid checksum gets here
        raise ValueError(f"{path}: checkpoint contents are malformed ({exc})") from exc
    if not isinstance(document, dict):
        raise ValueError(f"{path}: checkpoint document is not a JSON object")
    return document, arrays
