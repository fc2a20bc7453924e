"""Sweep runner: the sweep's result table, its schema, resuming, and the executor factory.

:func:`run_sweep` streams the tasks of a :class:`~relocalize.experiments.sweep.SweepSpec` through an
executor (:mod:`relocalize.experiments.executors`) and appends one row per finished run to
``OUT/results.csv`` (:class:`~relocalize.experiments.results.ResultStore`: append, flush and fsync per
row; the header once). The resolved spec is saved beside it as ``OUT/sweep.toml``; a later ``resume``
with a different spec is refused (a result table is reused only for the spec that made it). A run that
raises is recorded with its reason and the sweep goes on; a crash or Ctrl-C loses at most the runs in
flight, and a partial last line left by a crash is detected and dropped on resume (a header cut before
its end, with no row yet, is written again; any other header that is not this sweep's is refused).
Worker processes ignore SIGINT: on a Ctrl-C the runner stops them (no worker prints a traceback).

The runner is generic over a *run function* (task → metric values of its row, :data:`RunFunction`); the
default one replays a session (:func:`relocalize.experiments.scoring.replay_run`). Run functions must be
importable module-level callables, since worker processes receive them by reference.

:func:`read_results` reads the table back with typed cells (the axis columns typed by the spec saved
beside it), so that no caller re-parses a cell.
"""

from __future__ import annotations

import csv
import functools
import logging
import time
import tomllib
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from relocalize.config import dumps_toml
from relocalize.errors import ConfigError, InputFormatError, MissingInputError
from relocalize.experiments.executors import Executor, Job, LocalExecutor, SerialExecutor
from relocalize.experiments.results import Cell, ResultStore, TableSchema, read_table, typed
from relocalize.experiments.scoring import replay_run
from relocalize.experiments.sweep import RunTask, SweepSpec, expand
from relocalize.io.atomic import write_text_atomic

logger = logging.getLogger(__name__)

RESULTS_NAME = "results.csv"
SPEC_NAME = "sweep.toml"

#: Signature of the function a runner applies to each task: task → metric values of its row.
RunFunction = Callable[[RunTask], Mapping[str, Any]]

#: Metric columns of the result table, in order, with their types. A run function returns any subset.
METRIC_TYPES: Mapping[str, type[Any]] = {
    "frames": int,
    "online_ate_rmse_m": float,
    "online_ate_mean_m": float,
    "online_ate_median_m": float,
    "online_ate_max_m": float,
    "online_ate_std_m": float,
    "smoothed_ate_rmse_m": float,
    "smoothed_ate_mean_m": float,
    "smoothed_ate_median_m": float,
    "smoothed_ate_max_m": float,
    "smoothed_ate_std_m": float,
    "final_error_m": float,
    "final_heading_error_deg": float,
    "converged": bool,
    "convergence_time_s": float,
}
METRIC_COLUMNS: tuple[str, ...] = tuple(METRIC_TYPES)
STATUS_OK = "ok"
STATUS_FAILED = "failed"

#: A row of the result table: column → typed cell.
Row = dict[str, Cell]


def table_columns(axis_names: Sequence[str]) -> tuple[str, ...]:
    """Header of the result table for a sweep with these axes."""
    return ("run_id", "session", *axis_names, "status", *METRIC_COLUMNS, "failure")


def results_schema(axes: Mapping[str, type[Any]]) -> TableSchema:
    """The result table's columns and types for a sweep whose axes (in order) hold these types."""
    return TableSchema({"run_id": str, "session": str, **axes, "status": str, **METRIC_TYPES, "failure": str})


def axis_types(axes: Mapping[str, Any], prefix: str = "") -> dict[str, type[Any]]:
    """The cell type of each axis of a spec document's ``[axes]`` table (flat or nested names).

    A list of booleans is ``bool``, of integers ``int``, of numbers ``float``; a range is ``int`` when
    its start, stop and step are integers, else ``float``; anything else (strings, lists, mixed) ``str``.
    """
    out: dict[str, type[Any]] = {}
    for key, value in axes.items():
        name = prefix + key
        if isinstance(value, list):
            out[name] = _values_type(value)
        elif isinstance(value, Mapping) and ("start" in value or "stop" in value):
            ends = [value.get(k) for k in ("start", "stop", "step")]
            out[name] = int if all(isinstance(v, int) and not isinstance(v, bool) for v in ends) else float
        elif isinstance(value, Mapping):
            out.update(axis_types(value, name + "."))
    return out


def _values_type(values: Sequence[Any]) -> type[Any]:
    if all(isinstance(v, bool) for v in values):
        return bool
    if any(isinstance(v, bool) for v in values):
        return str
    if all(isinstance(v, int) for v in values):
        return int
    if all(isinstance(v, (int, float)) for v in values):
        return float
    return str


def spec_schema(spec: SweepSpec) -> TableSchema:
    """The result table's schema for ``spec`` (axes in the spec's order)."""
    types = axis_types(dict(spec.document.get("axes", {})))
    return results_schema({name: types.get(name, str) for name in spec.axis_names})


# ------------------------------------------------------------------------------------------ one run


def _task_cells(task: RunTask, schema: TableSchema) -> Row:
    row: Row = {"run_id": task.run_id, "session": task.session}
    row.update({name: typed(v, schema.types[name], name) for name, v in task.varied})
    return row


def sweep_row(run_fn: RunFunction, schema: TableSchema, task: RunTask) -> Row:
    """Run one task and return its typed row; raises what the run function raises.

    Raises:
        ConfigError: the run function returned a metric the table has no column for, or a value that
            does not fit its column.
    """
    metrics = run_fn(task)
    unknown = sorted(set(metrics) - set(METRIC_COLUMNS))
    if unknown:
        raise ConfigError(f"run function returned unknown metric {unknown[0]!r}")
    cells = {k: typed(metrics.get(k), METRIC_TYPES[k], k) for k in METRIC_COLUMNS}
    return {**_task_cells(task, schema), "status": STATUS_OK, **cells, "failure": None}


def failed_row(schema: TableSchema, task: RunTask, reason: str) -> Row:
    """The row of a run that failed: its reason, no metrics."""
    row = _task_cells(task, schema)
    return {**row, "status": STATUS_FAILED, **dict.fromkeys(METRIC_COLUMNS), "failure": reason}


def sweep_job(run_fn: RunFunction, schema: TableSchema) -> Job[RunTask, Row]:
    """The executor job of a sweep: a task's row, or its failure row."""
    return Job(run=functools.partial(sweep_row, run_fn, schema), failed=functools.partial(failed_row, schema))


# --------------------------------------------------------------------------------------- the table


def read_results(path: str | Path) -> Iterator[Row]:
    """Stream the rows of a sweep's result table with typed cells (the paired reader of
    :func:`run_sweep`'s table): bool, int, float, str, or None for an empty cell; an axis column has
    the type of its values in the spec saved beside the table (``sweep.toml``), a list axis is ``str``.

    Raises:
        MissingInputError: no ``sweep.toml`` beside the table.
        InputFormatError: a header that is not the spec's, a row of the wrong width, a cell of the wrong
            type.
    """
    p = Path(path)
    spec_path = p.parent / SPEC_NAME
    if not spec_path.is_file():
        raise MissingInputError(f"{p}: no {SPEC_NAME} beside it (the spec gives the axis columns' types)")
    try:
        types = axis_types(tomllib.loads(spec_path.read_text(encoding="utf-8")).get("axes", {}))
    except tomllib.TOMLDecodeError as e:
        raise InputFormatError(spec_path, f"not valid TOML: {e}") from None
    with p.open(encoding="utf-8", newline="") as f:
        header = next(csv.reader(f), [])
    end = header.index("status") if "status" in header else len(header)
    axes = header[2:end]
    missing = [a for a in axes if a not in types]
    if missing:
        raise InputFormatError(p, f"column {missing[0]} is not an axis of {spec_path}", line=1)
    yield from read_table(p, results_schema({a: types[a] for a in axes}), owner="sweep")


# ------------------------------------------------------------------------------------------ executors


def make_executor(kind: str, *, workers: int, address: str | None = None) -> Executor:
    """``serial``, ``local`` (process pool) or ``ray`` (imported only when asked for).

    This factory sits above :mod:`~relocalize.experiments.executors` and
    :mod:`~relocalize.experiments.ray_executor`, which imports the former: neither imports it.
    """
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
    on_row: Callable[[Mapping[str, Cell]], None] | None = None,
) -> SweepSummary:
    """Run every task of ``spec`` not yet in ``out_dir``'s table and append their rows.

    Args:
        spec: the validated sweep spec.
        out_dir: the sweep's folder (``results.csv``, ``sweep.toml``, ``runs/<id>/`` for chosen runs).
        executor: where tasks run; default a 1-worker :class:`LocalExecutor`.
        run_fn: task → metrics; default :func:`~relocalize.experiments.scoring.replay_run`.
        resume: continue a sweep in ``out_dir`` (same spec only), skipping finished runs; a finished
            run newly named in ``[outputs] runs`` is replayed once more to write its files (not its row).
        config_cls: the replay config schema used to expand tasks (default ReplayConfig).
        progress: show a tqdm bar (runs done, failures, ETA) on stderr.
        on_row: called with every new (typed) row after it is written.

    Returns:
        counts of this invocation.
    """
    out = Path(out_dir)
    prepare_out_dir(spec, out, resume=resume)
    job = sweep_job(run_fn if run_fn is not None else replay_run, spec_schema(spec))
    ex = executor if executor is not None else LocalExecutor(1)
    columns = table_columns(spec.axis_names)
    total = spec.total_runs()
    store, done = ResultStore.open(out / RESULTS_NAME, columns, owner="sweep")
    if done:
        logger.info("resuming: %d runs already recorded in %s", len(done), store.path)
    pending = (t for t in expand(spec, config_cls=config_cls, out_dir=out) if _needs_run(t, done))
    bar = _progress(total, len(done), progress)
    ran = failed = 0
    t0 = time.perf_counter()
    try:
        for row in ex.map_unordered(job, pending):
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
        ex.terminate()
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
