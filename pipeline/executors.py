"""Where item jobs run: in this process, in local worker processes, or on Ray.

All executors share one method, ``map_unordered(fn, jobs)``, which yields ``(index, outcome)``
as jobs finish; ``outcome`` is ``fn(job)`` for the index-th job or the exception it raised (a
dead worker process, an unpicklable job), so one broken item never stops the others. ``fn``
and the jobs must be picklable for the process and Ray executors: module-level functions and
dataclasses. ``jobs`` may be any iterable: it is consumed as workers free up, with at most a
few jobs per worker in flight, so a dataset of any size is never submitted all at once.

Parallelism is per item, never per stage: the stages of an item depend on each other, while
items are independent, and one process per item keeps each item's manifest single-writer.
"""

from __future__ import annotations

import logging
import multiprocessing
import os
import sys
from collections import deque
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from typing import Any, Protocol, TypeVar

__all__ = ["Executor", "ProcessExecutor", "RayExecutor", "SerialExecutor", "make_executor",
           "threads_per_worker"]

log = logging.getLogger("pipeline.executors")

J = TypeVar("J")
R = TypeVar("R")

IN_FLIGHT_PER_WORKER = 2
"""Jobs submitted per worker slot: one running, one queued so no worker waits on the driver."""


class Executor(Protocol):
    """Runs ``fn`` over jobs; yields ``(job index, result or exception)`` in completion order."""

    def map_unordered(self, fn: Callable[[J], R], jobs: Iterable[J]
                      ) -> Iterator[tuple[int, R | BaseException]]: ...


class SerialExecutor:
    """Runs jobs one after another in this process (``workers=1``): easy to debug and profile."""

    def map_unordered(self, fn: Callable[[J], R], jobs: Iterable[J]
                      ) -> Iterator[tuple[int, R | BaseException]]:
        for index, job in enumerate(jobs):
            try:
                yield index, fn(job)
            except Exception as exc:  # noqa: BLE001 -- reported per job; Ctrl-C still stops
                yield index, exc


THREAD_VARIABLES = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS")
"""What torch, MKL and OpenBLAS size their thread pools by, read when they start."""


def threads_per_worker(workers: int, cores: int | None = None) -> int:
    """Threads each of ``workers`` processes may use so that workers x threads stays within
    the cores (at least 1): two OpenMP pools contending for the same cores run several
    times slower than one."""
    return max(1, (cores or os.cpu_count() or 1) // max(workers, 1))


def _start_worker(threads: int, initializer: Callable[..., Any] | None,
                  initargs: tuple[Any, ...]) -> None:
    """Caps the worker's thread pools (unless the user set them) before any library starts
    them, then runs the caller's initializer."""
    for name in THREAD_VARIABLES:
        os.environ.setdefault(name, str(threads))
    if initializer is not None:
        initializer(*initargs)


class ProcessExecutor:
    """Runs jobs in ``workers`` local processes.

    The spawn start method: fork would copy the parent's threads and locks (torch's thread
    pools, tqdm's monitor) into children, which deadlocks at random; spawn starts clean.
    ``initializer(*initargs)`` runs once in each worker (the runner sets up logging there),
    after the worker's thread pools are capped to ``threads_per_worker``.

    A worker that dies (killed, out of memory) breaks the whole pool: every job in flight
    then fails with ``BrokenProcessPool``. Those jobs are resubmitted to a fresh pool, each
    at most ``max_retries`` times; the stage cache makes a retried item redo only the stages
    it had not finished.
    """

    def __init__(self, workers: int, initializer: Callable[..., Any] | None = None,
                 initargs: tuple[Any, ...] = (), max_retries: int = 3):
        if workers < 1:
            raise ValueError(f"workers must be >= 1, got {workers}")
        self.workers = workers
        self.initializer = initializer
        self.initargs = initargs
        self.max_retries = max_retries

    def map_unordered(self, fn: Callable[[J], R], jobs: Iterable[J]
                      ) -> Iterator[tuple[int, R | BaseException]]:
        source = enumerate(jobs)
        retry: deque[tuple[int, J]] = deque()
        attempts: dict[int, int] = {}
        context = multiprocessing.get_context("spawn")
        start = (threads_per_worker(self.workers), self.initializer, self.initargs)
        window = self.workers * IN_FLIGHT_PER_WORKER
        exhausted = False
        while True:
            with ProcessPoolExecutor(max_workers=self.workers, mp_context=context,
                                     initializer=_start_worker, initargs=start) as pool:
                futures: dict[Any, tuple[int, J]] = {}
                broken = False
                while True:
                    while not broken and len(futures) < window:
                        nxt = retry.popleft() if retry else (
                            None if exhausted else next(source, None))
                        if nxt is None:
                            exhausted = True
                            break
                        futures[pool.submit(fn, nxt[1])] = nxt
                    if not futures:
                        break
                    done, _ = wait(futures, return_when=FIRST_COMPLETED)
                    for future in done:
                        index, job = futures.pop(future)
                        try:
                            yield index, future.result()
                        except BrokenProcessPool as exc:
                            broken = True
                            attempts[index] = attempts.get(index, 0) + 1
                            if attempts[index] > self.max_retries:
                                yield index, exc
                            else:
                                log.warning("a worker process died; job %d is resubmitted "
                                            "(attempt %d)", index, attempts[index] + 1)
                                retry.append((index, job))
                        except Exception as exc:  # noqa: BLE001 -- e.g. an unpicklable job
                            yield index, exc
            if not retry and exhausted:
                return


_RAY_WORKER_READY = False


def _ray_task(fn: Callable[[J], R], job: J, initializer: Callable[..., Any] | None,
              initargs: tuple[Any, ...]) -> R:
    """One job in a Ray worker process; the caller's initializer runs once per process."""
    global _RAY_WORKER_READY
    if not _RAY_WORKER_READY and initializer is not None:
        initializer(*initargs)
    _RAY_WORKER_READY = True
    return fn(job)


class RayExecutor:
    """Item jobs as Ray tasks, one task per item, on a cluster or a local Ray.

    ``address`` None starts a local Ray for the run (``workers`` x ``cpus_per_item`` CPUs,
    within the cores) and stops it after; an address joins a running cluster, whose nodes
    must see the same ``OUT`` folder (one path on a shared filesystem) and this project.
    Each task's thread pools are capped at ``cpus_per_item`` (a user's own setting wins), so
    that the tasks of a node never oversubscribe its cores. A task whose worker dies is
    retried (``max_retries``); the stage cache makes a retried item redo only what it had
    not written. ``initializer(*initargs)`` runs once in each worker (the runner sends the
    stage logs to the run log there, which a cluster must also see).
    """

    def __init__(self, address: str | None = None, cpus_per_item: float = 1.0,
                 gpus_per_item: float = 0.0, workers: int | None = None,
                 initializer: Callable[..., Any] | None = None,
                 initargs: tuple[Any, ...] = (), max_retries: int = 3):
        try:
            import ray  # optional dependency: pip install smplicit-pipeline[ray]
        except ImportError as exc:
            raise RuntimeError("the ray executor needs ray: pip install "
                               "'smplicit-pipeline[ray]'") from exc
        if cpus_per_item <= 0:
            raise ValueError(f"cpus per image must be > 0, got {cpus_per_item}")
        self._ray = ray
        self.address = address
        self.cpus_per_item = cpus_per_item
        self.gpus_per_item = gpus_per_item
        self.workers = workers
        self.initializer = initializer
        self.initargs = initargs
        self.max_retries = max_retries

    def map_unordered(self, fn: Callable[[J], R], jobs: Iterable[J]
                      ) -> Iterator[tuple[int, R | BaseException]]:
        source = enumerate(jobs)
        first = next(source, None)
        if first is None:
            return
        ray = self._ray
        started = not ray.is_initialized()
        if started and self.address:
            ray.init(address=self.address)
        elif started:
            cores = os.cpu_count() or 1
            wanted = (self.workers or cores) * self.cpus_per_item
            ray.init(num_cpus=max(self.cpus_per_item, min(wanted, cores)),
                     include_dashboard=False)
        threads = str(max(1, int(self.cpus_per_item)))
        env = {name: os.environ.get(name, threads) for name in THREAD_VARIABLES}
        if not self.address:  # local workers import what this process imports, as spawn does
            env["PYTHONPATH"] = os.pathsep.join(p for p in sys.path if p)
        task = ray.remote(num_cpus=self.cpus_per_item, num_gpus=self.gpus_per_item,
                          max_retries=self.max_retries,
                          runtime_env={"env_vars": env})(_ray_task)
        slots = max(1, int(ray.cluster_resources().get("CPU", 1) // self.cpus_per_item))
        window = slots * IN_FLIGHT_PER_WORKER
        try:
            pending = {task.remote(fn, first[1], self.initializer, self.initargs): first[0]}
            for index, job in source:
                pending[task.remote(fn, job, self.initializer, self.initargs)] = index
                while len(pending) >= window:
                    yield from self._collect(pending)
            while pending:
                yield from self._collect(pending)
        finally:
            if started:
                ray.shutdown()

    def _collect(self, pending: dict[Any, int]) -> Iterator[tuple[int, Any]]:
        """Wait for one task of ``pending`` (ref -> index), yield its outcome(s)."""
        ray = self._ray
        done, _ = ray.wait(list(pending), num_returns=1)
        for ref in done:
            index = pending.pop(ref)
            try:
                yield index, ray.get(ref)
            except Exception as exc:  # noqa: BLE001 -- reported per job
                yield index, exc


def make_executor(workers: int = 1, backend: str = "local",
                  initializer: Callable[..., Any] | None = None,
                  initargs: tuple[Any, ...] = (), ray_address: str | None = None,
                  cpus_per_item: float = 1.0) -> Executor:
    """``backend="local"``: serial for ``workers == 1``, else a process pool; ``"ray"``: Ray
    (``RayExecutor``: a local one of ``workers`` x ``cpus_per_item`` CPUs, or the cluster at
    ``ray_address``)."""
    if backend == "ray":
        return RayExecutor(ray_address, cpus_per_item, workers=workers,
                           initializer=initializer, initargs=initargs)
    if backend != "local":
        raise ValueError(f"unknown executor backend {backend!r}; use 'local' or 'ray'")
    if workers == 1:
        return SerialExecutor()
    return ProcessExecutor(workers, initializer, initargs)
