"""Benchmark of the odometry accumulator: increments per second, and the ratio to a GTSAM loop.

Times ``relocalize.odometry.accumulate`` on a synthetic 100 Hz stream of 400,000 increments with sharp
turns and anisotropic covariances, cut into 20,000 intervals at query times that fall between odometry
rows (so every interval end is a split). The reference is the straightforward sequential implementation:
``gtsam.Pose2.compose`` with its H1/H2 Jacobians, one Python iteration per increment, on the same data;
both are timed in the same run and their results compared.

    .venv/bin/python pipelines/bench_odometry.py [--increments 400000] [--intervals 20000] [--repeat 5]
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import platform
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, fields
from pathlib import Path

import numpy as np

from relocalize.config import from_dict, resolve, to_dict
from relocalize.io.atomic import write_text_atomic
from relocalize.odometry import AccumulatorConfig, OdometryNoiseConfig, RelativePoses, accumulate
from relocalize.provenance import write_run_record
from relocalize.types import FloatArray, IntArray, Odometry


@dataclass(frozen=True)
class BenchConfig:
    """The benchmark's size (``--set`` keys; the flags set the same). ``out``: where ``results.json``,
    ``config.toml`` and ``machine.json`` go."""

    out: str = "out/bench_odometry"
    increments: int = 400_000
    intervals: int = 20_000
    repeat: int = 5
    loop_increments: int = 400_000
    seed: int = 0


def make_stream(n: int, seed: int) -> Odometry:
    """A 100 Hz relative stream of ``n`` increments (row 0 unused), 1 m/s with sharp turns."""
    rng = np.random.default_rng(seed)
    utime = np.arange(n + 1, dtype=np.int64) * 10_000
    inc = np.c_[rng.normal(0.01, 0.002, n + 1), rng.normal(0.0, 0.001, n + 1), rng.normal(0.0, 0.02, n + 1)]
    a = rng.normal(size=(n + 1, 3, 3)) * 1e-3
    return Odometry(utime, inc, "relative", a @ np.swapaxes(a, 1, 2), "per-step")


def make_queries(odometry: Odometry, k: int, seed: int) -> IntArray:
    """k + 1 query times, between odometry rows, spanning the stream."""
    rng = np.random.default_rng(seed + 1)
    t = odometry.utime
    inner = np.unique(rng.integers(t[0] + 1, t[-1], 4 * k))
    inner = inner[inner % 10_000 != 0]
    picked = np.sort(rng.choice(inner, k - 1, replace=False))
    return np.concatenate([[t[0]], picked, [t[-1]]]).astype(np.int64)


def gtsam_loop(odometry: Odometry, utime: IntArray, limit: int) -> tuple[FloatArray, FloatArray, int]:
    """Sequential reference on the first ``limit`` increments: gtsam compose + Jacobians per increment.

    Returns the relative poses and covariances of the intervals it completed, and the increments used.
    Splits are done as the accumulator documents (geodesic part, proportional covariance).
    """
    import gtsam

    assert odometry.step_covariance is not None
    t, inc, cov = odometry.utime, odometry.pose, odometry.step_covariance
    deltas, covs = [], []
    pose, sigma = gtsam.Pose2(), np.zeros((3, 3))
    h1, h2 = np.zeros((3, 3), order="F"), np.zeros((3, 3), order="F")
    j, used = 1, 0
    for k in range(1, min(limit, len(t) - 1) + 1):
        step = gtsam.Pose2(*inc[k])
        ends = []
        while j < len(utime) and utime[j] <= t[k]:
            ends.append(int(utime[j]))
            j += 1
        if not ends:
            pose = pose.compose(step, h1, h2)
            sigma = h1 @ sigma @ h1.T + h2 @ cov[k] @ h2.T
        else:
            log = gtsam.Pose2.Logmap(step)
            span = float(t[k] - t[k - 1])
            bounds = sorted({int(t[k - 1]), *ends, int(t[k])})
            for a, b in itertools.pairwise(bounds):
                f = (b - a) / span
                pose = pose.compose(gtsam.Pose2.Expmap(f * log), h1, h2)
                sigma = h1 @ sigma @ h1.T + h2 @ (f * cov[k]) @ h2.T
                if b in ends:
                    deltas.append([pose.x(), pose.y(), pose.theta()])
                    covs.append(sigma)
                    pose, sigma = gtsam.Pose2(), np.zeros((3, 3))
        used = k
    return np.array(deltas), np.array(covs), used


@dataclass(frozen=True)
class Timing:
    """Best wall-clock and best process (CPU) time of repeated calls, in seconds."""

    wall_s: float
    cpu_s: float
    median_wall_s: float


def _time(fn: Callable[[], object], repeat: int) -> Timing:
    fn()  # warm-up
    wall, cpu = [], []
    for _ in range(repeat):
        w0, c0 = time.perf_counter(), time.process_time()
        fn()
        cpu.append(time.process_time() - c0)
        wall.append(time.perf_counter() - w0)
    return Timing(min(wall), min(cpu), float(np.median(wall)))


def measure(config: BenchConfig) -> dict[str, float]:
    """Time the accumulator and the gtsam loop on the same stream; returns the figures."""
    odo = make_stream(config.increments, config.seed)
    q = make_queries(odo, config.intervals, config.seed)
    # No floors, so that the covariances can be compared with the loop's (floors cost nothing extra).
    acc = AccumulatorConfig(noise=OdometryNoiseConfig(min_position_sigma_m=0.0, min_heading_sigma_rad=0.0))
    result: RelativePoses = accumulate(odo, q, acc)
    logged = _time(lambda: accumulate(odo, q, acc), config.repeat)
    # The same stream without a covariance: the configured noise model (as for the NCLT and nav2 fixtures).
    bare = Odometry(odo.utime, odo.pose, "relative", None, "missing")
    model = _time(lambda: accumulate(bare, q, acc), config.repeat)
    w0, c0 = time.perf_counter(), time.process_time()
    deltas, covs, used = gtsam_loop(odo, q, config.loop_increments)
    loop_cpu = time.process_time() - c0
    loop_wall = time.perf_counter() - w0
    n = len(deltas)
    err_mean = float(np.max(np.abs(deltas - result.delta[:n]))) if n else float("nan")
    raw = result.covariance[:n]
    err_cov = float(np.max(np.abs(covs - raw) / np.maximum(np.abs(raw), 1e-12))) if n else float("nan")
    inc = float(config.increments)
    return {
        "increments": inc,
        "intervals": float(len(result)),
        "accumulate_best_s": logged.wall_s,
        "accumulate_median_s": logged.median_wall_s,
        "accumulate_cpu_s": logged.cpu_s,
        "increments_per_s": inc / logged.wall_s,
        "increments_per_cpu_s": inc / logged.cpu_s,
        "model_best_s": model.wall_s,
        "model_increments_per_s": inc / model.wall_s,
        "model_increments_per_cpu_s": inc / model.cpu_s,
        "gtsam_loop_increments": float(used),
        "gtsam_loop_s": loop_wall,
        "gtsam_loop_increments_per_s": used / loop_wall,
        "gtsam_loop_increments_per_cpu_s": used / loop_cpu,
        "speedup": (inc / logged.wall_s) / (used / loop_wall),
        "speedup_cpu": (inc / logged.cpu_s) / (used / loop_cpu),
        "max_abs_mean_difference": err_mean,
        "max_rel_covariance_difference": err_cov,
    }


def run(cfg: BenchConfig) -> Path:
    """Measure, print the figures and write them to ``OUT/results.json``; returns the folder."""
    out = Path(cfg.out)
    write_run_record(out, to_dict(cfg))
    load_before = os.getloadavg()[0]
    r = measure(cfg)
    write_text_atomic(out / "results.json", json.dumps(r, indent=2) + "\n")
    print(
        f"python {platform.python_version()}, numpy {np.__version__}; load average "
        f"{load_before:.1f} → {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores "
        "(per CPU-second figures are less sensitive to a busy machine)"
    )
    print(
        f"accumulate: {int(r['increments'])} increments into {int(r['intervals'])} intervals in "
        f"{r['accumulate_best_s'] * 1e3:.1f} ms (best of {cfg.repeat}; median "
        f"{r['accumulate_median_s'] * 1e3:.1f} ms) = {r['increments_per_s'] / 1e6:.2f} M increments/s "
        f"({r['increments_per_cpu_s'] / 1e6:.2f} M per CPU-second)"
    )
    print(
        f"accumulate with the noise model (no log covariance): {r['model_best_s'] * 1e3:.1f} ms = "
        f"{r['model_increments_per_s'] / 1e6:.2f} M increments/s "
        f"({r['model_increments_per_cpu_s'] / 1e6:.2f} M per CPU-second)"
    )
    print(
        f"gtsam loop: {int(r['gtsam_loop_increments'])} increments in {r['gtsam_loop_s']:.2f} s = "
        f"{r['gtsam_loop_increments_per_s'] / 1e3:.1f} k increments/s "
        f"({r['gtsam_loop_increments_per_cpu_s'] / 1e3:.1f} k per CPU-second); accumulate is "
        f"{r['speedup']:.0f}x faster ({r['speedup_cpu']:.0f}x in CPU time)"
    )
    print(
        f"agreement: max |Δ mean| {r['max_abs_mean_difference']:.1e}, "
        f"max relative covariance difference {r['max_rel_covariance_difference']:.1e}"
    )
    return out


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--out", help=f"output folder (default {BenchConfig.out})")
    parser.add_argument("--increments", type=int, help=f"default {BenchConfig.increments}")
    parser.add_argument("--intervals", type=int, help=f"default {BenchConfig.intervals}")
    parser.add_argument("--repeat", type=int, help=f"default {BenchConfig.repeat}")
    parser.add_argument("--loop-increments", type=int, help=f"default {BenchConfig.loop_increments}")
    parser.add_argument("--seed", type=int, help=f"default {BenchConfig.seed}")
    parser.add_argument("--set", action="append", default=[], dest="overrides", metavar="KEY=VALUE")
    args = parser.parse_args(argv)
    keys = {f.name for f in fields(BenchConfig)}
    flags = {k: v for k, v in vars(args).items() if k in keys and v is not None}
    run(from_dict(BenchConfig, flags, base=resolve(BenchConfig, overrides=args.overrides)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
