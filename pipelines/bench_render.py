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
import sys  # noqa: E402
import time  # noqa: E402
from collections.abc import Sequence  # noqa: E402
from pathlib import Path  # noqa: E402

from relocalize.synth.config import RouteConfig, SynthConfig  # noqa: E402
from relocalize.synth.session import FrameSource, make_session  # noqa: E402
from relocalize.synth.world import make_world  # noqa: E402

RESULTS = Path(__file__).resolve().parents[1] / "docs" / "results.md"


def run(frames: int, repeat: int) -> tuple[float, float, tuple[int, int]]:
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


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=640)
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--append-results", action="store_true", help="append the figure to docs/results.md")
    args = parser.parse_args(argv)
    fps, fps_cpu, (h, w) = run(args.frames, args.repeat)
    line = (
        f"synthetic camera: {fps_cpu:.0f} frames/s per CPU-second at {h}×{w} (Cam5, one core; "
        f"{fps:.0f} frames/s wall clock on the shared machine; best of {args.repeat})"
    )
    print(line)
    if args.append_results:
        cmd = "python pipelines/bench_render.py " + " ".join(argv if argv is not None else sys.argv[1:])
        with RESULTS.open("a", encoding="utf-8") as f:
            f.write(
                f"\n## Synthetic camera rendering\n\n`{cmd.strip()}` — {dt.date.today().isoformat()}, "
                f"2-core shared VM, Python 3.11\n\n- {line}; target ≥ 200 frames/s.\n"
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())
