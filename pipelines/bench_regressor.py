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
from typing import Any

import numpy as np
import torch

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


def run(args: argparse.Namespace) -> dict[str, Any]:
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
        "machine": args.machine,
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


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--frames", type=int, default=512)
    parser.add_argument("--batch-size", type=int, default=128)
    parser.add_argument("--samples", type=int, default=40)
    parser.add_argument("--inducing", type=int, default=256)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--checkpoints", nargs="*", default=[], help="trained checkpoints to time instead")
    parser.add_argument("--machine", default="2-core shared VM, Python 3.11")
    parser.add_argument("--json", help="also write the JSON record here")
    parser.add_argument("--markdown", help="also write the markdown block here")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    result = run(args)
    command = "python pipelines/bench_regressor.py " + " ".join(argv if argv is not None else sys.argv[1:])
    text = markdown(result, command.strip())
    print(json.dumps(result, indent=2))
    print(text)
    if args.json:
        with open(args.json, "w", encoding="utf-8") as f:
            json.dump(result, f, indent=2)
    if args.markdown:
        with open(args.markdown, "w", encoding="utf-8") as f:
            f.write(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
