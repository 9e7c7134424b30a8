"""Where item jobs run: in this process, in local worker processes, or (later) on Ray.

All executors share one method, ``map_unordered(fn, jobs)``, which yields ``(index, outcome)``
as jobs finish; ``outcome`` is ``fn(jobs[index])`` or the exception it raised (a dead worker
process, an unpicklable job), so one broken item never stops the others. ``fn`` and the jobs
must be picklable for the process and Ray executors: module-level functions and dataclasses.

Parallelism is per item, never per stage: the stages of an item depend on each other, while
items are independent, and one process per item keeps each item's manifest single-writer.
"""

from __future__ import annotations

import multiprocessing
import os
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from typing import Any, Protocol, TypeVar

__all__ = ["Executor", "ProcessExecutor", "RayExecutor", "SerialExecutor", "make_executor",
           "threads_per_worker"]

J = TypeVar("J")
R = TypeVar("R")


class Executor(Protocol):
    """Runs ``fn`` over jobs; yields ``(job index, result or exception)`` in completion order."""

    def map_unordered(self, fn: Callable[[J], R], jobs: Sequence[J]
                      ) -> Iterator[tuple[int, R | BaseException]]: ...


class SerialExecutor:
    """Runs jobs one after another in this process (``workers=1``): easy to debug and profile."""

    def map_unordered(self, fn: Callable[[J], R], jobs: Sequence[J]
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
    """

    def __init__(self, workers: int, initializer: Callable[..., Any] | None = None,
                 initargs: tuple[Any, ...] = ()):
        if workers < 1:
            raise ValueError(f"workers must be >= 1, got {workers}")
        self.workers = workers
        self.initializer = initializer
        self.initargs = initargs

    def map_unordered(self, fn: Callable[[J], R], jobs: Sequence[J]
                      ) -> Iterator[tuple[int, R | BaseException]]:
        if not jobs:
            return
        context = multiprocessing.get_context("spawn")
        workers = min(self.workers, len(jobs))
        start = (threads_per_worker(workers), self.initializer, self.initargs)
        with ProcessPoolExecutor(max_workers=workers, mp_context=context,
                                 initializer=_start_worker, initargs=start) as pool:
            futures = {pool.submit(fn, job): index for index, job in enumerate(jobs)}
            for future in as_completed(futures):
                try:
                    yield futures[future], future.result()
                except Exception as exc:  # noqa: BLE001 -- e.g. BrokenProcessPool: worker died
                    yield futures[future], exc


class RayExecutor:
    """Item jobs as Ray tasks, for a cluster. Not exercised by the tests (ray is optional).

    Workers must see the same ``OUT`` folder (a shared filesystem) and import the stage
    modules; log lines written by stages go to each node's log, not to the run log.
    """

    def __init__(self, address: str | None = None, cpus_per_item: float = 1.0,
                 gpus_per_item: float = 0.0):
        try:
            import ray  # optional dependency: pip install smplicit-pipeline[ray]
        except ImportError as exc:
            raise RuntimeError("the ray executor needs ray: pip install "
                               "'smplicit-pipeline[ray]'") from exc
        self._ray = ray
        self.address = address
        self.cpus_per_item = cpus_per_item
        self.gpus_per_item = gpus_per_item

    def map_unordered(self, fn: Callable[[J], R], jobs: Sequence[J]
                      ) -> Iterator[tuple[int, R | BaseException]]:
        ray = self._ray
        ray.init(address=self.address, ignore_reinit_error=True)
        task = ray.remote(num_cpus=self.cpus_per_item, num_gpus=self.gpus_per_item)(fn)
        pending = {task.remote(job): index for index, job in enumerate(jobs)}
        while pending:
            done, _ = ray.wait(list(pending), num_returns=1)
            for ref in done:
                index = pending.pop(ref)
                try:
                    yield index, ray.get(ref)
                except Exception as exc:  # noqa: BLE001 -- reported per job
                    yield index, exc


def make_executor(workers: int = 1, backend: str = "local",
                  initializer: Callable[..., Any] | None = None,
                  initargs: tuple[Any, ...] = ()) -> Executor:
    """``backend="local"``: serial for ``workers == 1``, else a process pool; ``"ray"``: Ray."""
    if backend == "ray":
        return RayExecutor()
    if backend != "local":
        raise ValueError(f"unknown executor backend {backend!r}; use 'local' or 'ray'")
    if workers == 1:
        return SerialExecutor()
    return ProcessExecutor(workers, initializer, initargs)
