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
import math
import os
import resource
import subprocess
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from relocalize.config import resolve, to_dict
from relocalize.experiments.executors import Executor, LocalExecutor
from relocalize.experiments.runner import make_executor, run_sweep
from relocalize.experiments.sweep import parse_spec
from relocalize.io.atomic import write_text_atomic
from relocalize.io.nclt import write_session
from relocalize.provenance import machine_line, write_run_record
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
        runs: replays per throughput measurement, split into ``rounds`` alternating rounds.
        rounds: rounds of the throughput measurement.
        workers: worker counts to compare (the ratio is last / first).
        ray: also time the Ray executor at the largest worker count (when Ray is installed).
        memory_duration_s: route duration of the short session of the memory measurement.
        memory_runs: run counts whose peak memory is compared.
        seed: world, route and simulation seed.
    """

    out: str = "out/bench_sweep"
    duration_s: float = 410.0
    runs: int = 24
    rounds: int = 2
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
    """Run a sweep into a fresh folder: wall time, the workers' CPU time and the load around it.

    The workers' CPU time is that of this process's finished children (a local pool's workers, joined
    when the sweep ends); Ray's workers are not among them.
    """
    spec = parse_spec(doc)
    load0 = os.getloadavg()[0]
    cpu0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    summary = run_sweep(spec, out, executor=executor)
    wall = time.perf_counter() - t0
    cpu1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    if summary.failed:
        raise RuntimeError(f"{summary.failed} of {summary.ran} benchmark runs failed; see {summary.results}")
    cpu = (cpu1.ru_utime - cpu0.ru_utime) + (cpu1.ru_stime - cpu0.ru_stime)
    return {"runs": summary.ran, "wall_s": wall, "cpu_s": cpu, "load": (load0 + os.getloadavg()[0]) / 2}


def _total(parts: list[dict[str, float]]) -> dict[str, float]:
    runs = sum(p["runs"] for p in parts)
    wall = sum(p["wall_s"] for p in parts)
    cpu = sum(p["cpu_s"] for p in parts)
    return {
        "runs": runs,
        "wall_s": wall,
        "replays_per_min": 60.0 * runs / wall,
        "cpu_s_per_replay": cpu / runs,
        "load": sum(p["load"] for p in parts) / len(parts),
    }


def throughput(root: Path, cfg: BenchSweepConfig, out: Path) -> dict[str, Any]:
    """Replays per minute for each worker count (and Ray).

    The runs are split into ``rounds`` rounds; each round times every executor once, in alternating
    order, so that a load from other users of the machine that drifts during the benchmark falls on
    every executor alike.
    """
    per_round = max(1, cfg.runs // cfg.rounds)
    doc = throughput_spec(root, per_round)
    kinds: list[tuple[str, Any]] = [(f"local-{n}", n) for n in cfg.workers]
    if cfg.ray:
        try:
            import ray  # noqa: F401
        except ImportError:
            logger.info("ray is not installed; skipping the Ray executor")
        else:
            kinds.append((f"ray-{max(cfg.workers)}", max(cfg.workers)))
    parts: dict[str, list[dict[str, float]]] = {k: [] for k, _ in kinds}
    for r in range(cfg.rounds):
        for key, n in kinds if r % 2 == 0 else list(reversed(kinds)):
            logger.info("throughput round %d: %s", r + 1, key)
            ex = LocalExecutor(n) if key.startswith("local") else make_executor("ray", workers=n)
            part = time_sweep(doc, out / f"{key}-round{r + 1}", ex)
            if not key.startswith("local"):
                part["cpu_s"] = 0.0  # Ray's workers are not this process's children: not measured
            parts[key].append(part)
    results: dict[str, Any] = {k: _total(v) for k, v in parts.items()}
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
    cfg: BenchSweepConfig,
    frames: int,
    memory_frames: int,
    tp: dict[str, Any],
    mem: dict[str, Any],
    machine: dict[str, Any],
) -> str:
    """The results section."""
    date = datetime.now(UTC).strftime("%Y-%m-%d %H:%M UTC")
    lines = [
        "## Sweep throughput and memory",
        "",
        f"Command: `.venv/bin/python pipelines/bench_sweep.py --out {cfg.out}` — {date}, "
        f"machine: {machine_line(machine)}.",
        "",
        f"Throughput: {cfg.runs} replays of a synthetic {frames}-frame session (100 Hz odometry, "
        "prior = truth + 0–5 m, default strategy), one thread per worker, timed in "
        f"{cfg.rounds} rounds of alternating order in one invocation; the times include worker start-up and "
        "loading the session once per worker. The load average is the whole machine's (other users "
        "included): above 2, the workers shared the 2 cores with other processes. Worker CPU time is user + "
        "system time of the pool's processes (start-up included); Ray's workers are not children of the "
        "driver, so theirs is not measured.",
        "",
        "| executor | workers | replays | wall [s] | replays / min | worker CPU s / replay | "
        "replays / min if the workers had their cores | mean load average |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for key, r in tp.items():
        if key == "ratio":
            continue
        kind, n = key.split("-")
        cpu = r["cpu_s_per_replay"]
        cpu_text = f"{cpu:.2f}" if cpu > 0 else "n/a"
        ideal = f"{60.0 * int(n) / cpu:.0f}" if cpu > 0 else "n/a"
        lines.append(
            f"| {kind} | {n} | {r['runs']} | {r['wall_s']:.1f} | {r['replays_per_min']:.1f} | "
            f"{cpu_text} | {ideal} | {r['load']:.1f} |"
        )
    lo, hi = tp[f"local-{min(cfg.workers)}"], tp[f"local-{max(cfg.workers)}"]
    cpu_ratio = lo["cpu_s_per_replay"] / hi["cpu_s_per_replay"] if hi["cpu_s_per_replay"] > 0 else math.nan
    lines += [
        "",
        f"Speed-up from {min(cfg.workers)} to {max(cfg.workers)} local workers (wall clock): "
        f"**{tp['ratio']:.2f}×** (target ≥ 1.7×); CPU time per replay, {min(cfg.workers)} vs "
        f"{max(cfg.workers)} workers: {cpu_ratio:.2f} (1.00 = parallel workers do not slow each other).",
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


def run(cfg: BenchSweepConfig) -> Path:
    """All the steps; returns the output folder (what was measured in OUT/bench_sweep.json, the section
    in OUT/bench_sweep.md, the run record in OUT/config.toml and OUT/machine.json)."""
    out = Path(cfg.out)
    if out.exists() and any(out.iterdir()):
        raise SystemExit(f"{out} is not empty; choose another --out (a benchmark starts from nothing)")
    machine = write_run_record(out, to_dict(cfg))
    root, frames = make_root(out / "session", cfg.duration_s, cfg.seed)
    mroot, mframes = make_root(out / "session-short", cfg.memory_duration_s, cfg.seed)
    tp = throughput(root, cfg, out / "throughput")
    mem = memory(mroot, cfg, out / "memory")
    result = {"frames": frames, "memory_frames": mframes, "throughput": tp, "memory": mem}
    write_text_atomic(out / "bench_sweep.json", json.dumps(result, indent=2) + "\n")
    write_text_atomic(out / "bench_sweep.md", markdown(cfg, frames, mframes, tp, mem, machine))
    return out


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default=None, help="output folder (default out/bench_sweep)")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override a setting")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    overrides = list(args.set) + ([f'out="{args.out}"'] if args.out else [])
    cfg = resolve(BenchSweepConfig, overrides=overrides)
    out = run(cfg)
    result = json.loads((out / "bench_sweep.json").read_text(encoding="utf-8"))
    print(json.dumps(result["throughput"], indent=2))
    print(json.dumps(result["memory"], indent=2))
    print(out / "bench_sweep.md")
    return 0


if __name__ == "__main__":
    sys.exit(main())
