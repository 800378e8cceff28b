"""Atomic writes: the old file survives a failed write, orphans go, modes follow the umask."""

from __future__ import annotations

import os
import stat
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from lazyrl._files import atomic_write, atomic_write_text, default_file_mode


def test_a_failed_write_keeps_the_old_file_and_leaves_no_temporary(tmp_path: Path) -> None:
    target = atomic_write_text(tmp_path / "a.json", "old\n")

    def broken(fh):  # type: ignore[no-untyped-def]
        fh.write(b"half")
        raise RuntimeError("disk full")

    with pytest.raises(RuntimeError, match="disk full"):
        atomic_write(target, broken)
    assert target.read_text() == "old\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.json"]


def test_a_killed_write_leaves_the_old_file_and_the_next_write_removes_its_orphan(
    tmp_path: Path,
) -> None:
    target = atomic_write_text(tmp_path / "big.bin", "old\n")
    # a child process starts a write, then dies by SIGKILL half-way through it
    script = textwrap.dedent(f"""
        import os, signal
        from lazyrl._files import atomic_write
        def write(fh):
            fh.write(b"x" * 1_000_000)
            fh.flush()
            os.kill(os.getpid(), signal.SIGKILL)
        atomic_write({str(target)!r}, write)
    """)
    proc = subprocess.run([sys.executable, "-c", script], check=False)
    assert proc.returncode == -9
    assert target.read_text() == "old\n"
    orphans = [p for p in tmp_path.iterdir() if p.name != "big.bin"]
    assert len(orphans) == 1 and orphans[0].stat().st_size == 1_000_000
    atomic_write_text(target, "new\n")
    assert target.read_text() == "new\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["big.bin"]


def test_a_live_writers_temporary_is_not_removed(tmp_path: Path) -> None:
    from lazyrl._files import _host

    live = tmp_path / f".c.json.{_host()}.{os.getpid()}.abc.tmp"
    live.write_text("in flight")
    atomic_write_text(tmp_path / "c.json", "{}")
    assert live.exists()


def test_modes_follow_the_umask(tmp_path: Path) -> None:
    old = os.umask(0o022)
    try:
        assert default_file_mode() == 0o644
        path = atomic_write_text(tmp_path / "m.txt", "x")
        assert stat.S_IMODE(path.stat().st_mode) == 0o644
    finally:
        os.umask(old)
    old = os.umask(0o077)
    try:
        path = atomic_write_text(tmp_path / "m.txt", "y")
        assert stat.S_IMODE(path.stat().st_mode) == 0o600
    finally:
        os.umask(old)


def test_file_and_directory_are_fsynced_before_and_after_the_rename(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    calls: list[str] = []
    real_fsync, real_replace = os.fsync, os.replace

    def fsync(fd: int) -> None:
        calls.append("dir" if stat.S_ISDIR(os.fstat(fd).st_mode) else "file")
        real_fsync(fd)

    def replace(src: str, dst: str) -> None:
        calls.append("rename")
        real_replace(src, dst)

    monkeypatch.setattr(os, "fsync", fsync)
    monkeypatch.setattr(os, "replace", replace)
    atomic_write_text(tmp_path / "d.txt", "z")
    assert calls == ["file", "rename", "dir"]
