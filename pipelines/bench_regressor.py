"""Regressor benchmark: inference speed of the small CNN and the cost of each head's distribution.

Measures on preloaded upright frames (normalisation and cropping included, image decoding excluded):

- the default small CNN's throughput (one deterministic pass, the ``fixed`` head) in images per second;
- seconds per image of the predictive distribution of each head on the same backbone: ``svgp`` (one
  pass: CNN + GP with the configured number of inducing points), ``heteroscedastic`` (one pass),
  ``mc-dropout`` with N samples run the way Bayesian PoseNet ran it (``full``: N full passes in one batch)
  and the ``efficient`` variant (trunk once, only the layers from the first dropout on N times).

Timing does not depend on the weights, so freshly initialised networks are timed unless ``--checkpoints``
names trained ones. Prints a JSON record and a markdown block (for docs/results.md).

Usage::

    .venv/bin/python pipelines/bench_regressor.py [--threads 2] [--frames 512] [--inducing 256]
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime as dt
import json
import logging
import os
import platform
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from relocalize.config import from_dict, resolve, to_dict
from relocalize.io.atomic import write_text_atomic
from relocalize.provenance import machine_line, write_run_record
from relocalize.regressor.checkpoint import load_model
from relocalize.regressor.config import ModelConfig, RegressorConfig
from relocalize.regressor.evaluate import time_distribution
from relocalize.regressor.heads import PoseRegressor

logger = logging.getLogger("bench_regressor")


def frames(n: int, config: RegressorConfig, seed: int) -> np.ndarray:
    """(n, H, W, 3) uint8 random frames of the configured size."""
    rng = np.random.default_rng(seed)
    return rng.integers(0, 256, (n, config.input.crop_height, config.input.crop_width, 3), dtype=np.uint8)


def head_model(head: str, base: RegressorConfig, inducing: int, samples: int) -> PoseRegressor:
    """A freshly initialised network with the given head on the default backbone."""
    model_cfg = dataclasses.replace(base.model, head=head, mc_samples=samples)  # type: ignore[arg-type]
    torch.manual_seed(0)
    return PoseRegressor(dataclasses.replace(base, model=model_cfg), num_inducing=inducing).eval()


@dataclass(frozen=True)
class BenchRegressorConfig:
    """The benchmark's settings (``--set`` keys; the flags set the same).

    Attributes:
        out: where ``bench_regressor.json``, ``bench_regressor.md``, ``config.toml`` and ``machine.json`` go.
        threads: torch intra-op threads.
        frames: images timed per head.
        batch_size: images per forward pass.
        samples: MC-dropout samples.
        inducing: SVGP inducing points.
        repeats: timed repeats (the best is kept).
        checkpoints: trained checkpoints to time instead of fresh models.
        machine: a note on the machine, added to its description (which is read from the machine).
        command: the command line's arguments, quoted in the markdown block.
    """

    out: str = "out/bench_regressor"
    threads: int = 2
    frames: int = 512
    batch_size: int = 128
    samples: int = 40
    inducing: int = 256
    repeats: int = 3
    checkpoints: tuple[str, ...] = ()
    machine: str = ""
    command: tuple[str, ...] = ()


def measure(args: BenchRegressorConfig, machine: dict[str, Any]) -> dict[str, Any]:
    """Time every head on random frames; returns the record (``bench_regressor.json``)."""
    torch.set_num_threads(args.threads)
    base = RegressorConfig(model=ModelConfig())
    images = frames(args.frames, base, seed=0)
    cpu = torch.device("cpu")
    models: dict[str, PoseRegressor] = {}
    if args.checkpoints:
        for path in args.checkpoints:
            model, cfg = load_model(path)
            models[cfg.model.head] = model
    for head in ("fixed", "svgp", "heteroscedastic", "mc-dropout"):
        models.setdefault(head, head_model(head, base, args.inducing, args.samples))
    result: dict[str, Any] = {
        "date": dt.datetime.now(dt.UTC).strftime("%Y-%m-%d %H:%M UTC"),
        "machine": machine_line(machine) + (f" ({args.machine})" if args.machine else ""),
        "python": platform.python_version(),
        "torch": torch.__version__,
        "threads": args.threads,
        "frames": args.frames,
        "input": [base.input.crop_height, base.input.crop_width],
        "mc_samples": args.samples,
        "inducing_points": args.inducing,
        "batch_size": args.batch_size,
    }
    mc_images = images[: max(16, args.frames // 8)]  # 40 samples each: fewer frames give the same rate
    for key, clock in (
        ("seconds_per_image", time.perf_counter),
        ("cpu_seconds_per_image", time.process_time),
    ):
        timed: dict[str, float] = {}
        for head in ("fixed", "svgp", "heteroscedastic"):
            timed[head] = time_distribution(
                models[head],
                images,
                base.input,
                cpu,
                batch_size=args.batch_size,
                repeats=args.repeats,
                clock=clock,
            )
        for mode in ("full", "efficient"):
            timed[f"mc-dropout-{mode}"] = time_distribution(
                models["mc-dropout"],
                mc_images,
                base.input,
                cpu,
                batch_size=args.batch_size,
                mc_mode=mode,
                repeats=args.repeats,
                clock=clock,
            )
        result[key] = timed
    seconds = result["seconds_per_image"]
    result["load_average_1min"] = os.getloadavg()[0]
    result["images_per_second_small_cnn"] = 1.0 / seconds["fixed"]
    result["svgp_over_mc_full"] = seconds["svgp"] / seconds["mc-dropout-full"]
    result["mc_efficient_over_full"] = seconds["mc-dropout-efficient"] / seconds["mc-dropout-full"]
    return result


def markdown(result: dict[str, Any], command: str) -> str:
    s = result["seconds_per_image"]
    lines = [
        f"### Regressor inference benchmark ({result['date']})",
        "",
        f"Command: `{command}`  ",
        f"Machine: {result['machine']} ({result['python']}), torch {result['torch']}, "
        f"{result['threads']} threads; input {result['input'][0]}×{result['input'][1]}, batch "
        f"{result['batch_size']}, {result['mc_samples']} MC samples, "
        f"{result['inducing_points']} inducing points.",
        "",
        "| head / mode | ms per image (wall) | relative to MC dropout full | CPU ms per image |",
        "|---|---:|---:|---:|",
    ]
    c = result["cpu_seconds_per_image"]
    for name in ("fixed", "heteroscedastic", "svgp", "mc-dropout-efficient", "mc-dropout-full"):
        lines.append(
            f"| {name} | {s[name] * 1e3:.3f} | {s[name] / s['mc-dropout-full']:.4f} | {c[name] * 1e3:.3f} |"
        )
    lines += [
        "",
        f"Small CNN: **{result['images_per_second_small_cnn']:.0f} images/s** (target ≥ 300). "
        f"GP distribution in one pass = **{result['svgp_over_mc_full']:.3f}** × 40-sample MC dropout "
        "full (target ≤ 0.05); "
        f"efficient MC = {result['mc_efficient_over_full']:.3f} × full. Load average during the run: "
        f"{result['load_average_1min']:.1f} (other jobs on the shared cores inflate wall times; CPU time "
        "does not count them).",
        "",
    ]
    return "\n".join(lines)


def run(cfg: BenchRegressorConfig) -> Path:
    """Measure, print the record and the markdown block and save both; returns the output folder."""
    out = Path(cfg.out)
    machine = write_run_record(out, to_dict(cfg))
    result = measure(cfg, machine)
    text = markdown(result, ("python pipelines/bench_regressor.py " + " ".join(cfg.command)).strip())
    print(json.dumps(result, indent=2))
    print(text)
    write_text_atomic(out / "bench_regressor.json", json.dumps(result, indent=2))
    write_text_atomic(out / "bench_regressor.md", text)
    return out


def main(argv: Sequence[str] | None = None) -> int:
    d = BenchRegressorConfig()
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", help=f"output folder (default {d.out})")
    parser.add_argument("--threads", type=int, help=f"default {d.threads}")
    parser.add_argument("--frames", type=int, help=f"default {d.frames}")
    parser.add_argument("--batch-size", type=int, help=f"default {d.batch_size}")
    parser.add_argument("--samples", type=int, help=f"default {d.samples}")
    parser.add_argument("--inducing", type=int, help=f"default {d.inducing}")
    parser.add_argument("--repeats", type=int, help=f"default {d.repeats}")
    parser.add_argument("--checkpoints", nargs="*", help="trained checkpoints to time instead")
    parser.add_argument("--machine", help="a note on the machine (its description is read from it)")
    parser.add_argument("--json", help="also write the JSON record here")
    parser.add_argument("--markdown", help="also write the markdown block here")
    parser.add_argument("--set", action="append", default=[], dest="overrides", metavar="KEY=VALUE")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    keys = {f.name for f in dataclasses.fields(BenchRegressorConfig)}
    flags = {k: v for k, v in vars(args).items() if k in keys and v is not None}
    flags["command"] = list(argv if argv is not None else sys.argv[1:])
    cfg = from_dict(BenchRegressorConfig, flags, base=resolve(BenchRegressorConfig, overrides=args.overrides))
    out = run(cfg)
    for copy, name in ((args.json, "bench_regressor.json"), (args.markdown, "bench_regressor.md")):
        if copy:
            write_text_atomic(copy, (out / name).read_text(encoding="utf-8"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
