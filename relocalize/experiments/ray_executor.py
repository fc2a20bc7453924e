"""The Ray executor: the same jobs (:class:`~relocalize.experiments.executors.Job`) on a local Ray instance
or an existing cluster.

This is the only module of the project that imports Ray, and it does so lazily (Ray is the optional
extra ``relocalize[distributed]``). Without ``address`` the executor starts a local Ray instance with
``num_cpus = workers`` and shuts it down when the sweep ends; with ``address`` (``auto`` or
``ray://host:port``) it joins an existing cluster and leaves it running. Every task asks for one CPU and
runs with one BLAS/OpenMP thread, as in the local executor; Ray reuses worker processes, so a task
function's per-process caches (the loaded session) are reused across tasks. This module depends on
:mod:`relocalize.experiments.executors`, never the other way: the factory that picks an executor by name
(:func:`relocalize.experiments.runner.make_executor`) sits above both.
"""

from __future__ import annotations

import contextlib
import logging
import os
import sys
from collections.abc import Iterable, Iterator
from typing import Any, TypeVar

from relocalize.errors import ConfigError, RelocalizeError
from relocalize.experiments.executors import WORKER_DIED, Job, execute
from relocalize.experiments.threads import SINGLE_THREAD_ENV

T = TypeVar("T")
R = TypeVar("R")

logger = logging.getLogger(__name__)


def import_ray() -> Any:
    """Import Ray, or say how to install it."""
    try:
        import ray
    except ImportError:
        raise RelocalizeError(
            "the ray executor needs Ray: pip install 'relocalize[distributed]' (or pip install ray)"
        ) from None
    return ray


class RayExecutor:
    """Runs tasks as Ray tasks of one CPU each, a bounded number in flight.

    Args:
        workers: CPUs of the local Ray instance started here (ignored with ``address``), and the
            number of tasks kept in flight per worker times ``in_flight_per_worker``.
        address: an existing cluster to join, or None to start a local instance.
        in_flight_per_worker: tasks queued per worker, to keep the workers busy without holding the
            whole sweep in Ray's object store.
    """

    def __init__(self, workers: int, address: str | None = None, *, in_flight_per_worker: int = 2) -> None:
        if workers < 1:
            raise ConfigError(f"--workers must be >= 1, got {workers}")
        self.ray = import_ray()
        self.workers = workers
        self.address = address
        self._in_flight = workers * in_flight_per_worker
        self._started_here = False
        self._pending: dict[Any, Any] = {}

    def _init(self) -> None:
        ray = self.ray
        if ray.is_initialized():
            return
        # Workers of a local instance import the run function by module name, as a spawned process
        # would: give them the driver's import path.
        env = dict(SINGLE_THREAD_ENV)
        env["PYTHONPATH"] = os.pathsep.join(p for p in sys.path if p)
        runtime_env = {"env_vars": env}
        if self.address is None:
            ray.init(
                num_cpus=self.workers,
                include_dashboard=False,
                log_to_driver=False,
                runtime_env=runtime_env,
                configure_logging=False,
            )
        else:
            ray.init(
                address=self.address,
                log_to_driver=False,
                runtime_env={"env_vars": dict(SINGLE_THREAD_ENV)},
                configure_logging=False,
            )
        self._started_here = True
        logger.info("ray: %s", ray.cluster_resources())

    def map_unordered(self, job: Job[T, R], tasks: Iterable[T]) -> Iterator[R]:
        self._init()
        ray = self.ray
        remote = ray.remote(num_cpus=1, max_retries=1)(execute)
        job_ref = ray.put(job)
        it = iter(tasks)
        pending: dict[Any, T] = {}
        self._pending = pending
        exhausted = False
        try:
            while True:
                while not exhausted and len(pending) < self._in_flight:
                    try:
                        task = next(it)
                    except StopIteration:
                        exhausted = True
                        break
                    pending[remote.remote(job_ref, task)] = task
                if not pending:
                    return
                ready, _ = ray.wait(list(pending), num_returns=1)
                for ref in ready:
                    task = pending.pop(ref)
                    yield self._result(ref, job, task)
        except KeyboardInterrupt:
            self._cancel(pending)  # Ctrl-C: stop the runs in flight (a resumed sweep runs them again)
            raise

    def _cancel(self, refs: Iterable[Any]) -> None:
        for ref in refs:
            with contextlib.suppress(Exception):  # a task that already finished cannot be cancelled
                self.ray.cancel(ref, force=True)

    def _result(self, ref: Any, job: Job[T, R], task: T) -> R:
        ray = self.ray
        try:
            row: R = ray.get(ref)
            return row
        except ray.exceptions.RayTaskError as e:
            cause = getattr(e, "cause", None)
            if isinstance(cause, KeyboardInterrupt):
                raise KeyboardInterrupt from None
            raise
        except (ray.exceptions.WorkerCrashedError, ray.exceptions.NodeDiedError):
            return job.failed(task, WORKER_DIED)

    def terminate(self) -> None:
        """Stop now (after a Ctrl-C): cancel the runs in flight, then close."""
        self._cancel(list(self._pending))
        self._pending.clear()
        self.close()

    def close(self) -> None:
        if self._started_here and self.ray.is_initialized():
            self.ray.shutdown()
        self._started_here = False
