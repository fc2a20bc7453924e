"""Benchmark of the synthetic camera: frames per second of the ray-cast renderer on one core.

Renders ``--frames`` frames along a synthetic route in the default campus (64 × 256 upright, Cam5, with
moving occluders and sensor noise), in the 16-frame chunks the session loaders use. Best of
``--repeat`` runs; numpy runs single-threaded (the env vars are set before it is imported).

    .venv/bin/python pipelines/bench_render.py [--frames 640] [--repeat 3] [--append-results]
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import datetime as dt  # noqa: E402
import json  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from collections.abc import Sequence  # noqa: E402
from dataclasses import dataclass, fields  # noqa: E402
from pathlib import Path  # noqa: E402

from relocalize.config import from_dict, resolve, to_dict  # noqa: E402
from relocalize.io.atomic import write_text_atomic  # noqa: E402
from relocalize.provenance import machine_line, write_run_record  # noqa: E402
from relocalize.synth.config import RouteConfig, SynthConfig  # noqa: E402
from relocalize.synth.session import FrameSource, make_session  # noqa: E402
from relocalize.synth.world import make_world  # noqa: E402

RESULTS = Path(__file__).resolve().parents[1] / "docs" / "results.md"


@dataclass(frozen=True)
class BenchRenderConfig:
    """The benchmark's size (``--set`` keys; the flags set the same).

    Attributes:
        out: where ``results.json``, ``config.toml`` and ``machine.json`` go.
        frames: frames rendered per run.
        repeat: runs (the best is kept).
        append_results: also append the figure to docs/results.md.
        command: the command line's arguments, quoted in docs/results.md.
    """

    out: str = "out/bench_render"
    frames: int = 640
    repeat: int = 3
    append_results: bool = False
    command: tuple[str, ...] = ()


def measure(frames: int, repeat: int) -> tuple[float, float, tuple[int, int]]:
    """Best frames per second over ``repeat`` runs (wall clock, and CPU time of this process — the
    single-core figure on a shared machine), and the frame size (H, W)."""
    cfg = SynthConfig(route=RouteConfig(duration_s=frames / 5.0 + 10.0), measurements=False)
    world = make_world(cfg.world, 0)
    session = make_session(world, "2012-01-08", cfg, 0)
    stream = session.images[5]
    source = stream.loader
    if not isinstance(source, FrameSource):
        raise TypeError("expected the synthetic frame source")
    n = min(frames, len(stream))
    chunks = range((n + 15) // 16)
    best = best_cpu = 0.0
    shape = (0, 0)
    for _ in range(repeat):
        t0, c0 = time.perf_counter(), time.process_time()
        for c in chunks:
            out = source.render_chunk(c)
        elapsed, cpu = time.perf_counter() - t0, time.process_time() - c0
        shape = (int(out.shape[1]), int(out.shape[2]))
        best = max(best, len(chunks) * 16 / elapsed)
        best_cpu = max(best_cpu, len(chunks) * 16 / cpu)
    return best, best_cpu, shape


def run(cfg: BenchRenderConfig) -> Path:
    """Measure, print the line, write ``OUT/results.json`` (and append to docs/results.md when asked);
    returns the folder."""
    out = Path(cfg.out)
    machine = write_run_record(out, to_dict(cfg))
    fps, fps_cpu, (h, w) = measure(cfg.frames, cfg.repeat)
    line = (
        f"synthetic camera: {fps_cpu:.0f} frames/s per CPU-second at {h}×{w} (Cam5, one core; "
        f"{fps:.0f} frames/s wall clock on the shared machine; best of {cfg.repeat})"
    )
    print(line)
    figures = {"frames_per_s": fps, "frames_per_cpu_s": fps_cpu, "height_px": h, "width_px": w}
    write_text_atomic(out / "results.json", json.dumps(figures, indent=2) + "\n")
    if cfg.append_results:
        cmd = "python pipelines/bench_render.py " + " ".join(cfg.command)
        with RESULTS.open("a", encoding="utf-8") as f:
            f.write(
                f"\n## Synthetic camera rendering\n\n`{cmd.strip()}` — {dt.date.today().isoformat()}, "
                f"{machine_line(machine)}\n\n- {line}; target ≥ 200 frames/s.\n"
            )
    return out


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", help=f"output folder (default {BenchRenderConfig.out})")
    parser.add_argument("--frames", type=int, help=f"default {BenchRenderConfig.frames}")
    parser.add_argument("--repeat", type=int, help=f"default {BenchRenderConfig.repeat}")
    parser.add_argument(
        "--append-results", action="store_true", default=None, help="append the figure to docs/results.md"
    )
    parser.add_argument("--set", action="append", default=[], dest="overrides", metavar="KEY=VALUE")
    args = parser.parse_args(argv)
    keys = {f.name for f in fields(BenchRenderConfig)}
    flags = {k: v for k, v in vars(args).items() if k in keys and v is not None}
    flags["command"] = list(argv if argv is not None else sys.argv[1:])
    run(from_dict(BenchRenderConfig, flags, base=resolve(BenchRenderConfig, overrides=args.overrides)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
