"""Sweep benchmarks: throughput with 1 and 2 local workers (and Ray), and memory against the number of runs.

    .venv/bin/python pipelines/bench_sweep.py --out out/bench_sweep [--set runs=24 ...]

Steps, top to bottom:

1. ``make_root``: a synthetic session (relocalize.synth) of about 2,000 measurement frames written in the
   NCLT layout (no images: the replay needs odometry, ground truth and the simulated measurements).
2. ``throughput``: the same sweep of ``runs`` replays with 1 and with 2 local workers (and with Ray at 2
   CPUs when Ray is installed), in one invocation so that the ratio is measured under the same load;
   replays per minute include the workers' start-up and session loading.
3. ``memory``: sweeps of ``memory_runs`` runs on a short session, each in its own process; the peak
   resident memory of the driver and of the largest worker is read from ``getrusage``.

Writes ``OUT/bench_sweep.json`` and ``OUT/bench_sweep.md`` (a results section to append to
docs/results.md).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import platform
import subprocess
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from relocalize.config import resolve
from relocalize.experiments.runner import Executor, LocalExecutor, make_executor, run_sweep
from relocalize.experiments.sweep import parse_spec
from relocalize.io.atomic import write_text_atomic
from relocalize.io.nclt import write_session
from relocalize.synth import SynthConfig, make_session, make_world
from relocalize.synth.config import RouteConfig

logger = logging.getLogger("bench_sweep")

DATE = "2012-01-08"


@dataclass(frozen=True)
class BenchSweepConfig:
    """Benchmark settings.

    Attributes:
        out: output folder.
        duration_s: synthetic route duration of the throughput session (≈ 4.9 measurement frames / s).
        runs: replays per throughput measurement.
        workers: worker counts to compare (the ratio is last / first).
        ray: also time the Ray executor at the largest worker count (when Ray is installed).
        memory_duration_s: route duration of the short session of the memory measurement.
        memory_runs: run counts whose peak memory is compared.
        seed: world, route and simulation seed.
    """

    out: str = "out/bench_sweep"
    duration_s: float = 410.0
    runs: int = 24
    workers: tuple[int, ...] = (1, 2)
    ray: bool = True
    memory_duration_s: float = 40.0
    memory_runs: tuple[int, ...] = (50, 200)
    seed: int = 0


def make_root(root: Path, duration_s: float, seed: int) -> tuple[Path, int]:
    """Write a synthetic session without images under ``root``; returns the root and its frame count."""
    cfg = SynthConfig(route=RouteConfig(duration_s=duration_s))
    world = make_world(cfg.world, seed)
    session = make_session(world, DATE, cfg, seed)
    write_session(root, dataclasses.replace(session, images={}))
    assert session.measurements is not None
    return root, len(session.measurements)


def throughput_spec(root: Path, runs: int) -> dict[str, Any]:
    """``runs`` replays of the default strategy from priors a few metres off the truth (similar work)."""
    return {
        "sweep": {"root": str(root)},
        "base": {"prior": {"mode": "truth"}},
        "axes": {"prior_offset_m": {"start": 0.0, "stop": 5.0, "num": runs}},
    }


def time_sweep(doc: dict[str, Any], out: Path, executor: Executor) -> dict[str, float]:
    """Run a sweep into a fresh folder; wall time and replays per minute."""
    spec = parse_spec(doc)
    t0 = time.perf_counter()
    summary = run_sweep(spec, out, executor=executor)
    wall = time.perf_counter() - t0
    if summary.failed:
        raise RuntimeError(f"{summary.failed} of {summary.ran} benchmark runs failed; see {summary.results}")
    return {"runs": summary.ran, "wall_s": wall, "replays_per_min": 60.0 * summary.ran / wall}


def throughput(root: Path, cfg: BenchSweepConfig, out: Path) -> dict[str, Any]:
    """Replays per minute for each worker count (and Ray), measured one after the other."""
    doc = throughput_spec(root, cfg.runs)
    results: dict[str, Any] = {}
    for n in cfg.workers:
        logger.info("throughput: %d local workers", n)
        results[f"local-{n}"] = time_sweep(doc, out / f"local-{n}", LocalExecutor(n))
    if cfg.ray:
        try:
            import ray  # noqa: F401
        except ImportError:
            logger.info("ray is not installed; skipping the Ray executor")
        else:
            n = max(cfg.workers)
            logger.info("throughput: ray with %d CPUs", n)
            results[f"ray-{n}"] = time_sweep(doc, out / f"ray-{n}", make_executor("ray", workers=n))
    first, last = min(cfg.workers), max(cfg.workers)
    results["ratio"] = (
        results[f"local-{last}"]["replays_per_min"] / results[f"local-{first}"]["replays_per_min"]
    )
    return results


_CHILD = """
import json, resource, sys
from pathlib import Path
sys.path.insert(0, {here!r})
from bench_sweep import throughput_spec
from relocalize.experiments.runner import LocalExecutor, run_sweep
from relocalize.experiments.sweep import parse_spec
s = run_sweep(parse_spec(throughput_spec(Path({root!r}), {runs})), Path({out!r}), executor=LocalExecutor(2))
print(json.dumps({{"ran": s.ran, "failed": s.failed, "wall_s": s.wall_s,
    "driver_rss_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
    "worker_rss_mib": resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024}}))
"""


def memory(root: Path, cfg: BenchSweepConfig, out: Path) -> dict[str, Any]:
    """Peak RSS of the driver and of the largest worker, one fresh process per run count."""
    results: dict[str, Any] = {}
    for runs in cfg.memory_runs:
        logger.info("memory: %d runs", runs)
        code = _CHILD.format(
            here=str(Path(__file__).resolve().parent), root=str(root), runs=runs, out=str(out / f"mem-{runs}")
        )
        proc = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True)
        results[str(runs)] = json.loads(proc.stdout.strip().splitlines()[-1])
    return results


def markdown(
    cfg: BenchSweepConfig, frames: int, memory_frames: int, tp: dict[str, Any], mem: dict[str, Any]
) -> str:
    """The results section."""
    date = datetime.now(UTC).strftime("%Y-%m-%d %H:%M UTC")
    lines = [
        "## Sweep throughput and memory",
        "",
        f"Command: `.venv/bin/python pipelines/bench_sweep.py --out {cfg.out}` — {date}, "
        f"machine: 2-core shared VM, Python {platform.python_version()}.",
        "",
        f"Throughput: {cfg.runs} replays of a synthetic {frames}-frame session (100 Hz odometry, "
        "prior = truth + 0–5 m, default strategy), one thread per worker, timed one after the other in one "
        "invocation; the time includes worker start-up and loading the session once per worker.",
        "",
        "| executor | workers | wall [s] | replays / min |",
        "|---|---|---|---|",
    ]
    for key, r in tp.items():
        if key == "ratio":
            continue
        kind, n = key.split("-")
        lines.append(f"| {kind} | {n} | {r['wall_s']:.1f} | {r['replays_per_min']:.1f} |")
    lines += [
        "",
        f"Speed-up from {min(cfg.workers)} to {max(cfg.workers)} local workers: **{tp['ratio']:.2f}×** "
        "(target ≥ 1.7×).",
        "",
        f"Memory: sweeps of a {memory_frames}-frame session with 2 local workers, each in a fresh process; "
        "peak resident memory (getrusage):",
        "",
        "| runs | wall [s] | driver peak RSS [MiB] | largest worker peak RSS [MiB] |",
        "|---|---|---|---|",
    ]
    for runs, r in mem.items():
        lines.append(
            f"| {runs} | {r['wall_s']:.1f} | {r['driver_rss_mib']:.0f} | {r['worker_rss_mib']:.0f} |"
        )
    return "\n".join(lines) + "\n"


def run(cfg: BenchSweepConfig) -> dict[str, Any]:
    """All the steps; returns what was measured (also written to OUT/bench_sweep.json)."""
    out = Path(cfg.out)
    if out.exists() and any(out.iterdir()):
        raise SystemExit(f"{out} is not empty; choose another --out (a benchmark starts from nothing)")
    root, frames = make_root(out / "session", cfg.duration_s, cfg.seed)
    mroot, mframes = make_root(out / "session-short", cfg.memory_duration_s, cfg.seed)
    tp = throughput(root, cfg, out / "throughput")
    mem = memory(mroot, cfg, out / "memory")
    result = {"frames": frames, "memory_frames": mframes, "throughput": tp, "memory": mem}
    write_text_atomic(out / "bench_sweep.json", json.dumps(result, indent=2) + "\n")
    write_text_atomic(out / "bench_sweep.md", markdown(cfg, frames, mframes, tp, mem))
    return result


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default=None, help="output folder (default out/bench_sweep)")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override a setting")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    overrides = list(args.set) + ([f'out="{args.out}"'] if args.out else [])
    cfg = resolve(BenchSweepConfig, overrides=overrides)
    result = run(cfg)
    print(json.dumps(result["throughput"], indent=2))
    print(json.dumps(result["memory"], indent=2))
    print(Path(cfg.out) / "bench_sweep.md")
    return 0


if __name__ == "__main__":
    sys.exit(main())
