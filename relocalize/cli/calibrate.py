"""``relocalize calibrate``: fit a trained checkpoint's calibration anew on held-out sessions."""

from __future__ import annotations

import argparse

from relocalize.cli.train import _dates, add_data_arguments


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    from relocalize.regressor.calibrate import CALIBRATION_CHOICES

    parser = subparsers.add_parser(
        "calibrate",
        help="fit a trained model's (or ensemble's) calibration anew on held-out sessions",
        description="Copy a finished checkpoint (one model or an ensemble) with its calibration fitted on "
        "the given sessions, the weights unchanged: e.g. on more held-out sessions than training "
        "had, or with another statistic. The sessions must not be ones the model trained on.",
    )
    add_data_arguments(parser)
    parser.add_argument("--model", required=True, metavar="CKPT", help="the trained checkpoint")
    parser.add_argument("--val-sessions", metavar="D1,...", help="calibration session dates (NCLT layout)")
    parser.add_argument(
        "--split", choices=("train", "test"), default="test",
        help="Cambridge / 7-Scenes split to calibrate on (default test)",
    )  # fmt: skip
    parser.add_argument(
        "--calibration", choices=CALIBRATION_CHOICES, default=None,
        help="the calibration (default: the checkpoint's train.calibration; docs/regressor.md)",
    )  # fmt: skip
    parser.add_argument("--out", required=True, metavar="CKPT", help="the calibrated checkpoint to write")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from relocalize.errors import ConfigError
    from relocalize.regressor.checkpoint import read_config
    from relocalize.regressor.datasets import open_dataset
    from relocalize.regressor.device import set_threads
    from relocalize.regressor.train import recalibrate

    set_threads(args.threads)
    sessions = _dates(args.val_sessions)
    if args.dataset == "nclt" and not sessions:
        raise ConfigError("calibrate: --val-sessions D1,... is required for an NCLT-layout --data root")
    inp = read_config(args.model).input
    val = open_dataset(
        args.dataset, args.data, sessions, split=args.split, camera=inp.camera,
        frame_stride=args.frame_stride or inp.frame_stride, max_frames=args.max_frames,
    )  # fmt: skip
    fitted = recalibrate(args.model, val, args.out, statistic=args.calibration, device=args.device or "auto")
    parts = ", ".join(f"{k} {v:.4g}" for k, v in fitted.items())
    print(f"{args.out}: calibrated on {len(val)} frames of {val.name} ({parts})")
    return 0
