"""``relocalize evaluate EST REF``: ATE, heading error and RPE with evo's definitions (TUM or KITTI files)."""

from __future__ import annotations

import argparse
import json
from typing import TYPE_CHECKING

from relocalize.cli.common import add_progress_argument
from relocalize.errors import ConfigError

if TYPE_CHECKING:  # imported when the command runs, not for its --help
    from relocalize.evaluation import EvaluationConfig, MetricResult, TrajectoryEvaluation
    from relocalize.io.kitti import PoseFormat
    from relocalize.types import PoseSeries


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    parser = subparsers.add_parser(
        "evaluate",
        help="ATE / RPE of a TUM or KITTI trajectory against a reference (evo's definitions)",
        description="APE (translation part = ATE, and heading angle) and RPE of EST against REF with evo's "
        "definitions and statistics. Poses are associated by nearest time as evo does; --align se2 is a "
        "planar Umeyama (evo's -a on planar data when the fit is a proper rotation; a mirrored estimate is "
        "reported, not hidden). Each file is TUM (8 fields a line) or KITTI (12 numbers a line, camera "
        "axes: the planar pose is (z, -x), the positions of evo's --project_to_plane xz, with the heading "
        "of the camera's z axis); a KITTI file takes its times from --times or --period.",
    )
    parser.add_argument("estimate", metavar="EST", help="the estimated trajectory (TUM or KITTI)")
    parser.add_argument("reference", metavar="REF", help="the reference trajectory (TUM or KITTI)")
    parser.add_argument(
        "--format",
        choices=("auto", "tum", "kitti"),
        default="auto",
        help="format of both files (default auto: by the field count of each file's first pose line)",
    )
    parser.add_argument(
        "--times",
        metavar="FILE",
        help="KITTI: the times file (KITTI's times.txt, one time in seconds per pose) of every KITTI input "
        "(default: none; a KITTI input needs --times or --period)",
    )
    parser.add_argument(
        "--period",
        type=float,
        metavar="S",
        help="KITTI without --times: pose i is at i × S seconds (default: none)",
    )
    parser.add_argument(
        "--align", choices=("none", "se2"), default="none", help="alignment before the APE (default none)"
    )
    parser.add_argument(
        "--rpe-delta",
        action="append",
        metavar="DELTA",
        help="RPE pair distance: a number and a unit f (frames), m (metres), d (degrees) or r (radians); "
        "repeatable; default 1f and 10m",
    )
    parser.add_argument(
        "--all-pairs", action="store_true", help="RPE over overlapping pairs (evo --all_pairs)"
    )
    parser.add_argument(
        "--t-max-diff",
        type=float,
        default=0.01,
        metavar="S",
        help="association tolerance in seconds (default 0.01 s)",
    )
    parser.add_argument(
        "--t-offset",
        type=float,
        default=0.0,
        metavar="S",
        help="seconds added to the estimate's stamps (default 0 s)",
    )
    parser.add_argument("--json", metavar="OUT", help="also write the results as JSON to OUT (default: none)")
    add_progress_argument(parser, shows_progress=False)
    parser.set_defaults(func=run)


def _config(args: argparse.Namespace) -> EvaluationConfig:
    from relocalize.evaluation import EvaluationConfig

    if args.t_max_diff < 0:
        raise ConfigError(f"--t-max-diff must be ≥ 0, got {args.t_max_diff}")
    return EvaluationConfig(
        align=args.align,
        max_time_diff_us=round(args.t_max_diff * 1e6),
        time_offset_us=round(args.t_offset * 1e6),
        rpe_deltas=tuple(args.rpe_delta) if args.rpe_delta else EvaluationConfig.rpe_deltas,
        rpe_all_pairs=args.all_pairs,
    )


def _row(label: str, result: MetricResult) -> str:
    s = result.statistics
    return (
        f"{label:<22} {result.unit:>4} {s.n:>7d} {s.rmse:>10.4f} {s.mean:>10.4f} {s.median:>10.4f} "
        f"{s.std:>10.4f} {s.min:>10.4f} {s.max:>10.4f}"
    )


def format_table(result: TrajectoryEvaluation) -> str:
    """The evaluation as a fixed-width table, one metric per line."""
    head = f"{'metric':<22} {'unit':>4} {'n':>7} " + " ".join(
        f"{k:>10}" for k in ("rmse", "mean", "median", "std", "min", "max")
    )
    lines = [
        head,
        _row("ATE (APE translation)", result.ape_translation),
        _row("APE heading", result.ape_heading),
    ]
    for trans, heading in result.rpe:
        label = trans.delta.label if trans.delta else ""
        lines.append(_row(f"RPE {label} translation", trans))
        lines.append(_row(f"RPE {label} heading", heading))
    return "\n".join(lines)


def read_inputs(args: argparse.Namespace) -> tuple[PoseSeries, PoseSeries]:
    """The estimate and reference the arguments name; --times / --period must serve a KITTI input."""
    from relocalize.io.kitti import detect_format, read_pose_file

    formats: list[PoseFormat] = [
        args.format if args.format != "auto" else detect_format(p) for p in (args.estimate, args.reference)
    ]
    if "kitti" not in formats and (args.times is not None or args.period is not None):
        raise ConfigError("--times and --period apply to KITTI files; both inputs are TUM files")
    est, ref = (
        read_pose_file(p, f, times=args.times, period_s=args.period)
        for p, f in zip((args.estimate, args.reference), formats, strict=True)
    )
    return est, ref


def run(args: argparse.Namespace) -> int:
    from relocalize.evaluation import evaluate_trajectory
    from relocalize.io.atomic import write_text_atomic

    config = _config(args)
    est, ref = read_inputs(args)
    result = evaluate_trajectory(est, ref, config)
    print(
        f"{args.estimate} vs {args.reference}: {result.n_associated} associated poses "
        f"({result.n_estimate} estimated, {result.n_reference} reference), alignment {config.align}"
    )
    if result.alignment is not None and result.alignment.reflection_detected:
        print(
            "warning: the estimate is a mirror image of the reference (the best planar fit is a reflection); "
            "check the frames' handedness (NED vs ENU). evo's 3-D alignment would hide this with a 180° flip."
        )
    print(format_table(result))
    for label, reason in result.rpe_skipped:
        print(f"RPE {label} skipped: {reason}")
    if args.json:
        data = {"estimate": str(args.estimate), "reference": str(args.reference), **result.as_dict()}
        write_text_atomic(args.json, json.dumps(data, indent=2) + "\n")
        print(f"wrote {args.json}")
    return 0
