"""No worker outlives a killed run: each loky worker watches the run's process.

After a ``SIGKILL`` of ``lazyrl run --jobs 2`` its two loky workers and two resource
trackers used to compute on for minutes (a worker waits out its task and then a 300 s idle
timeout; a tracker exits only when the last holder of its pipe does).
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest


def _stat(pid: int) -> tuple[str, int] | None:
    """(state, parent pid) of a live process, None when gone."""
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    fields = text.rsplit(")", 1)[1].split()
    return fields[0], int(fields[1])


def _descendants(pid: int) -> set[int]:
    parents: dict[int, list[int]] = {}
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit() and (st := _stat(int(entry.name))) is not None:
            parents.setdefault(st[1], []).append(int(entry.name))
    out, stack = set(), [pid]
    while stack:
        for child in parents.get(stack.pop(), []):
            out.add(child)
            stack.append(child)
    return out


def _alive(pid: int) -> bool:
    st = _stat(pid)
    return st is not None and st[0] not in ("Z", "X")


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="reads /proc (Linux)")
def test_sigkill_of_a_parallel_run_leaves_no_process_behind(tmp_path):
    proc = subprocess.Popen(
        [sys.executable, "-m", "lazyrl", "run", "references", "--seeds", "2", "--trials", "400",
         "--jobs", "2", "--quiet", "--out", "run"],
        cwd=tmp_path, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )
    family: set[int] = set()
    try:
        deadline = time.monotonic() + 90
        while time.monotonic() < deadline:
            family |= _descendants(proc.pid)
            workers = [p for p in family if b"LokyProcess" in _cmdline(p)]
            if len(workers) >= 2 and any(b"resource_tracker" in _cmdline(p) for p in family):
                break
            assert proc.poll() is None, "the run ended before its workers were seen"
            time.sleep(0.1)
        else:
            pytest.fail(f"no two workers appeared; children: {family}")
        time.sleep(1.0)  # the workers are inside their first cells now
        family |= _descendants(proc.pid)
        assert proc.poll() is None, "the run must still be going when it is killed"
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline and any(_alive(p) for p in family):
            time.sleep(0.2)
        left = {p: _cmdline(p)[:80] for p in family if _alive(p)}
        assert not left, f"processes outlived the killed run by 10 s: {left}"
    finally:
        for p in family:  # never leave strays, whatever happened
            if _alive(p):
                os.kill(p, signal.SIGKILL)
        if proc.poll() is None:
            proc.kill()


def _cmdline(pid: int) -> bytes:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ")
    except OSError:
        return b""


def test_the_worker_watchdog_exits_when_its_parent_is_gone(tmp_path):
    """The watchdog itself, in a process whose parent dies while it computes."""
    script = tmp_path / "child.py"
    script.write_text(
        "import os, sys, time\n"
        "from lazyrl.experiments.workers import _watch_parent\n"
        "pid = os.fork()\n"
        "if pid == 0:\n"  # the grandchild: a worker whose parent (the child) will die
        "    _watch_parent(os.getppid(), interval=0.05)\n"
        "    print(os.getpid(), flush=True)\n"
        "    time.sleep(60)\n"
        "    os._exit(0)\n"
        "time.sleep(0.5)\n"
        "os._exit(0)\n"
    )
    out = subprocess.run([sys.executable, str(script)], capture_output=True, text=True,
                         timeout=30, check=True)
    worker = int(out.stdout.split()[0])
    deadline = time.monotonic() + 5
    while time.monotonic() < deadline and _alive(worker):
        time.sleep(0.05)
    try:
        assert not _alive(worker)
    finally:
        if _alive(worker):
            os.kill(worker, signal.SIGKILL)
