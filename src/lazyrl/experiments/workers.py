"""Running tasks: in this process or in worker processes, one BLAS thread each.

:func:`dispatch` runs a list of tasks and hands each :class:`TaskResult` back as it
finishes (its order varies with ``jobs``; the run files do not). A task runs with one
BLAS thread, so that its numbers do not depend on how many run at once, and never raises:
its failure comes back as ``error`` and ``trace``, and a worker lost on the way (killed,
out of memory) fails the tasks that had not come back, keeping those that had.

Where the tasks run is chosen by the engine (:mod:`~lazyrl.experiments.backends`: loky,
dask or Ray); this module is the loky one (:func:`local_results`): in this process for
one job or one task, else in loky worker processes through joblib. Each worker watches the run's
process and ends itself within a second of its death (:func:`_watch_parent`), and loky's
resource trackers, which exit when the last holder of their pipe does, follow: a killed
run leaves no process behind.
"""

from __future__ import annotations

import contextlib
import os
import socket
import threading
import time
import traceback
from collections.abc import Callable, Generator, Iterator, Sequence
from typing import TYPE_CHECKING, Any

from lazyrl._files import pid_alive
from lazyrl.experiments.provenance import platform_info
from lazyrl.experiments.tasks import Task, TaskResult

if TYPE_CHECKING:
    from lazyrl.experiments.backends import Engine

_WATCHED_BY: int | None = None
"""The pid of the process whose watchdog thread runs (a forked child inherits this global
but not the thread, so it compares the pid, not a flag)."""
ORPHAN_EXIT_CODE = 70
"""A worker's exit status when it ends itself because the run's process is gone."""
BLAS_ENV = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
"""The environment of every worker process: one BLAS thread, so that a task's numbers do
not depend on how many run at once (loky sets it through ``inner_max_num_threads``)."""


def _watch_parent(parent_pid: int, interval: float = 0.25) -> None:
    """Make this worker process end itself within ``interval`` of ``parent_pid``'s death.

    A loky worker blocks in its task or in its queue's ``get`` (with a 300 s idle
    timeout), and does not notice that the run's process died: after a ``SIGKILL`` of
    ``lazyrl run --jobs N`` its workers kept computing for minutes, and the two resource
    trackers (which exit on end-of-file of a pipe that the workers hold open) with them. A
    daemon thread polls the parent pid — ``os.getppid()`` changes when the parent dies and
    the worker is re-parented; a worker that is not a direct child checks that the pid is
    alive — and ends the process with :func:`os._exit` (a worker holds no file of the run:
    the parent writes every file). Polling is portable, unlike Linux's
    ``prctl(PR_SET_PDEATHSIG)``, which fires when the *thread* that forked the worker ends
    (loky also spawns from its manager thread) and so could kill a live run's workers.

    Idempotent per process: called by the worker initializer and again by each task.

    Parameters
    ----------
    parent_pid : int
        The run's process.
    interval : float
        Seconds between checks.
    """
    global _WATCHED_BY
    if _WATCHED_BY == os.getpid():
        return
    _WATCHED_BY = os.getpid()
    direct = os.getppid() == parent_pid

    def gone() -> bool:
        return os.getppid() != parent_pid if direct else not pid_alive(parent_pid)

    def watch() -> None:
        while not gone():
            time.sleep(interval)
        os._exit(ORPHAN_EXIT_CODE)

    threading.Thread(target=watch, name="lazyrl-watch-parent", daemon=True).start()


@contextlib.contextmanager
def _one_blas_thread() -> Iterator[None]:
    # loky workers get OMP/OPENBLAS/MKL_NUM_THREADS=1 before they start (_loky_config);
    # in-process tasks (jobs=1) use threadpoolctl where it is installed.
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:
        yield
        return
    with threadpool_limits(limits=1):
        yield


def execute(task: Task) -> TaskResult:
    """Run one task in this process with one BLAS thread; never raises (a failure comes
    back as ``error`` and ``trace``)."""
    out = TaskResult(task)
    start = time.perf_counter()
    try:
        with _one_blas_thread():
            task.run(out)
    except Exception as exc:
        out.error = f"{type(exc).__name__}: {exc}"
        out.trace = traceback.format_exc()
    out.wall_s = time.perf_counter() - start
    out.platform = platform_info()
    out.host = socket.gethostname()
    return out


def _execute_in_worker(task: Task, parent_pid: int) -> TaskResult:
    """:func:`execute` in a worker process, which first makes sure it watches the run's
    process (joblib before 1.5 cannot pass loky a worker initializer)."""
    _watch_parent(parent_pid)
    return execute(task)


def _loky_config(parent_pid: int) -> dict[str, Any]:
    """The ``parallel_config`` of the workers: one BLAS thread each (results do not depend
    on ``jobs``) and, where joblib passes it on (1.5 and later), an initializer that
    starts :func:`_watch_parent` before the worker takes its first task."""
    import joblib

    kw: dict[str, Any] = {"backend": "loky", "inner_max_num_threads": 1}
    try:
        version = tuple(int(x) for x in joblib.__version__.split(".")[:2])
    except ValueError:  # a development version string: assume a recent one
        version = (99, 0)
    if version >= (1, 5):
        kw.update(initializer=_watch_parent, initargs=(parent_pid,))
    return kw


def _in_process(tasks: Sequence[Task]) -> Generator[TaskResult, None, None]:
    for t in tasks:
        yield execute(t)


def _loky(tasks: Sequence[Task], jobs: int) -> Generator[TaskResult, None, None]:
    from joblib import Parallel, delayed, parallel_config

    parent = os.getpid()
    with parallel_config(**_loky_config(parent)):
        par = Parallel(n_jobs=min(jobs, len(tasks)), return_as="generator_unordered")
        yield from par(delayed(_execute_in_worker)(t, parent) for t in tasks)


def local_results(tasks: Sequence[Task], jobs: int) -> Generator[TaskResult, None, None]:
    """The loky engine: in this process for one job or one task, else in ``jobs`` loky
    worker processes.

    Returns the results as they finish; an exception while iterating means a worker was
    lost (:func:`dispatch` keeps what came back).
    """
    if jobs == 1 or len(tasks) == 1:
        return _in_process(tasks)
    return _loky(tasks, jobs)


def lost_result(task: Task, exc: BaseException) -> TaskResult:
    """The result of a task whose worker was lost (killed, out of memory) for good."""
    return TaskResult(task, error=f"worker lost: {type(exc).__name__}: {exc}",
                      trace="".join(traceback.format_exception(exc)))


def dispatch(tasks: Sequence[Task], jobs: int, progress: bool | str, desc: str,
             on_done: Callable[[TaskResult], None] | None = None,
             engine: Engine | None = None) -> list[TaskResult]:
    """Run ``tasks`` on ``engine`` (default: ``jobs`` local processes) and return every
    task's result.

    Parameters
    ----------
    tasks : sequence of Task
    jobs : int
        Worker processes of the default engine (1: run in this process).
    progress : bool or {"bar", "lines", "off"}
        What to show on stderr as cells finish (:class:`~lazyrl.experiments.progress.
        Progress`): a bar (``True``), one line per cell with the time left, or nothing
        (``False``); a failure is shown as it happens either way, except with "off".
    desc : str
        The experiment's name, for the bar or the lines.
    on_done : callable, optional
        Called with each result as it comes back (the runner saves its cell file).
    engine : Engine, optional
        A running engine (:func:`lazyrl.experiments.backends.open_engine`): loky, dask or
        Ray.

    Returns
    -------
    list of TaskResult
        In the order they finished; a task whose worker was lost has an ``error``.
    """
    from lazyrl.experiments.progress import Progress

    mode = ("bar" if progress else "off") if isinstance(progress, bool) else progress
    workers = engine.workers if engine is not None else jobs
    shown = Progress(tasks, min(workers, max(1, len(tasks))), desc, str(mode))
    done: list[TaskResult] = []

    def collect(r: TaskResult) -> None:
        done.append(r)
        if on_done is not None:
            on_done(r)
        shown.finished(r)

    try:
        results = engine.run(tasks) if engine is not None else local_results(tasks, jobs)
        with contextlib.closing(results):  # type: ignore[type-var]
            for r in results:
                collect(r)
    except Exception as exc:  # a worker died (killed, out of memory): keep what finished
        finished = {r.task.name for r in done}
        done += [lost_result(t, exc) for t in tasks if t.name not in finished]
    finally:
        shown.close()
    return done
