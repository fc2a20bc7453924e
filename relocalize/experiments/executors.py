"""Executors: run many small tasks, one failure row per failed task, a bounded number in flight.

An executor applies a :class:`Job` to a stream of tasks and yields one result per task as each finishes
(in any order). A job is two picklable callables: ``run`` (task → its row) and ``failed`` (task, reason
→ the row recorded for a task that raised or whose worker process died). The executors are generic over
the task and row types: the sweep runner (:mod:`relocalize.experiments.runner`) submits replay runs whose
rows are result-table dicts, the kidnap study (:mod:`relocalize.experiments.kidnap`) submits sessions
whose rows are its event and run rows.

Crash isolation: an exception in ``run`` becomes the task's failure row (:func:`execute`); a worker that
dies (a crash in native code, the OOM killer) fails only its own task (:class:`LocalExecutor` re-runs the
tasks that were in flight one at a time). ``KeyboardInterrupt`` and other non-``Exception`` errors
propagate: they stop the caller, which then calls ``terminate``.

- :class:`SerialExecutor`: in this process, in order (debugging, one worker);
- :class:`LocalExecutor`: a process pool (``spawn`` context) whose workers are set up by
  :func:`relocalize.experiments.threads.init_worker` (one thread, Ctrl-C ignored);
- :class:`relocalize.experiments.ray_executor.RayExecutor`: Ray tasks (that module imports this one;
  this one never imports Ray).
"""

from __future__ import annotations

import concurrent.futures as cf
import contextlib
import logging
import multiprocessing
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from typing import Any, Generic, Protocol, TypeVar

from relocalize.errors import ConfigError, RelocalizeError
from relocalize.experiments.threads import init_worker, sigint_deferred, single_thread_environment

logger = logging.getLogger(__name__)

T = TypeVar("T")
R = TypeVar("R")

#: The failure reason of a task whose worker process died while running it.
WORKER_DIED = "the worker process died during this run (crash or out of memory)"


@dataclass(frozen=True)
class Job(Generic[T, R]):
    """What an executor applies to each task.

    Both callables cross process boundaries by reference: module-level functions, or
    ``functools.partial`` objects of them with picklable arguments.

    Attributes:
        run: task → its row; may raise.
        failed: (task, reason) → the row recorded for a task that failed (reason: one line).
    """

    run: Callable[[T], R]
    failed: Callable[[T, str], R]


def failure_reason(error: BaseException) -> str:
    """One line: the message of a project error, ``Type: message`` of any other (the type alone when
    the message is empty)."""
    kind = "" if isinstance(error, RelocalizeError) else f"{type(error).__name__}: "
    return " ".join((kind + str(error)).split()) or type(error).__name__


def execute(job: Job[T, R], task: T) -> R:
    """``job.run(task)``, or the failure row when it raises an ``Exception`` (never fatal).

    ``KeyboardInterrupt`` and other non-``Exception`` errors propagate: they stop the caller.
    """
    try:
        return job.run(task)
    except Exception as e:  # a failed task is recorded, never fatal
        logger.debug("task %r failed", task, exc_info=True)
        return job.failed(task, failure_reason(e))


class Executor(Protocol):
    """Runs a job's tasks and yields their rows as they finish (any order), a bounded number in flight."""

    def map_unordered(self, job: Job[T, R], tasks: Iterable[T]) -> Iterator[R]: ...

    def terminate(self) -> None:
        """Stop now (after a Ctrl-C): the tasks in flight are lost, not recorded."""
        ...

    def close(self) -> None: ...


class SerialExecutor:
    """Runs every task in this process, in order."""

    def map_unordered(self, job: Job[T, R], tasks: Iterable[T]) -> Iterator[R]:
        for task in tasks:
            yield execute(job, task)

    def terminate(self) -> None:
        pass

    def close(self) -> None:
        pass


def submit(pool: cf.ProcessPoolExecutor, fn: Callable[..., Any], *args: Any) -> cf.Future[Any]:
    """``pool.submit(fn, *args)`` with a Ctrl-C held back while it may start a worker process."""
    with sigint_deferred():
        return pool.submit(fn, *args)


def terminate_pool(pool: cf.ProcessPoolExecutor) -> None:
    """Stop ``pool`` now: cancel its queued work and terminate its worker processes (they ignore SIGINT,
    so ``shutdown`` would wait for their tasks to end)."""
    # The pool has no public way to stop work in progress; its worker processes are in _processes.
    workers = list(dict(getattr(pool, "_processes", None) or {}).values())
    pool.shutdown(wait=False, cancel_futures=True)
    for proc in workers:
        proc.terminate()
    for proc in workers:
        proc.join(timeout=10)


class LocalExecutor:
    """A process pool of ``workers`` processes (``spawn`` context), one thread each, Ctrl-C ignored.

    Each worker lives for the whole stream, so a task function's per-process caches (a loaded session)
    are reused across tasks. A worker that dies breaks the pool: the pool is restarted and the tasks
    that were in flight are re-run one at a time; the one that kills its worker again gets its
    failure row (:data:`WORKER_DIED`).

    Args:
        workers: worker processes.
        context: the multiprocessing start method.
        in_flight_per_worker: tasks queued per worker (bounds memory, keeps the workers busy).
    """

    def __init__(self, workers: int, *, context: str = "spawn", in_flight_per_worker: int = 2) -> None:
        if workers < 1:
            raise ConfigError(f"--workers must be >= 1, got {workers}")
        self.workers = workers
        self._ctx = multiprocessing.get_context(context)
        self._in_flight = max(1, workers * in_flight_per_worker)
        self._pool: cf.ProcessPoolExecutor | None = None
        self._env = contextlib.ExitStack()

    def _new_pool(self, workers: int) -> cf.ProcessPoolExecutor:
        return cf.ProcessPoolExecutor(max_workers=workers, mp_context=self._ctx, initializer=init_worker)

    def map_unordered(self, job: Job[T, R], tasks: Iterable[T]) -> Iterator[R]:
        self._env.enter_context(single_thread_environment())
        self._pool = self._new_pool(self.workers)
        try:
            yield from self._map(job, tasks)
        except KeyboardInterrupt:
            self._terminate()  # the workers ignore SIGINT: stop them here, without waiting for their tasks
            raise

    def _map(self, job: Job[T, R], tasks: Iterable[T]) -> Iterator[R]:
        it = enumerate(tasks)  # the position orders the re-runs after a worker died
        pending: dict[cf.Future[R], tuple[int, T]] = {}
        exhausted = False
        while True:
            broken: list[tuple[int, T]] = []
            while not exhausted and len(pending) < self._in_flight:
                item = next(it, None)
                if item is None:
                    exhausted = True
                    break
                try:
                    assert self._pool is not None
                    pending[submit(self._pool, execute, job, item[1])] = item
                except cf.process.BrokenProcessPool:
                    broken.append(item)
                    break
            if not pending and not broken:
                return
            if not broken:
                done, _ = cf.wait(pending, return_when=cf.FIRST_COMPLETED)
                for fut in done:
                    item = pending.pop(fut)
                    try:
                        yield fut.result()
                    except cf.process.BrokenProcessPool:
                        broken.append(item)
            if broken:
                # The pool is unusable: keep what finished, re-run the rest one at a time.
                cf.wait(pending)
                for fut, item in pending.items():
                    if fut.exception() is None:
                        yield fut.result()
                    elif isinstance(fut.exception(), cf.process.BrokenProcessPool):
                        broken.append(item)
                    else:
                        fut.result()  # re-raise (KeyboardInterrupt from a task function)
                pending.clear()
                yield from self._isolate(job, broken)

    def _isolate(self, job: Job[T, R], items: list[tuple[int, T]]) -> Iterator[R]:
        """After a worker died: run the suspects one by one in fresh single-worker pools."""
        logger.warning("a worker process died; re-running the %d tasks in flight one at a time", len(items))
        assert self._pool is not None
        self._pool.shutdown(wait=False, cancel_futures=True)
        for _, task in sorted(items, key=lambda item: item[0]):
            pool = self._pool = self._new_pool(1)
            try:
                yield submit(pool, execute, job, task).result()
            except cf.process.BrokenProcessPool:
                yield job.failed(task, WORKER_DIED)
            finally:
                pool.shutdown(wait=True)
        self._pool = self._new_pool(self.workers)

    def terminate(self) -> None:
        """Stop now (after a Ctrl-C): cancel the queued tasks and terminate the workers; the tasks in
        flight are lost, not recorded (a resumed run does them again)."""
        self._terminate()
        self._env.close()

    def _terminate(self) -> None:
        pool, self._pool = self._pool, None
        if pool is not None:
            terminate_pool(pool)

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None
        self._env.close()
