"""``relocalize evaluate-regressor``: errors, consistency, uncertainty statistics and timing of a model."""

from __future__ import annotations

import argparse
import json

from relocalize.cli.common import root_from_args
from relocalize.cli.train import add_data_arguments


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    parser = subparsers.add_parser(
        "evaluate-regressor",
        help="evaluate a trained regressor against ground truth",
        description="Median and mean position / heading error, NEES and chi-square coverage before and "
        "after calibration, per-image uncertainty with a Gamma fit and Z-score percentiles, correlation "
        "of uncertainty with error, and time per image.",
    )
    add_data_arguments(parser)
    parser.add_argument(
        "--session",
        metavar="DATE",
        help="the test session, YYYY-MM-DD (required for an NCLT-layout ROOT; default: none)",
    )
    parser.add_argument(
        "--split",
        choices=("train", "test"),
        default="test",
        help="Cambridge / 7-Scenes split to evaluate (default test)",
    )
    parser.add_argument("--model", required=True, metavar="CKPT", help="the checkpoint (or ensemble)")
    parser.add_argument("--json", metavar="OUT", help="also write the full report as JSON (default: none)")
    parser.add_argument(
        "--batch-size", type=int, default=64, metavar="N", help="images per forward pass (default 64)"
    )
    parser.add_argument(
        "--mixture-mode-radius", type=float, default=None, metavar="M",
        help="mixture models: evaluate with this model.mixture_mode_radius_m, in m (0: the most probable "
        "anchor; default: the model's)",
    )  # fmt: skip
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from relocalize.errors import ConfigError
    from relocalize.io.atomic import write_text_atomic
    from relocalize.regressor.checkpoint import read_config
    from relocalize.regressor.datasets import open_dataset
    from relocalize.regressor.device import set_threads
    from relocalize.regressor.evaluate import evaluate_model, format_report

    set_threads(args.threads)
    if args.dataset == "nclt" and not args.session:
        raise ConfigError("evaluate-regressor: --session DATE is required for an NCLT-layout ROOT")
    inp = read_config(args.model).input
    data = open_dataset(
        args.dataset,
        root_from_args(args, "evaluate-regressor"),
        [args.session] if args.session else [],
        split=args.split,
        camera=inp.camera,
        frame_stride=args.frame_stride or 1,
        max_frames=args.max_frames,
    )
    report = evaluate_model(
        args.model, data, batch_size=args.batch_size, device=args.device or "auto",
        mixture_mode_radius_m=args.mixture_mode_radius,
    )  # fmt: skip
    print(format_report(report))
    if args.json:
        write_text_atomic(args.json, json.dumps(report, indent=2, sort_keys=True) + "\n")
    return 0
