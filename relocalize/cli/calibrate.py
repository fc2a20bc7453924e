"""``relocalize calibrate``: fit a trained checkpoint's calibration anew on held-out sessions.

Also the calibration arguments and data that ``relocalize ensemble`` shares.
"""

from __future__ import annotations

import argparse
from typing import Any

from relocalize.cli.common import dates, root_from_args
from relocalize.cli.train import add_data_arguments


def add_calibration_arguments(parser: argparse.ArgumentParser, default_from: str) -> None:
    """The data and calibration flags of a command that calibrates on held-out frames."""
    from relocalize.regressor.calibrate import CALIBRATION_CHOICES

    add_data_arguments(parser)
    parser.add_argument(
        "--val-sessions",
        metavar="D1,...",
        help="calibration session dates, YYYY-MM-DD (required for an NCLT-layout ROOT; default: none)",
    )
    parser.add_argument(
        "--split", choices=("train", "test"), default="test",
        help="Cambridge / 7-Scenes split to calibrate on (default test)",
    )  # fmt: skip
    parser.add_argument(
        "--calibration", choices=CALIBRATION_CHOICES, default=None,
        help=f"the calibration (default: {default_from}; docs/regressor.md)",
    )  # fmt: skip


def calibration_data(args: argparse.Namespace, model: str, command: str) -> Any:
    """The held-out frames named by :func:`add_calibration_arguments`' flags, read as ``model`` was
    trained (camera, frame stride); a ConfigError without sessions for an NCLT-layout root."""
    from relocalize.errors import ConfigError
    from relocalize.regressor.checkpoint import read_config
    from relocalize.regressor.datasets import open_dataset
    from relocalize.regressor.device import set_threads

    set_threads(args.threads)
    sessions = dates(args.val_sessions)
    root = root_from_args(args, command)
    if args.dataset == "nclt" and not sessions:
        raise ConfigError(f"{command}: --val-sessions D1,... is required for an NCLT-layout ROOT")
    inp = read_config(model).input
    return open_dataset(
        args.dataset, root, sessions, split=args.split, camera=inp.camera,
        frame_stride=args.frame_stride or inp.frame_stride, max_frames=args.max_frames,
    )  # fmt: skip


def describe(fitted: dict[str, float]) -> str:
    """``name value, …`` of what a calibration fitted."""
    return ", ".join(f"{k} {v:.4g}" for k, v in fitted.items())


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    parser = subparsers.add_parser(
        "calibrate",
        help="fit a trained model's (or ensemble's) calibration anew on held-out sessions",
        description="Copy a finished checkpoint (one model or an ensemble) with its calibration fitted on "
        "the given sessions, the weights unchanged: e.g. on more held-out sessions than training "
        "had, or with another statistic. The sessions must not be ones the model trained on.",
    )
    add_calibration_arguments(parser, "the checkpoint's train.calibration")
    parser.add_argument("--model", required=True, metavar="CKPT", help="the trained checkpoint")
    parser.add_argument("--out", required=True, metavar="CKPT", help="the calibrated checkpoint to write")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from relocalize.regressor.calibrate_model import recalibrate

    val = calibration_data(args, args.model, "calibrate")
    fitted = recalibrate(args.model, val, args.out, statistic=args.calibration, device=args.device or "auto")
    print(f"{args.out}: calibrated on {len(val)} frames of {val.name} ({describe(fitted)})")
    return 0
