"""Start-up benchmark: whole-process times of the command line against plain baselines, same run.

- ``relocalize --help`` against ``python -c "import numpy"`` (target: ≤ 3×);
- ``relocalize replay data/sample --outputs tum`` against a straightforward PoseNet++-style loop script
  on the same log (one gtsam compose per odometry increment, covariances summed, plain iSAM2, the full
  estimate read back every frame — the loop of pipelines/bench_backend.py — then the TUM file written;
  target: ≤ 0.35×).

Each command runs ``--repeat`` times (default 5), interleaved, and the median wall time is reported.
Writes ``OUT/results.json``, ``config.toml`` and ``machine.json``.

Usage::

    .venv/bin/python pipelines/bench_startup.py [--out out/bench_startup] [--repeat 5]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from dataclasses import dataclass, fields
from pathlib import Path

from relocalize.config import from_dict, resolve, to_dict
from relocalize.io.atomic import write_text_atomic
from relocalize.provenance import machine_line, write_run_record

REPO = Path(__file__).resolve().parents[1]

# The baseline loop, run as its own process (it imports what it needs, as a user's script would).
LOOP_SCRIPT = """
import sys
import gtsam
import numpy as np
from gtsam.symbol_shorthand import X
from relocalize.io.nclt import read_session

root, out = sys.argv[1], sys.argv[2]
session = read_session(root)
odo = session.primary_odometry()
m = session.measurements
step_cov = odo.step_covariance
isam = gtsam.ISAM2()
step = 0
poses = []
last = gtsam.Pose2()
for k in range(len(m)):
    graph = gtsam.NonlinearFactorGraph()
    values = gtsam.Values()
    mk = m.pose[k]
    if k == 0:
        noise = gtsam.noiseModel.Gaussian.Covariance(m.covariance[0] * 4.0)
        graph.add(gtsam.PriorFactorPose2(X(0), gtsam.Pose2(*mk), noise))
        while odo.utime[step] < m.utime[0]:
            step += 1
        values.insert(X(0), gtsam.Pose2(*mk))
    else:
        delta = gtsam.Pose2()
        cov = np.zeros((3, 3))
        while step < len(odo) and odo.utime[step] <= m.utime[k]:
            if odo.utime[step] > m.utime[k - 1] and step > 0:
                inc = gtsam.Pose2(*odo.pose[step - 1]).between(gtsam.Pose2(*odo.pose[step]))
                delta = delta.compose(inc)
                cov = cov + step_cov[step]
            step += 1
        cov = cov + np.eye(3) * 1e-9
        graph.add(gtsam.BetweenFactorPose2(X(k - 1), X(k), delta, gtsam.noiseModel.Gaussian.Covariance(cov)))
        values.insert(X(k), last.compose(delta))
    noise = gtsam.noiseModel.Gaussian.Covariance(m.covariance[k])
    graph.add(gtsam.PriorFactorPose2(X(k), gtsam.Pose2(*mk), noise))
    isam.update(graph, values)
    estimate = isam.calculateEstimate()
    last = estimate.atPose2(X(k))
    isam.marginalCovariance(X(k))
    poses.append((m.utime[k], last.x(), last.y(), last.theta()))
with open(out, "w") as f:
    for utime, x, y, theta in poses:
        f.write(f"{utime / 1e6:.6f} {x:.6f} {y:.6f} 0 0 0 {np.sin(theta / 2):.9f} {np.cos(theta / 2):.9f}\\n")
"""


@dataclass(frozen=True)
class BenchStartupConfig:
    """``out``: where ``results.json``, ``config.toml`` and ``machine.json`` go; ``log``: the log replayed
    (relative to the repository); ``repeat``: runs of each command (the median is reported)."""

    out: str = "out/bench_startup"
    log: str = "data/sample"
    repeat: int = 5


def _relocalize() -> list[str]:
    script = Path(sys.executable).parent / "relocalize"
    return [str(script)] if script.is_file() else [sys.executable, "-m", "relocalize.cli"]


def _wall(argv: list[str]) -> float:
    t0 = time.perf_counter()
    done = subprocess.run(
        argv, cwd=REPO, capture_output=True, text=True, env={**os.environ, "PYTHONWARNINGS": "ignore"}
    )
    wall = time.perf_counter() - t0
    if done.returncode != 0:
        raise RuntimeError(f"{' '.join(argv)} exited {done.returncode}: {done.stderr[-2000:]}")
    return wall


def measure(cfg: BenchStartupConfig, work: Path) -> dict[str, object]:
    """Median whole-process wall times (s) of each command, interleaved run by run."""
    log = str(REPO / cfg.log)
    script = work / "posenetpp_loop.py"
    script.write_text(LOOP_SCRIPT, encoding="utf-8")
    commands = {
        "import_numpy": [sys.executable, "-c", "import numpy"],
        "relocalize_help": [*_relocalize(), "--help"],
        "relocalize_replay_help": [*_relocalize(), "replay", "--help"],
        "replay_tum": [*_relocalize(), "-q", "replay", log, "--outputs", "tum", "--no-progress", "--out"],
        "posenetpp_loop": [sys.executable, str(script), log],
    }
    times: dict[str, list[float]] = {name: [] for name in commands}
    for i in range(cfg.repeat):
        for name, argv in commands.items():
            if name == "replay_tum":
                argv = [*argv, str(work / f"replay{i}")]
            elif name == "posenetpp_loop":
                argv = [*argv, str(work / f"loop{i}.tum")]
            times[name].append(_wall(argv))
    median = {name: statistics.median(t) for name, t in times.items()}
    return {
        "commands": {name: " ".join(argv) for name, argv in commands.items()},
        "wall_s": times,
        "median_wall_s": median,
        "help_over_import_numpy": median["relocalize_help"] / median["import_numpy"],
        "replay_over_posenetpp_loop": median["replay_tum"] / median["posenetpp_loop"],
        "load_average_1min_after": os.getloadavg()[0],
    }


def run(cfg: BenchStartupConfig) -> Path:
    """Measure, print the figures and write them to ``OUT/results.json``; returns the folder."""
    out = Path(cfg.out)
    machine = write_run_record(out, to_dict(cfg))
    with tempfile.TemporaryDirectory() as d:
        r = measure(cfg, Path(d))
    write_text_atomic(out / "results.json", json.dumps(r, indent=2) + "\n")
    med = r["median_wall_s"]
    assert isinstance(med, dict)
    print(machine_line(machine))
    print(
        f"relocalize --help {med['relocalize_help']:.3f} s, import numpy {med['import_numpy']:.3f} s: "
        f"{r['help_over_import_numpy']:.2f}x (target <= 3x); "
        f"replay --help {med['relocalize_replay_help']:.3f} s"
    )
    print(
        f"replay {cfg.log} --outputs tum {med['replay_tum']:.3f} s, PoseNet++-style loop "
        f"{med['posenetpp_loop']:.3f} s: {r['replay_over_posenetpp_loop']:.2f}x (target <= 0.35x)"
    )
    print(f"median of {cfg.repeat}; load average after the run {r['load_average_1min_after']:.1f}")
    return out


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    parser.add_argument("--out", help=f"output folder (default {BenchStartupConfig.out})")
    parser.add_argument("--log", help=f"the log replayed (default {BenchStartupConfig.log})")
    parser.add_argument(
        "--repeat", type=int, help=f"runs of each command (default {BenchStartupConfig.repeat})"
    )
    parser.add_argument("--set", action="append", default=[], dest="overrides", metavar="KEY=VALUE")
    args = parser.parse_args(argv)
    keys = {f.name for f in fields(BenchStartupConfig)}
    flags = {k: v for k, v in vars(args).items() if k in keys and v is not None}
    run(from_dict(BenchStartupConfig, flags, base=resolve(BenchStartupConfig, overrides=args.overrides)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
