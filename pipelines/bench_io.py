"""Benchmark of the NCLT log reader: a 400,000-row ``odometry_mu_100hz.csv`` + ``odometry_cov_100hz.csv``.

Two covariance files are timed:

- *project*: what ``relocalize.io.nclt.write_session`` writes for a per-step stream (planar block dense,
  z/roll/pitch tiny constants, the rest zeros);
- *dense*: every one of the 21 entries a 17-significant-digit number, growing (a cumulative covariance
  as NCLT presumably ships it), so the reader also detects it and differences it into step noise.

Each read is the whole path: parse both files, validate (field counts, numbers, finiteness, increasing
utime, symmetric PSD), detect cumulative/per-step, project and floor. Best of ``--repeat`` runs.

    .venv/bin/python pipelines/bench_io.py [--rows 400000] [--repeat 3]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, fields
from pathlib import Path

import numpy as np

from relocalize.config import from_dict, resolve, to_dict
from relocalize.geometry import wrap_angle
from relocalize.io.atomic import write_text_atomic
from relocalize.io.nclt import read_odometry_100hz, write_session
from relocalize.io.nclt_layout import ODOMETRY_100HZ, ODOMETRY_COV_100HZ, TRIU6_COLS, TRIU6_ROWS
from relocalize.provenance import write_run_record
from relocalize.types import Odometry, Session


@dataclass(frozen=True)
class BenchIoConfig:
    """The benchmark's size (``--set`` keys; the flags set the same). ``out``: where ``results.json``,
    ``config.toml`` and ``machine.json`` go."""

    out: str = "out/bench_io"
    rows: int = 400_000
    repeat: int = 3
    seed: int = 0


def make_session(rows: int, seed: int) -> Session:
    """A 100 Hz absolute odometry stream of ``rows`` poses with per-step covariances that vary with speed."""
    rng = np.random.default_rng(seed)
    utime = 1_326_030_975_726_043 + np.cumsum(rng.integers(8_000, 12_000, rows)).astype(np.int64)
    speed = np.abs(1.0 + 0.3 * np.sin(np.arange(rows) / 500.0)) * 0.01
    heading = np.cumsum(rng.normal(0, 2e-3, rows)) + 0.3
    start = np.array([76.0, 108.0])
    xy = start + np.cumsum(np.stack([speed * np.cos(heading), speed * np.sin(heading)], 1), axis=0)
    pose = np.column_stack([xy, wrap_angle(heading)])
    step = np.zeros((rows, 3, 3))
    step[:, 0, 0] = (0.05 * speed) ** 2
    step[:, 1, 1] = (0.02 * speed) ** 2
    step[:, 2, 2] = (0.01 * speed) ** 2
    step[:, 0, 2] = step[:, 2, 0] = 0.3 * np.sqrt(step[:, 0, 0] * step[:, 2, 2])
    step[0] = 0.0
    return Session("bench", "NED", {"odometry_100hz": Odometry(utime, pose, "absolute", step, "per-step")})


def write_dense_cumulative(path: Path, utime: np.ndarray, seed: int) -> None:
    """A growing, dense 6×6 covariance per row: Σₖ = A + k·B (every entry non-zero)."""
    rng = np.random.default_rng(seed)
    a = rng.normal(size=(6, 6))
    b = rng.normal(size=(6, 6))
    base = a @ a.T * 1e-6 + np.eye(6) * 1e-6
    growth = b @ b.T * 1e-9 + np.eye(6) * 1e-9
    triu_base, triu_growth = base[TRIU6_ROWS, TRIU6_COLS], growth[TRIU6_ROWS, TRIU6_COLS]
    with path.open("w") as f:
        for k in range(utime.size):
            row = triu_base + k * triu_growth
            f.write(f"{int(utime[k])}," + ",".join(f"{v:.17g}" for v in row) + "\n")


def _best(fn: Callable[[], object], repeat: int) -> tuple[float, float]:
    """Best wall-clock and best CPU (process) time of ``repeat`` calls, in seconds. On a shared machine
    the CPU time is the figure that does not depend on what else runs."""
    wall, cpu = [], []
    for _ in range(repeat):
        t, c = time.perf_counter(), time.process_time()
        fn()
        wall.append(time.perf_counter() - t)
        cpu.append(time.process_time() - c)
    return min(wall), min(cpu)


def measure(config: BenchIoConfig) -> dict[str, float]:
    """Write the files, time the reads; returns seconds and sizes."""
    session = make_session(config.rows, config.seed)
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        t = time.perf_counter()
        write_session(root, session)
        write_s = time.perf_counter() - t
        folder = root / "sensor_data" / "bench"
        mu, cov = folder / ODOMETRY_100HZ, folder / ODOMETRY_COV_100HZ
        sizes = mu.stat().st_size + cov.stat().st_size
        read_s, read_cpu = _best(lambda: read_odometry_100hz(mu, cov), config.repeat)
        odo, _ = read_odometry_100hz(mu, cov)
        if not np.array_equal(odo.pose, session.odometry["odometry_100hz"].pose):
            raise SystemExit("benchmark: the poses read back differ from those written")
        dense = folder / "dense_cov.csv"
        write_dense_cumulative(dense, session.odometry["odometry_100hz"].utime, config.seed)
        dense_size = mu.stat().st_size + dense.stat().st_size
        dense_s, dense_cpu = _best(lambda: read_odometry_100hz(mu, dense), config.repeat)
        odo_dense, _ = read_odometry_100hz(mu, dense)
        if odo_dense.covariance_source != "cumulative":
            raise SystemExit("benchmark: the dense growing covariance was not detected as cumulative")
    return {
        "rows": float(config.rows),
        "write_s": write_s,
        "read_project_s": read_s,
        "read_project_cpu_s": read_cpu,
        "project_mb": sizes / 1e6,
        "read_dense_s": dense_s,
        "read_dense_cpu_s": dense_cpu,
        "dense_mb": dense_size / 1e6,
    }


def run(cfg: BenchIoConfig) -> Path:
    """Measure, print the figures and write them to ``OUT/results.json``; returns the folder."""
    out = Path(cfg.out)
    write_run_record(out, to_dict(cfg))
    r = measure(cfg)
    write_text_atomic(out / "results.json", json.dumps(r, indent=2) + "\n")
    print(f"python {platform.python_version()}, numpy {np.__version__}, {int(r['rows'])} rows")
    print(f"write_session (mu + cov): {r['write_s']:.2f} s wall")
    print(
        f"read, project-written cov ({r['project_mb']:.0f} MB): {r['read_project_s']:.2f} s wall, "
        f"{r['read_project_cpu_s']:.2f} s CPU"
    )
    print(
        f"read, dense cumulative cov ({r['dense_mb']:.0f} MB): {r['read_dense_s']:.2f} s wall, "
        f"{r['read_dense_cpu_s']:.2f} s CPU"
    )
    print(f"load average during the run: {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
    return out


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    parser.add_argument("--out", help=f"output folder (default {BenchIoConfig.out})")
    parser.add_argument("--rows", type=int, help=f"default {BenchIoConfig.rows}")
    parser.add_argument("--repeat", type=int, help=f"default {BenchIoConfig.repeat}")
    parser.add_argument("--seed", type=int, help=f"default {BenchIoConfig.seed}")
    parser.add_argument("--set", action="append", default=[], dest="overrides", metavar="KEY=VALUE")
    args = parser.parse_args(argv)
    keys = {f.name for f in fields(BenchIoConfig)}
    flags = {k: v for k, v in vars(args).items() if k in keys and v is not None}
    run(from_dict(BenchIoConfig, flags, base=resolve(BenchIoConfig, overrides=args.overrides)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
