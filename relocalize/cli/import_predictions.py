"""``relocalize import-predictions PRED.csv --position-sigma S --out measurements.csv``.

Turns a relocalizer's predictions file (``utime,x,y`` or ``utime,x,y,theta``; header optional) into a
measurements CSV with one fixed covariance: diag(σ², σ²) for the position, σθ² for the heading when the
file has one (``--heading-sigma``, required then). Position-only predictions stay position-only (empty
theta and θ covariance fields), which the back end turns into translation-only factors.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from relocalize.io.csvfiles import read_predictions_csv, write_measurements


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    parser = subparsers.add_parser(
        "import-predictions",
        help="turn a predictions CSV (utime,x,y[,theta]) into a measurements file with a fixed σ",
        description=__doc__.split("\n\n")[1] if __doc__ else None,
    )
    parser.add_argument("predictions", metavar="PRED.csv", help="utime,x,y[,theta] rows (world frame)")
    parser.add_argument("--position-sigma", type=float, required=True, metavar="M", help="σ of x and y (m)")
    parser.add_argument("--heading-sigma", type=float, metavar="RAD", help="σ of θ (rad), if the file has θ")
    parser.add_argument("--out", required=True, metavar="FILE", help="the measurements CSV to write")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    measurements = read_predictions_csv(
        args.predictions, position_sigma_m=args.position_sigma, heading_sigma_rad=args.heading_sigma
    )
    write_measurements(Path(args.out), measurements)
    kind = "position-only" if not measurements.has_heading.any() else "full-pose"
    print(f"wrote {len(measurements)} {kind} measurements to {args.out}")
    return 0
