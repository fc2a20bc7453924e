"""Uncertainty study on the synthetic world: train each head, calibrate, evaluate on an unseen session.

The chain: synthetic NCLT-layout root (written once if absent) → training sessions (several lighting /
season conditions) → one training per trained head (``fixed`` and ``mc-dropout`` share one: Bayesian
PoseNet samples the dropout of the same PoseNet) → calibration on the validation session → evaluation on
the test session (different lighting and season) → a markdown table and one JSON report per head.

Usage::

    .venv/bin/python pipelines/uncertainty.py --root out/synth-regressor --out out/uncertainty \\
        [--train 2012-01-08,2012-04-29,2012-06-15,2012-09-28] [--val 2012-02-04] [--test 2012-10-28] \\
        [--heads fixed,mc-dropout,svgp,heteroscedastic] [--frame-stride 2] [--threads 2] [--set k=v ...]
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime as dt
import json
import logging
import os
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from relocalize.config import from_dict, resolve, to_dict
from relocalize.io.nclt import read_session
from relocalize.provenance import machine_line, write_run_record
from relocalize.regressor.config import RegressorConfig
from relocalize.regressor.datasets import covered_by, open_dataset
from relocalize.regressor.device import set_threads
from relocalize.regressor.evaluate import evaluate_model, format_report
from relocalize.regressor.train import derive_head, train_model
from relocalize.types import Session

logger = logging.getLogger("uncertainty")

TRAIN_DATES = "2012-01-08,2012-04-29,2012-06-15,2012-09-28"
VAL_DATES = "2012-02-04"
TEST_DATE = "2012-10-28"


def ensure_root(root: Path, dates: Sequence[str], seed: int) -> None:
    """Write the synthetic sessions that are missing under ``root`` (NCLT layout)."""
    missing = [d for d in dates if not (root / f"groundtruth_{d}.csv").is_file()]
    if missing:
        from relocalize.synth.session import write_synthetic_root

        logger.info("writing synthetic sessions %s under %s", missing, root)
        write_synthetic_root(root, sessions=missing, seed=seed)


@dataclass(frozen=True)
class UncertaintyConfig:
    """The study's settings (the flags; saved as ``OUT/config.toml``).

    Attributes:
        root: synthetic NCLT-layout root (sessions made when missing).
        out: output folder.
        train, val, test: comma-separated session dates of each part.
        heads: comma-separated uncertainty heads.
        frame_stride: every how many training and validation frames are used.
        threads: torch intra-op threads.
        seed: world and training seed.
        overrides: ``key=value`` settings of the regressor (RegressorConfig), as ``--set`` gives them.
        machine: a note on the machine, added to its description (which is read from the machine).
        markdown: also write the markdown block to this file ("" for none).
        no_progress: no progress bars.
        command: the command line's arguments, quoted in the markdown block.
    """

    root: str = "out/synth-regressor"
    out: str = "out/uncertainty"
    train: str = TRAIN_DATES
    val: str = VAL_DATES
    test: str = TEST_DATE
    heads: str = "fixed,mc-dropout,svgp,heteroscedastic,mixture"
    frame_stride: int = 2
    threads: int = 2
    seed: int = 0
    overrides: tuple[str, ...] = ()
    machine: str = ""
    markdown: str = ""
    no_progress: bool = False
    command: tuple[str, ...] = ()


def run(cfg: UncertaintyConfig) -> Path:
    """The study; returns the output folder (summary.json, per-head checkpoints and reports,
    config.toml, machine.json)."""
    machine = write_run_record(cfg.out, to_dict(cfg))
    summary = study(cfg, machine_line(machine) + (f" ({cfg.machine})" if cfg.machine else ""))
    text = markdown(summary, ("python pipelines/uncertainty.py " + " ".join(cfg.command)).strip())
    print(text)
    if cfg.markdown:
        Path(cfg.markdown).write_text(text, encoding="utf-8")
    return Path(cfg.out)


def study(args: UncertaintyConfig, machine: str) -> dict[str, Any]:
    """Train, calibrate, evaluate and replay every head; returns summary.json's content."""
    set_threads(args.threads)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    train_dates, val_dates = args.train.split(","), args.val.split(",")
    ensure_root(Path(args.root), [*train_dates, *val_dates, args.test], args.seed)
    base = resolve(RegressorConfig, overrides=[f"train.seed={args.seed}", *args.overrides])
    stride = args.frame_stride
    train_data = open_dataset("nclt", args.root, train_dates, camera=base.input.camera, frame_stride=stride)
    val_data = open_dataset("nclt", args.root, val_dates, camera=base.input.camera, frame_stride=stride)
    test_data = open_dataset("nclt", args.root, [args.test], camera=base.input.camera, frame_stride=1)
    logger.info("frames: %d train, %d validation, %d test", len(train_data), len(val_data), len(test_data))
    covered = np.flatnonzero(covered_by(train_data.pose, test_data.pose))
    logger.info("test frames covered by training (5 m, 30°): %d of %d", covered.size, len(test_data))
    test_session = read_session(args.root, args.test)  # replayed with each head's measurements
    reports: dict[str, Any] = {}
    train_seconds: dict[str, float] = {}
    heads = args.heads.split(",")
    for head in heads:
        ckpt = out / f"{head}.pt"
        if head == "mc-dropout" and "fixed" in train_seconds:
            derive_head(out / "fixed.pt", "mc-dropout", val_data, ckpt)
            train_seconds[head] = train_seconds["fixed"]
        else:
            config = resolve(
                RegressorConfig,
                base=None,
                overrides=[f"train.seed={args.seed}", f'model.head="{head}"', *args.overrides],
            )
            result = train_model(train_data, val_data, config, ckpt, progress=not args.no_progress)
            train_seconds[head] = result.seconds
            logger.info("%s: trained in %.0f s (%d epochs)", head, result.seconds, result.epochs_run)
        report = evaluate_model(ckpt, test_data, device="cpu" if args.threads else "auto")
        report["training_seconds"] = train_seconds[head]
        if covered.size:
            report["covered"] = evaluate_model(
                ckpt, test_data.subset(covered), device="cpu" if args.threads else "auto", timing_frames=8
            )
        report["other_calibrations"] = other_calibrations(ckpt, val_data, test_data)
        report["fused"] = fused_errors(test_session, ckpt)
        reports[head] = report
        (out / f"{head}.json").write_text(json.dumps(report, indent=2, sort_keys=True) + "\n")
        print(format_report(report), flush=True)
    summary = {
        "date": dt.datetime.now(dt.UTC).strftime("%Y-%m-%d %H:%M UTC"),
        "machine": machine,
        "train": train_dates,
        "val": val_dates,
        "test": args.test,
        "frames": {
            "train": len(train_data),
            "val": len(val_data),
            "test": len(test_data),
            "covered": int(covered.size),
        },
        "load_average_1min": os.getloadavg()[0],
        "input": f"{base.input.crop_height}×{base.input.crop_width}",
        "reports": reports,
    }
    (out / "summary.json").write_text(json.dumps(summary, indent=2, sort_keys=True) + "\n")
    return summary


def other_calibrations(checkpoint: Path, val_data: Any, test_data: Any) -> dict[str, Any]:
    """The test session's consistency had the checkpoint been calibrated another way on the same
    validation frames: every ``train.calibration`` its head takes but the one it has, keyed by it."""
    from relocalize.regressor.calibrate import consistency, pose_errors, resolve_statistic
    from relocalize.regressor.calibrate_model import fit_predictor_calibration
    from relocalize.regressor.checkpoint import load_predictor
    from relocalize.regressor.predict import predict_resized
    from relocalize.regressor.preprocess import load_resized

    cpu = torch.device("cpu")
    model, config = load_predictor(checkpoint)
    head = config.model.head
    stored = resolve_statistic(config.train.calibration, head)
    choices = ["median", "winsorized", *(["likelihood"] if head == "mixture" else [])]
    val_images = load_resized(val_data.loader, len(val_data), config.input)
    test_images = load_resized(test_data.loader, len(test_data), config.input)
    out: dict[str, Any] = {}
    for statistic in (c for c in choices if c != stored):
        fitted = fit_predictor_calibration(
            model, val_images, val_data.pose, config.input, statistic, device=cpu
        )
        mean, cov = predict_resized(model, test_images, config.input, device=cpu)
        out[statistic] = {"fitted": fitted, **consistency(pose_errors(mean, test_data.pose), cov)}
    return out


FUSED_STRATEGIES = ("detect", "robust")


def fused_errors(session: Session, checkpoint: Path) -> dict[str, Any]:
    """The test session replayed with this model's measurements under each of :data:`FUSED_STRATEGIES`
    (the default strategy first; prior = the ground truth at the first frame, PoseNet++'s good prior):
    ATE RMSE and median of the online, smoothed and measurement trajectories, and what the back end did
    with the measurements, keyed by strategy."""
    from relocalize.regressor.predict import predict_session
    from relocalize.replay import ReplayConfig, replay
    from relocalize.replay.config import PriorConfig

    measurements = predict_session(session, checkpoint)
    out: dict[str, Any] = {}
    for strategy in FUSED_STRATEGIES:
        config = ReplayConfig(prior=PriorConfig(mode="truth"), strategy=strategy)
        result = replay(session, measurements, config)
        metrics = result.metrics
        one: dict[str, Any] = {
            k: {
                "rmse_m": metrics["trajectories"][k]["ate"]["translation_m"]["rmse"],
                "median_m": metrics["trajectories"][k]["ate"]["translation_m"]["median"],
            }
            for k in ("online", "smoothed", "measurements", "odometry")
        }
        one["counts"] = metrics["counts"]
        out[strategy] = one
    return out


def _calibration_cell(report: dict[str, Any]) -> str:
    """The stored calibration: a mixture's temperatures, or the scales."""
    m = report.get("mixture_calibration")
    sc = report["calibration_scales"]
    if m and sc["position"] == 1.0 and sc["heading"] == 1.0:
        return (
            f"likelihood: T {m['place_temperature']:.2f} / {m['heading_temperature']:.2f}, "
            f"within-place × {m['within_place_factor']:.2f}"
        )
    return f"scales {sc['position']:.3g} / {sc['heading']:.3g}"


def _other_calibrations_cell(report: dict[str, Any]) -> str:
    others = report.get("other_calibrations") or {}
    if not others:
        return "–"
    return "; ".join(
        f"{name}: {w['pose_nees_mean']:.2f} / {w['pose_nees_median']:.2f} / {w['pose_coverage_68']:.2f}, "
        f"{w['pose_coverage_95']:.2f}, {w['pose_coverage_99']:.2f}"
        for name, w in others.items()
    )


def markdown(summary: dict[str, Any], command: str) -> str:
    f = summary["frames"]
    lines = [
        f"### Regressor uncertainty study on the synthetic world ({summary['date']})",
        "",
        f"Command: `{command}`  ",
        f"Machine: {summary['machine']}. Train sessions {', '.join(summary['train'])} ({f['train']} frames), "
        f"validation / calibration {', '.join(summary['val'])} ({f['val']}), test {summary['test']} "
        f"({f['test']} frames, unseen lighting and season). Small CNN, {summary['input']} upright Cam5 "
        "frames.",
        "",
        "| head | median pos (m) | mean pos (m) | median θ (°) | mean θ (°) | ANEES raw | ANEES cal. "
        "| median NEES cal. | coverage 68/95/99 % (cal.) | calibration "
        "| other calibrations: ANEES / median NEES / coverage "
        "| Spearman σ–err (pos / θ) | ms / image | train s |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---|---|---|---|---:|---:|",
    ]
    for head, r in summary["reports"].items():
        cal, raw = r["calibrated"], r["uncalibrated"]
        rho = (
            f"{r.get('spearman_position_sigma_vs_error', float('nan')):.2f} / "
            f"{r.get('spearman_heading_sigma_vs_error', float('nan')):.2f}"
        )
        ms = r["seconds_per_image"] * 1e3
        if head == "mc-dropout":
            full, eff = r["seconds_per_image_full"] * 1e3, r["seconds_per_image_efficient"] * 1e3
            ms_text = f"{full:.2f} full, {eff:.2f} eff."
        else:
            ms_text = f"{ms:.2f}"
        lines.append(
            f"| {head} | {r['position_error_median_m']:.2f} | {r['position_error_mean_m']:.2f} | "
            f"{r['heading_error_median_deg']:.2f} | {r['heading_error_mean_deg']:.2f} | "
            f"{raw['pose_nees_mean']:.2f} | {cal['pose_nees_mean']:.2f} | {cal['pose_nees_median']:.2f} | "
            f"{cal['pose_coverage_68']:.2f} / {cal['pose_coverage_95']:.2f} / "
            f"{cal['pose_coverage_99']:.2f} | {_calibration_cell(r)} | {_other_calibrations_cell(r)} | "
            f"{rho} | {ms_text} | {r['training_seconds']:.0f} |"
        )
    f_cov = summary["frames"].get("covered", 0)
    lines += [
        "",
        f"On the {f_cov} of {f['test']} test frames whose place and view the training sessions saw (a "
        "training frame within 5 m and 30°: `relocalize.regressor.datasets.covered_by`, PoseNet++'s "
        "evaluation on the overlap of the routes):",
        "",
        "| head | median pos (m) | mean pos (m) | median θ (°) | ANEES cal. | median NEES cal. "
        "| coverage 68/95/99 % (cal.) |",
        "|---|---:|---:|---:|---:|---:|---|",
    ]
    for head, r in summary["reports"].items():
        c = r.get("covered")
        if not c:
            continue
        cal = c["calibrated"]
        lines.append(
            f"| {head} | {c['position_error_median_m']:.2f} | {c['position_error_mean_m']:.2f} | "
            f"{c['heading_error_median_deg']:.2f} | {cal['pose_nees_mean']:.2f} | "
            f"{cal['pose_nees_median']:.2f} | {cal['pose_coverage_68']:.2f} / "
            f"{cal['pose_coverage_95']:.2f} / {cal['pose_coverage_99']:.2f} |"
        )
    lines += [
        "",
        "The whole test session replayed with each head's own measurements (prior = the ground truth at the "
        f"first frame) under the default strategy `{FUSED_STRATEGIES[0]}` and under "
        + ", ".join(f"`{s}`" for s in FUSED_STRATEGIES[1:])
        + "; ATE RMSE / median (m):",
        "",
        "| head | strategy | regressor alone | fused online | fused smoothed | odometry alone "
        "| online / regressor | measurements used / rejected | kidnaps declared / retracted |",
        "|---|---|---|---|---|---|---:|---|---|",
    ]
    for head, r in summary["reports"].items():
        for strategy, fu in r.get("fused", {}).items():
            cell = {k: f"{fu[k]['rmse_m']:.2f} / {fu[k]['median_m']:.2f}" for k in fu if k != "counts"}
            ratio = fu["online"]["rmse_m"] / max(fu["measurements"]["rmse_m"], 1e-9)
            c = fu["counts"]
            lines.append(
                f"| {head} | {strategy} | {cell['measurements']} | {cell['online']} | {cell['smoothed']} "
                f"| {cell['odometry']} | {ratio:.2f} | {c['used']} / {c['rejected']} "
                f"| {c.get('kidnaps_declared', 0)} / {c.get('kidnaps_retracted', 0)} |"
            )
    lines += [
        "",
        "χ²₃: mean 3, median 2.37. Coverage = fraction of test frames inside the 68/95/99 % χ²₃ region of "
        "their calibrated covariance. Gamma fits of the per-image uncertainty (trace of the position "
        "covariance, m²): "
        + "; ".join(
            f"{h} k={r.get('gamma_shape', float('nan')):.2f}, "
            f"scale={r.get('gamma_scale', float('nan')):.3g} m²"
            for h, r in summary["reports"].items()
        )
        + f". Load average at the end: {summary['load_average_1min']:.1f}.",
        "",
    ]
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    d = UncertaintyConfig()
    parser.add_argument("--root", help=f"synthetic NCLT-layout root (default {d.root})")
    parser.add_argument("--out", help=f"output folder (default {d.out})")
    parser.add_argument("--train", help=f"default {d.train}")
    parser.add_argument("--val", help=f"default {d.val}")
    parser.add_argument("--test", help=f"default {d.test}")
    parser.add_argument("--heads", help=f"default {d.heads}")
    parser.add_argument("--frame-stride", type=int, help=f"default {d.frame_stride}")
    parser.add_argument("--threads", type=int, help=f"default {d.threads}")
    parser.add_argument("--seed", type=int, help=f"default {d.seed}")
    parser.add_argument("--set", action="append", default=[], dest="overrides", metavar="KEY=VALUE")
    parser.add_argument("--machine", help="a note on the machine (its description is read from it)")
    parser.add_argument("--markdown", help="also write the markdown block here")
    parser.add_argument("--no-progress", action="store_true", default=None)
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    started = time.perf_counter()
    keys = {f.name for f in dataclasses.fields(UncertaintyConfig)}
    flags = {k: v for k, v in vars(args).items() if k in keys and v is not None}
    flags["command"] = list(argv if argv is not None else sys.argv[1:])
    run(from_dict(UncertaintyConfig, flags))
    logger.info("done in %.0f s", time.perf_counter() - started)
    return 0


if __name__ == "__main__":
    sys.exit(main())
