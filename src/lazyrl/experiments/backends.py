"""Where a run's tasks execute: local loky processes, a dask.distributed cluster, or Ray.

One code path serves all three (docs/cluster.md). The runner builds the same tasks (cells,
reference lines, evaluation baselines) whatever the engine; an :class:`Engine` takes them
and hands each :class:`~lazyrl.experiments.tasks.TaskResult` back as it finishes, and the
runner writes that task's cell file at once, atomically, on the machine that runs the CLI
(so ``lazyrl resume`` works for cluster runs too). Each engine dispatches through its own
futures API, not through joblib's ``parallel_config`` backends: with joblib, the first
task that fails for good raises out of the whole ``Parallel`` call, and the results still
on their way are lost to it; with the engine's own futures (``Client.submit`` and
``as_completed``, Ray's ``ray.wait``) each task fails or comes back on its own, its key
names its cell, and the retry policy is the engine's.

- ``loky`` (the default): ``jobs`` local worker processes through joblib
  (:mod:`~lazyrl.experiments.workers`), or this process for one job.
- ``dask``: ``Client(ADDRESS)`` connects to a running ``dask scheduler``; without an
  address, a :class:`distributed.LocalCluster` of ``jobs`` worker processes (one thread
  each) starts and stops with the run. A worker killed mid-task (even by ``SIGKILL``)
  makes the scheduler rerun the task on another worker.
- ``ray``: ``ray.init(address=ADDRESS)`` joins a running Ray cluster; without one, a
  local Ray with ``jobs`` CPUs starts and stops with the run. A task whose worker dies is
  retried (``max_retries``).

Every task runs with one BLAS thread (the worker environment's ``OMP_NUM_THREADS`` and
friends are 1: dask's nanny sets them, the local Ray gets them through its
``runtime_env``, and each task limits its thread pools with ``threadpoolctl`` where it is
installed), so the numbers do not depend on the engine. An engine that cannot be reached
raises :class:`BackendUnavailableError` before any task runs; the CLI prints its one line
and exits with 2.
"""

from __future__ import annotations

import abc
import contextlib
import logging
import uuid
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from typing import Any

from lazyrl.experiments.tasks import Task, TaskResult
from lazyrl.experiments.workers import BLAS_ENV, execute, local_results, lost_result

BACKENDS = ("loky", "dask", "ray")
"""The engines a run can use."""
CONNECT_TIMEOUT_S = 10.0
"""How long to wait for a dask scheduler or a Ray cluster before giving up [s]."""
MAX_ATTEMPTS = 3
"""How many times an engine runs a task whose worker died before reporting it lost
(dask's ``distributed.scheduler.allowed-failures``, Ray's ``max_retries``)."""
_EXTRA = {"dask": "dask", "ray": "ray"}


class BackendUnavailableError(RuntimeError):
    """The engine cannot be used: its package is missing or its cluster unreachable."""


@dataclass(frozen=True)
class Backend:
    """Which engine runs the tasks, and the cluster it connects to.

    Attributes
    ----------
    name : {"loky", "dask", "ray"}
    address : str, optional
        A dask scheduler's address (``tcp://host:8786``) or a Ray cluster's
        (``host:6379``, ``auto``, ``ray://host:10001``); ``None`` starts a local one with
        ``jobs`` workers. Not allowed with loky.
    """

    name: str = "loky"
    address: str | None = None

    def __post_init__(self) -> None:
        if self.name not in BACKENDS:
            raise ValueError(f"backend must be one of {', '.join(BACKENDS)}; got {self.name!r}")
        if self.address is not None:
            if self.name == "loky":
                raise ValueError("loky runs on this machine and takes no cluster address; "
                                 "give --backend dask (--scheduler) or ray (--address)")
            if not isinstance(self.address, str) or not self.address.strip():
                raise ValueError(f"the {self.name} address must be a non-empty string; "
                                 f"got {self.address!r}")

    def record(self) -> dict[str, Any]:
        """What ``config.json``'s ``"run"`` entry records of the engine."""
        return {"backend": self.name, "address": self.address}


class Engine(abc.ABC):
    """A running engine: :meth:`run` yields each task's result as it finishes."""

    name: str = "loky"
    local: bool = True
    """The workers run on this machine and share its kernel cache (so compiling the kernels
    here first saves each worker doing it: :func:`~lazyrl.experiments.warmup.warm_kernels`)."""
    workers: int = 1

    @abc.abstractmethod
    def run(self, tasks: Sequence[Task]) -> Iterator[TaskResult]:
        """Run ``tasks``, yielding each one's result as it finishes (in any order)."""


class _Loky(Engine):
    def __init__(self, jobs: int) -> None:
        self.workers = jobs

    def run(self, tasks: Sequence[Task]) -> Iterator[TaskResult]:
        return local_results(tasks, self.workers)


class _Dask(Engine):
    name = "dask"

    def __init__(self, client: Any, local: bool) -> None:
        self.client, self.local = client, local
        self.workers = max(1, len(client.scheduler_info(n_workers=-1).get("workers", {})))

    def run(self, tasks: Sequence[Task]) -> Iterator[TaskResult]:
        from distributed import as_completed

        token = uuid.uuid4().hex[:8]
        futures = {self.client.submit(execute, t, key=f"lazyrl-{token}-{t.name}", pure=False): t
                   for t in tasks}
        try:
            for fut in as_completed(futures):
                task = futures[fut]
                try:
                    yield fut.result()
                except Exception as exc:  # KilledWorker after MAX_ATTEMPTS deaths, ...
                    yield lost_result(task, exc)
        finally:
            self.client.cancel(list(futures))


class _Ray(Engine):
    name = "ray"

    def __init__(self, local: bool, workers: int) -> None:
        self.local, self.workers = local, workers

    def run(self, tasks: Sequence[Task]) -> Iterator[TaskResult]:
        import ray

        remote = ray.remote(num_cpus=1, max_retries=MAX_ATTEMPTS - 1)(execute)
        refs = {remote.remote(t): t for t in tasks}
        pending = list(refs)
        try:
            while pending:
                done, pending = ray.wait(pending, num_returns=1)
                for ref in done:
                    try:
                        yield ray.get(ref)
                    except Exception as exc:  # WorkerCrashedError after the retries, ...
                        yield lost_result(refs[ref], exc)
        finally:
            for ref in pending:
                ray.cancel(ref, force=True)


def _missing(backend: str) -> BackendUnavailableError:
    return BackendUnavailableError(
        f"the {backend} backend needs the {_EXTRA[backend]!r} extra: "
        f"pip install 'lazyrl[{_EXTRA[backend]}]'")


@contextlib.contextmanager
def _dask(address: str | None, jobs: int) -> Iterator[Engine]:
    try:
        import dask
        from distributed import Client, LocalCluster
    except ImportError:
        raise _missing("dask") from None

    with dask.config.set({"distributed.scheduler.allowed-failures": MAX_ATTEMPTS - 1,
                          "distributed.nanny.pre-spawn-environ": {
                              **dask.config.get("distributed.nanny.pre-spawn-environ", {}),
                              **BLAS_ENV}}):
        if address is None:
            cluster = LocalCluster(n_workers=jobs, threads_per_worker=1, processes=True,
                                   dashboard_address=None, silence_logs=logging.ERROR)
            with cluster, Client(cluster) as client:
                yield _Dask(client, local=True)
            return
        try:
            client = Client(address, timeout=CONNECT_TIMEOUT_S)
        except (OSError, TimeoutError, ValueError) as exc:
            raise BackendUnavailableError(
                f"cannot reach the dask scheduler at {address}: {exc}") from None
        with client:
            if not client.scheduler_info().get("workers"):
                raise BackendUnavailableError(f"the dask scheduler at {address} has no workers")
            yield _Dask(client, local=False)


@contextlib.contextmanager
def _ray(address: str | None, jobs: int) -> Iterator[Engine]:
    try:
        import ray
    except ImportError:
        raise _missing("ray") from None
    if ray.is_initialized():
        raise BackendUnavailableError("Ray is already initialised in this process; "
                                      "lazyrl starts and stops its own connection")
    kw: dict[str, Any] = {"include_dashboard": False, "log_to_driver": False,
                          "logging_level": logging.WARNING,
                          "runtime_env": {"env_vars": dict(BLAS_ENV)}}
    if address is None:
        # Ray starts its workers at nice 15 (RayConfig worker_niceness): on a machine doing
        # anything else, a local run's cells then crawled (measured here: 17x slower per
        # cell beside two busy processes); loky's and dask's workers run at 0, so does this
        kw.update(num_cpus=jobs, _system_config={"worker_niceness": 0})
    try:
        ray.init(address=address, **kw)
    except (ConnectionError, OSError, TimeoutError, ValueError, RuntimeError) as exc:
        if ray.is_initialized():
            ray.shutdown()
        where = f"the Ray cluster at {address}" if address else "a local Ray"
        raise BackendUnavailableError(f"cannot start or reach {where}: {exc}") from None
    try:
        cpus = int(ray.cluster_resources().get("CPU", jobs))
        yield _Ray(local=address is None, workers=max(1, cpus))
    finally:
        ray.shutdown()


@contextlib.contextmanager
def open_engine(backend: Backend, jobs: int) -> Iterator[Engine]:
    """Start or connect to ``backend``'s engine for one run, and stop or leave it after.

    Parameters
    ----------
    backend : Backend
    jobs : int
        loky's worker processes, or the size of a local dask or Ray cluster (unused when
        connecting to a running one: its workers are what it has).

    Raises
    ------
    BackendUnavailableError
        If the engine's package is not installed or its cluster cannot be reached; nothing
        has run then.
    """
    if backend.name == "loky":
        yield _Loky(jobs)
    elif backend.name == "dask":
        with _dask(backend.address, jobs) as engine:
            yield engine
    else:
        with _ray(backend.address, jobs) as engine:
            yield engine


__all__ = [
    "BACKENDS",
    "CONNECT_TIMEOUT_S",
    "MAX_ATTEMPTS",
    "Backend",
    "BackendUnavailableError",
    "Engine",
    "open_engine",
]
