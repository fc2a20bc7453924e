"""Sweep runner: executors, the incremental result table and resuming.

:func:`run_sweep` streams the tasks of a :class:`~relocalize.experiments.sweep.SweepSpec` through an
executor and appends one CSV row per finished run to ``OUT/results.csv`` (append, flush and fsync per
row; the header once). The resolved spec is saved beside it as ``OUT/sweep.toml``; a later ``resume``
with a different spec is refused (a result table is reused only for the spec that made it). A run that
raises is recorded with its reason and the sweep goes on; a crash or Ctrl-C loses at most the runs in
flight, and a partial last line left by a crash is detected and dropped on resume (a header cut before
its end, with no row yet, is written again; any other header that is not this sweep's is refused).
Worker processes ignore SIGINT: on a Ctrl-C the runner stops them (no worker prints a traceback).

The runner is generic over a *run function* (task → metric values of its row,
:data:`~relocalize.experiments.sweep.RunFunction`); the default one replays a session
(:func:`replay_run`). Run functions must be importable module-level
callables, since worker processes receive them by reference.

Executors: :class:`SerialExecutor` (in this process; for debugging), :class:`LocalExecutor` (a process
pool in the ``spawn`` context, one BLAS/OpenMP thread per worker) and
:class:`relocalize.experiments.ray_executor.RayExecutor`. All of them keep a bounded number of tasks in
flight, so memory does not grow with the number of runs.
"""

from __future__ import annotations

import concurrent.futures as cf
import contextlib
import csv
import functools
import io
import logging
import math
import multiprocessing
import os
import signal
import sys
import threading
import time
import tomllib
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any, Protocol

import numpy as np

from relocalize.config import dumps_toml
from relocalize.errors import ConfigError, InputFormatError, MissingInputError, RelocalizeError
from relocalize.evaluation.statistics import compute_statistics
from relocalize.experiments.sweep import RunFunction, RunTask, SweepSpec, expand, value_to_cell
from relocalize.geometry import wrap_angle
from relocalize.io.atomic import write_text_atomic
from relocalize.types import (
    Estimates,
    FloatArray,
    IntArray,
    Measurements,
    PoseSeries,
    Session,
    interpolate_poses,
)

logger = logging.getLogger(__name__)

RESULTS_NAME = "results.csv"
SPEC_NAME = "sweep.toml"

#: Metric columns of the result table, in order. A run function returns any subset of them.
METRIC_COLUMNS: tuple[str, ...] = (
    "frames",
    "online_ate_rmse_m",
    "online_ate_mean_m",
    "online_ate_median_m",
    "online_ate_max_m",
    "online_ate_std_m",
    "smoothed_ate_rmse_m",
    "smoothed_ate_mean_m",
    "smoothed_ate_median_m",
    "smoothed_ate_max_m",
    "smoothed_ate_std_m",
    "final_error_m",
    "final_heading_error_deg",
    "converged",
    "convergence_time_s",
)
STATUS_OK = "ok"
STATUS_FAILED = "failed"

#: Thread-pool variables set to 1 in every worker (BLAS, OpenMP, torch, numexpr).
SINGLE_THREAD_ENV: Mapping[str, str] = {
    "OMP_NUM_THREADS": "1",
    "MKL_NUM_THREADS": "1",
    "OPENBLAS_NUM_THREADS": "1",
    "BLIS_NUM_THREADS": "1",
    "VECLIB_MAXIMUM_THREADS": "1",
    "NUMEXPR_NUM_THREADS": "1",
}


def table_columns(axis_names: Sequence[str]) -> tuple[str, ...]:
    """Header of the result table for a sweep with these axes."""
    return ("run_id", "session", *axis_names, "status", *METRIC_COLUMNS, "failure")


# ------------------------------------------------------------------------------------------ one run


def _cell(v: Any) -> str:
    if v is None:
        return ""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return "" if math.isnan(v) else repr(v)
    if isinstance(v, (int, str)):
        return str(v)
    if hasattr(v, "item"):  # a numpy scalar
        return _cell(v.item())
    raise TypeError(f"cannot write {v!r} to the result table")


def _one_line(text: str) -> str:
    return " ".join(text.split())


def execute_task(run_fn: RunFunction, task: RunTask) -> dict[str, str]:
    """Run one task and return its row (cells as strings); an exception becomes a failed row.

    ``KeyboardInterrupt`` and other non-``Exception`` errors propagate: they stop the sweep.
    """
    row: dict[str, str] = {"run_id": task.run_id, "session": task.session or ""}
    row.update({name: value_to_cell(v) for name, v in task.varied})
    try:
        metrics = run_fn(task)
        unknown = sorted(set(metrics) - set(METRIC_COLUMNS))
        if unknown:
            raise ConfigError(f"run function returned unknown metric {unknown[0]!r}")
        cells = {k: _cell(metrics.get(k)) for k in METRIC_COLUMNS}
    except Exception as e:  # a failed run is recorded, never fatal
        kind = "" if isinstance(e, RelocalizeError) else f"{type(e).__name__}: "
        logger.debug("run %s failed", task.run_id, exc_info=True)
        row.update({k: "" for k in METRIC_COLUMNS})
        row.update(status=STATUS_FAILED, failure=_one_line(kind + str(e)) or type(e).__name__)
        return row
    row.update(cells)
    row.update(status=STATUS_OK, failure="")
    return row


def failed_row(task: RunTask, reason: str) -> dict[str, str]:
    row: dict[str, str] = {"run_id": task.run_id, "session": task.session or ""}
    row.update({name: value_to_cell(v) for name, v in task.varied})
    row.update({k: "" for k in METRIC_COLUMNS})
    row.update(status=STATUS_FAILED, failure=reason)
    return row


# --------------------------------------------------------------------------------------- the table


class ResultStore:
    """The sweep's one result table, appended a row at a time (flush + fsync per row).

    Open with :meth:`open`, which creates the file with its header, or checks the header of an
    existing one, drops a partial last line and returns the ids already recorded.
    """

    def __init__(self, path: Path, columns: Sequence[str], handle: IO[str]) -> None:
        self.path = path
        self.columns = tuple(columns)
        self._f = handle
        self._buf = io.StringIO()
        self._writer = csv.DictWriter(self._buf, fieldnames=self.columns, lineterminator="\n")

    @classmethod
    def open(cls, path: str | Path, columns: Sequence[str]) -> tuple[ResultStore, set[str]]:
        """Open (or create) the table; returns the store and the run ids already in it."""
        p = Path(path)
        done: set[str] = set()
        if p.exists() and p.stat().st_size > 0:
            _drop_partial_line(p)
        if p.exists() and p.stat().st_size > 0:
            done = read_done_ids(p, columns)
            f = p.open("a", encoding="utf-8", newline="")
            return cls(p, columns, f), done
        # A new table, or one whose header line was cut before its end (no run was recorded yet): the
        # header is written whole, so that no row is ever appended without one.
        p.parent.mkdir(parents=True, exist_ok=True)
        f = p.open("w", encoding="utf-8", newline="")
        store = cls(p, columns, f)
        store._write_line(",".join(columns) + "\n")
        return store, done

    def _write_line(self, text: str) -> None:
        self._f.write(text)
        self._f.flush()
        os.fsync(self._f.fileno())

    def append(self, row: Mapping[str, str]) -> None:
        """Write one row durably."""
        self._buf.seek(0)
        self._buf.truncate()
        self._writer.writerow(row)
        self._write_line(self._buf.getvalue())

    def close(self) -> None:
        self._f.close()

    def __enter__(self) -> ResultStore:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _drop_partial_line(path: Path) -> None:
    """Truncate a last line that has no newline (a row cut by a crash)."""
    with path.open("rb+") as f:
        f.seek(0, os.SEEK_END)
        size = f.tell()
        if size == 0:
            return
        f.seek(size - 1)
        if f.read(1) == b"\n":
            return
        block = min(size, 1 << 16)
        pos = size
        while pos > 0:
            start = max(0, pos - block)
            f.seek(start)
            chunk = f.read(pos - start)
            nl = chunk.rfind(b"\n")
            if nl >= 0:
                keep = start + nl + 1
                break
            pos = start
        else:
            keep = 0
        logger.warning(
            "%s: dropping a partial last line (%d bytes) left by an interruption", path, size - keep
        )
        f.truncate(keep)
        f.flush()
        os.fsync(f.fileno())


def read_done_ids(path: str | Path, columns: Sequence[str]) -> set[str]:
    """Run ids recorded in a result table, checking its header and the width of every row.

    Raises:
        InputFormatError: a header that is not this sweep's (damaged, or another sweep's columns), or a
            row of the wrong width.
    """
    p = Path(path)
    done: set[str] = set()
    with p.open(encoding="utf-8", newline="") as f:
        reader = csv.reader(f)
        header = next(reader, None)
        if header is None:
            return done
        if tuple(header) != tuple(columns):
            found = ",".join(header)
            found = found if len(found) <= 200 else found[:200] + "…"
            raise InputFormatError(
                p,
                f"damaged header, or another sweep's: expected {','.join(columns)}; found {found}; "
                "repair line 1 or move the table away",
                line=1,
            )
        for row in reader:
            if len(row) != len(columns):
                raise InputFormatError(
                    p, f"expected {len(columns)} fields, got {len(row)}", line=reader.line_num
                )
            done.add(row[0])
    return done


def read_results(path: str | Path) -> Iterator[dict[str, str]]:
    """Stream the rows of a result table as dicts of strings (the paired reader of :class:`ResultStore`)."""
    with Path(path).open(encoding="utf-8", newline="") as f:
        yield from csv.DictReader(f)


# -------------------------------------------------------------------------------- the replay run


def error_metrics(
    online: Estimates,
    groundtruth: PoseSeries,
    *,
    smoothed: PoseSeries | None = None,
    start_utime: int | None = None,
    threshold_m: float = 5.0,
) -> dict[str, Any]:
    """The metric columns of one run from its online estimates, smoothed poses and ground truth.

    Errors are position errors (m) in the log's world frame, without alignment (a localization is
    judged in the map's own frame), at each estimate's time; ground truth is interpolated there, and
    frames outside its coverage are left out. A frame without an online estimate counts as not
    converged. The convergence time is the first time from which the online error stays below
    ``threshold_m`` to the end, in seconds after ``start_utime`` (default: the first frame).

    Args:
        online: the online estimates, one row per measurement frame.
        groundtruth: true poses.
        smoothed: the smoothed trajectory, or None.
        start_utime: reference time of the convergence time (the first measurement).
        threshold_m: the convergence threshold.
    """
    row: dict[str, Any] = {"frames": len(online)}
    utime, err, herr = _errors_at(online.utime, online.pose, groundtruth)
    row.update(_stats("online", err[np.isfinite(err)]))
    if smoothed is not None and len(smoothed):
        _, serr, _ = _errors_at(smoothed.utime, smoothed.pose, groundtruth)
        row.update(_stats("smoothed", serr[np.isfinite(serr)]))
    if err.size:
        row["final_error_m"] = float(err[-1])
        row["final_heading_error_deg"] = float(np.degrees(herr[-1]))
        bad = ~(err < threshold_m)  # NaN (no estimate) is not converged
        if bad[-1]:
            row["converged"] = False
        else:
            k = int(np.flatnonzero(bad)[-1]) + 1 if bad.any() else 0
            t0 = int(online.utime[0]) if start_utime is None else int(start_utime)
            row["converged"] = True
            row["convergence_time_s"] = max(0.0, (int(utime[k]) - t0) / 1e6)
    return row


def _errors_at(
    utime: IntArray, pose: FloatArray, groundtruth: PoseSeries
) -> tuple[IntArray, FloatArray, FloatArray]:
    """Position and absolute heading errors at the times inside the ground truth's coverage."""
    inside = (utime >= groundtruth.utime[0]) & (utime <= groundtruth.utime[-1])
    t = utime[inside]
    p = pose[inside]
    if t.size == 0:
        return t, np.zeros(0), np.zeros(0)
    truth = interpolate_poses(groundtruth, t)
    err = np.hypot(p[:, 0] - truth[:, 0], p[:, 1] - truth[:, 1])
    herr = np.abs(wrap_angle(p[:, 2] - truth[:, 2]))
    return t, err, herr


def _stats(prefix: str, err: FloatArray) -> dict[str, float]:
    """ATE statistics with evo's definitions (no alignment), or nothing for no frames."""
    if err.size == 0:
        return {}
    st = compute_statistics(err, what=f"{prefix} position errors")
    return {f"{prefix}_ate_{k}_m": float(st[k]) for k in ("rmse", "mean", "median", "max", "std")}


def replay_run(task: RunTask) -> dict[str, Any]:
    """The default run function: replay the task's session with its config and score it.

    The session and measurements are loaded once per worker process (:func:`load_inputs`) and reused
    by every run on them. Files are written only when the task asks for some (``task.outputs``).

    Raises:
        MissingInputError: the session has no ground truth to score against, or no measurements.
    """
    from relocalize.config import from_dict
    from relocalize.replay import ReplayConfig, replay, write_outputs

    session, measurements = load_inputs(task.root, task.session, task.measurements)
    if session.groundtruth is None:
        raise MissingInputError(f"session {session.name} under {task.root} has no ground truth to score")
    config = from_dict(ReplayConfig, {**task.config, "outputs": list(task.outputs), "progress": False})
    result = replay(session, measurements, config)
    if task.outputs and task.out_dir is not None:
        write_outputs(result, Path(task.out_dir), task.outputs)
    return error_metrics(
        result.online,
        session.groundtruth,
        smoothed=result.smoothed,
        start_utime=int(result.measurements.utime[0]) if len(result.measurements) else None,
        threshold_m=task.convergence_threshold_m,
    )


@functools.lru_cache(maxsize=2)
def load_inputs(root: str, session: str | None, measurements: str) -> tuple[Session, Measurements]:
    """A session and its measurements, read once per process (cached by root, session and source).

    Args:
        root: the NCLT-layout root.
        session: the session name, or None for the only one under root.
        measurements: ``"session"`` (the session's own ``measurements_<date>.csv``) or a file path.
    """
    from relocalize.io.csvfiles import read_measurements
    from relocalize.io.nclt import read_session

    s = read_session(root, session)
    if measurements == "session":
        if s.measurements is None:
            raise MissingInputError(f"session {s.name} under {root} has no measurements_{s.name}.csv")
        return s, s.measurements
    return s, read_measurements(measurements).measurements


# ------------------------------------------------------------------------------------------ executors


class Executor(Protocol):
    """Runs tasks and yields their rows as they finish (in any order), a bounded number in flight."""

    def map_unordered(self, run_fn: RunFunction, tasks: Iterable[RunTask]) -> Iterator[dict[str, str]]: ...

    def close(self) -> None: ...


def _stop(ex: Executor) -> None:
    """After a Ctrl-C: stop the runs in flight now (an executor's ``terminate``), else close it."""
    terminate = getattr(ex, "terminate", None)
    if callable(terminate):
        terminate()
    else:
        ex.close()


class SerialExecutor:
    """Runs every task in this process, in order."""

    def map_unordered(self, run_fn: RunFunction, tasks: Iterable[RunTask]) -> Iterator[dict[str, str]]:
        for task in tasks:
            yield execute_task(run_fn, task)

    def close(self) -> None:
        pass


def init_worker() -> None:
    """Worker start-up: one thread for every thread pool the worker may use; quiet logging; no Ctrl-C.

    The worker process belongs to the runner: its log records are dropped (a handler that does
    nothing keeps Python's last-resort stderr handler from interleaving them with the progress bar).
    A failed run's reason is in its row; replay that run alone to see its log. A Ctrl-C at the terminal
    goes to every process of the group; workers ignore it (the runner stops them), so none prints a
    traceback.
    """
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if hasattr(signal, "pthread_sigmask"):
        signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})  # blocked by _sigint_deferred
    logging.getLogger().addHandler(logging.NullHandler())
    os.environ.update(SINGLE_THREAD_ENV)
    torch = sys.modules.get("torch")
    if torch is not None:
        torch.set_num_threads(1)


@contextlib.contextmanager
def single_thread_environment() -> Iterator[None]:
    """Set the thread-pool variables while worker processes start (they read them at start-up)."""
    saved = {k: os.environ.get(k) for k in SINGLE_THREAD_ENV}
    os.environ.update(SINGLE_THREAD_ENV)
    try:
        yield
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


@contextlib.contextmanager
def _sigint_deferred() -> Iterator[None]:
    """Hold a Ctrl-C back while this thread starts a worker process, and deliver it afterwards.

    SIGINT is blocked in this thread while the block runs: a spawned process inherits the mask, so a
    Ctrl-C that reaches it while it imports its modules (before :func:`init_worker` ignores SIGINT)
    stays pending instead of printing a traceback. A KeyboardInterrupt is not raised half-way through
    a start either (the new worker would be left without its start-up data): it is raised when the
    block ends. Outside the main thread (where signal handlers cannot be set) this does nothing.
    """
    if threading.current_thread() is not threading.main_thread() or not hasattr(signal, "pthread_sigmask"):
        yield
        return
    received: list[int] = []
    previous = signal.signal(signal.SIGINT, lambda signum, _frame: received.append(signum))
    mask = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, mask)
        signal.signal(signal.SIGINT, previous)
        if received:
            if callable(previous):
                previous(signal.SIGINT, None)  # Python's default handler raises KeyboardInterrupt
            elif previous != signal.SIG_IGN:
                raise KeyboardInterrupt


def spawn_pool(workers: int) -> cf.ProcessPoolExecutor:
    """A pool of ``workers`` processes (``spawn`` context) set up by :func:`init_worker` (one thread,
    Ctrl-C ignored). Submit to it with :func:`submit`; after a Ctrl-C stop it with :func:`terminate_pool`
    (its workers ignore SIGINT, so ``shutdown`` would wait for their runs to end)."""
    ctx = multiprocessing.get_context("spawn")
    return cf.ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=init_worker)


def submit(pool: cf.ProcessPoolExecutor, fn: Callable[..., Any], *args: Any) -> cf.Future[Any]:
    """``pool.submit(fn, *args)`` with a Ctrl-C held back while it may start a worker process."""
    with _sigint_deferred():
        return pool.submit(fn, *args)


def terminate_pool(pool: cf.ProcessPoolExecutor) -> None:
    """Stop ``pool`` now: cancel its queued work and terminate its worker processes."""
    # The pool has no public way to stop work in progress; its worker processes are in _processes.
    workers = list(dict(getattr(pool, "_processes", None) or {}).values())
    pool.shutdown(wait=False, cancel_futures=True)
    for proc in workers:
        proc.terminate()
    for proc in workers:
        proc.join(timeout=10)


class LocalExecutor:
    """A process pool of ``workers`` processes (``spawn`` context), one thread each.

    Each worker lives for the whole sweep, so a run function's per-process caches (the loaded
    session) are reused across runs. A worker that dies (a crash in native code, the OOM killer)
    breaks the pool: the pool is restarted and the tasks that were in flight are re-run one at a time;
    the one that kills its worker again is recorded as failed.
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

    def _submit(self, pool: cf.ProcessPoolExecutor, run_fn: RunFunction, task: RunTask) -> cf.Future[Any]:
        return submit(pool, execute_task, run_fn, task)

    def map_unordered(self, run_fn: RunFunction, tasks: Iterable[RunTask]) -> Iterator[dict[str, str]]:
        self._env.enter_context(single_thread_environment())
        self._pool = self._new_pool(self.workers)
        try:
            yield from self._map(run_fn, tasks)
        except KeyboardInterrupt:
            self._terminate()  # the workers ignore SIGINT: stop them here, without waiting for their runs
            raise

    def _map(self, run_fn: RunFunction, tasks: Iterable[RunTask]) -> Iterator[dict[str, str]]:
        it = iter(tasks)
        pending: dict[cf.Future[dict[str, str]], RunTask] = {}
        exhausted = False
        while True:
            broken: list[RunTask] = []
            while not exhausted and len(pending) < self._in_flight:
                task = next(it, None)
                if task is None:
                    exhausted = True
                    break
                try:
                    assert self._pool is not None
                    pending[self._submit(self._pool, run_fn, task)] = task
                except cf.process.BrokenProcessPool:
                    broken.append(task)
                    break
            if not pending and not broken:
                return
            if not broken:
                done, _ = cf.wait(pending, return_when=cf.FIRST_COMPLETED)
                for fut in done:
                    task = pending.pop(fut)
                    try:
                        yield fut.result()
                    except cf.process.BrokenProcessPool:
                        broken.append(task)
            if broken:
                # The pool is unusable: keep what finished, re-run the rest one at a time.
                cf.wait(pending)
                for fut, task in pending.items():
                    if fut.exception() is None:
                        yield fut.result()
                    elif isinstance(fut.exception(), cf.process.BrokenProcessPool):
                        broken.append(task)
                    else:
                        fut.result()  # re-raise (KeyboardInterrupt from a run function)
                pending.clear()
                yield from self._isolate(run_fn, broken)

    def _isolate(self, run_fn: RunFunction, tasks: list[RunTask]) -> Iterator[dict[str, str]]:
        """After a worker died: run the suspects one by one in fresh single-worker pools."""
        logger.warning("a worker process died; re-running the %d runs in flight one at a time", len(tasks))
        assert self._pool is not None
        self._pool.shutdown(wait=False, cancel_futures=True)
        for task in sorted(tasks, key=lambda t: t.index):
            pool = self._pool = self._new_pool(1)
            try:
                yield self._submit(pool, run_fn, task).result()
            except cf.process.BrokenProcessPool:
                yield failed_row(task, "the worker process died during this run (crash or out of memory)")
            finally:
                pool.shutdown(wait=True)
        self._pool = self._new_pool(self.workers)

    def terminate(self) -> None:
        """Stop now (after a Ctrl-C): cancel the queued runs and terminate the workers; the runs in
        flight are lost, not recorded (a resumed sweep runs them again)."""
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


def make_executor(kind: str, *, workers: int, address: str | None = None) -> Executor:
    """``serial``, ``local`` (process pool) or ``ray``."""
    if kind == "serial":
        return SerialExecutor()
    if kind == "local":
        if address is not None:
            raise ConfigError("--address goes with --executor ray")
        return LocalExecutor(workers)
    if kind == "ray":
        from relocalize.experiments.ray_executor import RayExecutor

        return RayExecutor(workers=workers, address=address)
    raise ConfigError(f"unknown executor {kind!r}; expected local, ray or serial")


# --------------------------------------------------------------------------------------- the sweep


@dataclass(frozen=True)
class SweepSummary:
    """What a sweep did: counts, the table's path and the wall time of this invocation."""

    results: Path
    total: int
    skipped: int
    ran: int
    failed: int
    wall_s: float


def _normalised(doc: Mapping[str, Any]) -> dict[str, Any]:
    """A spec document as it reads back from TOML, without the outputs table (it changes no row)."""
    out = tomllib.loads(dumps_toml(doc))
    out.pop("outputs", None)
    return out


def _diff_keys(a: Mapping[str, Any], b: Mapping[str, Any], prefix: str = "") -> list[str]:
    keys = []
    for k in sorted(set(a) | set(b)):
        va, vb = a.get(k), b.get(k)
        if isinstance(va, Mapping) and isinstance(vb, Mapping):
            keys.extend(_diff_keys(va, vb, f"{prefix}{k}."))
        elif va != vb:
            keys.append(prefix + k)
    return keys


def prepare_out_dir(spec: SweepSpec, out_dir: Path, *, resume: bool) -> None:
    """Save the resolved spec beside the table, or check it against the saved one when resuming.

    Raises:
        ConfigError: results exist but ``resume`` is off, or the saved spec differs from this one.
    """
    spec_path = out_dir / SPEC_NAME
    results = out_dir / RESULTS_NAME
    if spec_path.exists() or results.exists():
        if not resume:
            raise ConfigError(
                f"{out_dir} already holds a sweep; pass --resume to continue it or choose another --out"
            )
        if not spec_path.exists():
            raise ConfigError(
                f"{out_dir}: {RESULTS_NAME} exists without {SPEC_NAME}; cannot check it is this sweep's"
            )
        try:
            saved = tomllib.loads(spec_path.read_text(encoding="utf-8"))
        except tomllib.TOMLDecodeError as e:
            raise ConfigError(f"{spec_path}: not valid TOML: {e}") from None
        saved.pop("outputs", None)
        new = _normalised(spec.document)
        if saved != new:
            keys = _diff_keys(saved, new)
            raise ConfigError(
                f"{out_dir} holds results of a different sweep spec (differs in {', '.join(keys)}); "
                "resume with the same spec or choose another --out"
            )
    out_dir.mkdir(parents=True, exist_ok=True)
    write_text_atomic(spec_path, dumps_toml(spec.document))


def _progress(total: int, initial: int, enabled: bool) -> Any:
    if not enabled:
        return None
    from tqdm import tqdm

    return tqdm(total=total, initial=initial, unit="run", desc="sweep", dynamic_ncols=True, smoothing=0.05)


def _needs_run(task: RunTask, done: set[str]) -> bool:
    """Not yet recorded, or recorded but asked for files it has not written (outputs added on resume)."""
    if task.run_id not in done:
        return True
    return bool(task.outputs) and task.out_dir is not None and not Path(task.out_dir).is_dir()


def run_sweep(
    spec: SweepSpec,
    out_dir: str | Path,
    *,
    executor: Executor | None = None,
    run_fn: RunFunction | None = None,
    resume: bool = False,
    config_cls: type[Any] | None = None,
    progress: bool = False,
    on_row: Callable[[Mapping[str, str]], None] | None = None,
) -> SweepSummary:
    """Run every task of ``spec`` not yet in ``out_dir``'s table and append their rows.

    Args:
        spec: the validated sweep spec.
        out_dir: the sweep's folder (``results.csv``, ``sweep.toml``, ``runs/<id>/`` for chosen runs).
        executor: where tasks run; default a 1-worker :class:`LocalExecutor`.
        run_fn: task → metrics; default :func:`replay_run`.
        resume: continue a sweep in ``out_dir`` (same spec only), skipping finished runs; a finished
            run newly named in ``[outputs] runs`` is replayed once more to write its files (not its row).
        config_cls: the replay config schema used to expand tasks (default ReplayConfig).
        progress: show a tqdm bar (runs done, failures, ETA) on stderr.
        on_row: called with every new row after it is written.

    Returns:
        counts of this invocation.
    """
    out = Path(out_dir)
    prepare_out_dir(spec, out, resume=resume)
    if run_fn is None:
        run_fn = replay_run
    ex = executor if executor is not None else LocalExecutor(1)
    columns = table_columns(spec.axis_names)
    total = spec.total_runs()
    store, done = ResultStore.open(out / RESULTS_NAME, columns)
    if done:
        logger.info("resuming: %d runs already recorded in %s", len(done), store.path)
    pending = (t for t in expand(spec, config_cls=config_cls, out_dir=out) if _needs_run(t, done))
    bar = _progress(total, len(done), progress)
    ran = failed = 0
    t0 = time.perf_counter()
    try:
        for row in ex.map_unordered(run_fn, pending):
            if row["run_id"] in done:
                continue  # a recorded run re-run only to write its files (its row is already there)
            store.append(row)
            ran += 1
            if row["status"] != STATUS_OK:
                failed += 1
                logger.info("run %s failed: %s", row["run_id"], row["failure"])
            if bar is not None:
                bar.update(1)
                bar.set_postfix(failed=failed, refresh=False)
            if on_row is not None:
                on_row(row)
    except KeyboardInterrupt:
        # Workers ignore SIGINT: without this the pool would wait for every run in flight to end.
        _stop(ex)
        raise
    finally:
        if bar is not None:
            bar.close()
        ex.close()
        store.close()
    return SweepSummary(
        results=store.path,
        total=total,
        skipped=len(done),
        ran=ran,
        failed=failed,
        wall_s=time.perf_counter() - t0,
    )
