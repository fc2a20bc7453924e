"""``relocalize ensemble``: several trained checkpoints of one head as one model (a deep ensemble)."""

from __future__ import annotations

import argparse

from relocalize.cli.calibrate import add_calibration_arguments, calibration_data, describe


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    parser = subparsers.add_parser(
        "ensemble",
        help="combine trained checkpoints into one calibrated ensemble",
        description="Combine checkpoints of the same head and input (e.g. trained with different seeds) "
        "into one ensemble checkpoint that predict, evaluate-regressor and replay --model read like any "
        "model; its calibration is fitted on the validation sessions.",
    )
    add_calibration_arguments(parser, "the first member's train.calibration")
    parser.add_argument("--model", required=True, action="append", metavar="CKPT", help="a member (repeat)")
    parser.add_argument("--out", required=True, metavar="CKPT", help="the ensemble checkpoint to write")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from relocalize.regressor.ensemble_build import build_ensemble

    val = calibration_data(args, args.model[0], "ensemble")
    fitted = build_ensemble(
        args.model, val, args.out, statistic=args.calibration, device=args.device or "auto"
    )
    print(f"ensemble of {len(args.model)} models written to {args.out} (calibrated on {len(val)} frames of "
          f"{val.name}: {describe(fitted)})")  # fmt: skip
    return 0
