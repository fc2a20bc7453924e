"""``relocalize ensemble``: several trained checkpoints of one head as one model (a deep ensemble)."""

from __future__ import annotations

import argparse

from relocalize.cli.train import _dates, add_data_arguments


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    from relocalize.regressor.calibrate import CALIBRATION_CHOICES

    parser = subparsers.add_parser(
        "ensemble",
        help="combine trained checkpoints into one calibrated ensemble",
        description="Combine checkpoints of the same head and input (e.g. trained with different seeds) "
        "into one ensemble checkpoint that predict, evaluate-regressor and replay --model read like any "
        "model; its covariance scales are fitted on the validation sessions.",
    )
    add_data_arguments(parser)
    parser.add_argument("--model", required=True, action="append", metavar="CKPT", help="a member (repeat)")
    parser.add_argument("--val-sessions", metavar="D1,...", help="calibration session dates (NCLT layout)")
    parser.add_argument(
        "--split", choices=("train", "test"), default="test",
        help="Cambridge / 7-Scenes split to calibrate on (default test)",
    )  # fmt: skip
    parser.add_argument(
        "--calibration", choices=CALIBRATION_CHOICES, default=None,
        help="the calibration statistic (default: the first member's train.calibration)",
    )  # fmt: skip
    parser.add_argument("--out", required=True, metavar="CKPT", help="the ensemble checkpoint to write")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from relocalize.errors import ConfigError
    from relocalize.regressor.checkpoint import read_config
    from relocalize.regressor.datasets import open_dataset
    from relocalize.regressor.device import set_threads
    from relocalize.regressor.ensemble import build_ensemble

    set_threads(args.threads)
    sessions = _dates(args.val_sessions)
    if args.dataset == "nclt" and not sessions:
        raise ConfigError("ensemble: --val-sessions D1,... is required for an NCLT-layout --data root")
    inp = read_config(args.model[0]).input
    val = open_dataset(
        args.dataset, args.data, sessions, split=args.split, camera=inp.camera,
        frame_stride=args.frame_stride or inp.frame_stride, max_frames=args.max_frames,
    )  # fmt: skip
    fitted = build_ensemble(
        args.model, val, args.out, statistic=args.calibration, device=args.device or "auto"
    )
    parts = ", ".join(f"{k} {v:.4g}" for k, v in fitted.items())
    print(f"ensemble of {len(args.model)} models written to {args.out} (calibrated on {len(val)} frames of "
          f"{val.name}: {parts})")  # fmt: skip
    return 0
