"""``relocalize import-predictions PRED.csv --position-sigma S --out measurements.csv``.

Turns a relocalizer's predictions file (``utime,x,y`` or ``utime,x,y,theta``; header optional) into a
measurements CSV with one fixed covariance: diag(σ², σ²) for the position, σθ² for the heading when the
file has one (``--heading-sigma``, required then). Position-only predictions stay position-only (empty
theta and θ covariance fields), which the back end turns into translation-only factors.

hloc / COLMAP-style pose files (``name qw qx qy qz tx ty tz``, world-to-camera; detected by shape or
named with ``--format hloc``) become full-pose measurements of base_link, projected to the plane, with
the image times, model-to-world transform and camera mounting the user gives (docs/formats.md).

A relocalizer that reports several hypotheses per image gives them with ``--modes FILE``: rows
``utime,mode,weight,x,y[,theta]`` (each utime a prediction's, modes 0, 1, … most probable first, a
prediction's weights summing to at most 1), each taking the same σ as the predictions, or a modes file
in the project's own form (``utime,mode,weight,x,y,theta,cxx,cxy,cxt,cyy,cyt,ctt``). They are written
beside the measurements (``X.modes.csv`` for ``--out X.csv``); the predictions file stays each
image's single Gaussian.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np

from relocalize.cli.common import add_progress_argument
from relocalize.config import check_sigma
from relocalize.errors import ConfigError
from relocalize.io import hloc
from relocalize.io.csvfiles import read_predictions_csv, write_measurements
from relocalize.io.hloc import Rigid3, Similarity3
from relocalize.io.measurement_modes import measurement_modes_path, read_prediction_modes
from relocalize.types import Measurements


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    parser = subparsers.add_parser(
        "import-predictions",
        help="turn a predictions CSV (utime,x,y[,theta]) or an hloc pose file into a measurements "
        "file with a fixed σ",
        description=__doc__.split("\n\n")[1] if __doc__ else None,
    )
    parser.add_argument(
        "predictions",
        metavar="PRED",
        help="utime,x,y[,theta] rows (world frame), or an hloc pose file (name qw qx qy qz tx ty tz)",
    )
    parser.add_argument("--position-sigma", type=float, required=True, metavar="M", help="σ of x and y (m)")
    parser.add_argument(
        "--heading-sigma",
        type=float,
        metavar="RAD",
        help="σ of θ (rad); required when the file has θ (default: none, position-only)",
    )
    parser.add_argument("--out", required=True, metavar="FILE", help="the measurements CSV to write")
    parser.add_argument(
        "--modes",
        metavar="FILE",
        help="the predictions' weighted modes: utime (µs),mode,weight,x,y (m)[,theta (rad)] rows taking the "
        "σ above, or the project's modes CSV; written beside --out (default: none, one mode per prediction)",
    )
    add_pose_file_arguments(parser)
    add_progress_argument(parser, shows_progress=False)
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    check_sigma_flags(args)
    if _is_pose_file(args):
        return _write(args, pose_file_measurements(args), "an hloc pose file")
    _refuse_pose_file_flags(args)
    measurements = with_modes(
        args,
        read_predictions_csv(
            args.predictions, position_sigma_m=args.position_sigma, heading_sigma_rad=args.heading_sigma
        ),
    )
    write_measurements(Path(args.out), measurements)
    kind = "position-only" if not measurements.has_heading.any() else "full-pose"
    print(f"wrote {len(measurements)} {kind} measurements to {args.out}{_modes_note(args, measurements)}")
    return 0


def with_modes(args: argparse.Namespace, measurements: Measurements) -> Measurements:
    """``measurements`` with the modes of ``--modes`` (unchanged without it)."""
    if args.modes is None:
        return measurements
    modes = read_prediction_modes(
        args.modes, measurements, position_sigma_m=args.position_sigma, heading_sigma_rad=args.heading_sigma
    )
    m = measurements
    return Measurements(m.utime, m.pose, m.covariance, name=m.name, modes=modes)


def _modes_note(args: argparse.Namespace, measurements: Measurements) -> str:
    if measurements.modes is None:
        return ""
    return f" and their {len(measurements.modes)} modes to {measurement_modes_path(args.out)}"


def check_sigma_flags(args: argparse.Namespace) -> None:
    """``--position-sigma`` and ``--heading-sigma`` as standard deviations (positive, finite, their
    squares finite variances), before any file is read.

    Raises:
        ConfigError: naming the flag and the value.
    """
    check_sigma(args.position_sigma, "--position-sigma")
    if args.heading_sigma is not None:
        check_sigma(args.heading_sigma, "--heading-sigma")


# ---------------------------------------------------------------------------------------------------------
# hloc / COLMAP-style pose files

_POSE_FILE_FLAGS = ("image_times", "similarity", "up_axis", "world_frame", "camera_to_base")


def add_pose_file_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of an hloc pose file import (docs/cli.md "import-predictions")."""
    parser.add_argument(
        "--format",
        choices=("auto", "csv", "hloc"),
        default="auto",
        help="the input's format (default: auto, an hloc pose file by the shape of its first line)",
    )
    group = parser.add_argument_group("hloc pose files (name qw qx qy qz tx ty tz, world-to-camera)")
    group.add_argument(
        "--image-times",
        metavar="FILE",
        help="name,utime lines mapping each image name to its time (µs) "
        "(default: the names carry it, NCLT's <utime>.tiff)",
    )
    frame = group.add_mutually_exclusive_group()
    frame.add_argument(
        "--similarity",
        metavar="S,X,Y,Z,ROLL,PITCH,YAW|FILE",
        help="the model's frame in the log's world frame: scale (m per model unit), translation (m) and "
        "rotation R = Rz(yaw)·Ry(pitch)·Rx(roll) (deg), or a file with the 4×4 [sR t; 0 1] "
        "(default: identity, the model is in the log's frame)",
    )
    frame.add_argument(
        "--up-axis",
        choices=("+x", "-x", "+y", "-y", "+z", "-z"),
        help="the model's up axis, turned onto the log's up (write --up-axis=-y); needs --world-frame "
        "(default: none)",
    )
    group.add_argument(
        "--world-frame",
        choices=("NED", "ENU"),
        help="the log's world frame, for --up-axis (NED: up is -z; ENU: up is +z) (default: none)",
    )
    group.add_argument(
        "--camera-to-base",
        metavar="X,Y,Z,ROLL,PITCH,YAW|FILE",
        help="base_T_camera, the camera's pose on base_link: position (m) and rotation "
        "R = Rz(yaw)·Ry(pitch)·Rx(roll) (deg), or a file with the 4×4 [R t; 0 1] "
        "(default: identity, the camera is base_link)",
    )


def _is_pose_file(args: argparse.Namespace) -> bool:
    if args.format != "auto":
        return bool(args.format == "hloc")
    return hloc.looks_like_pose_file(args.predictions)


def _refuse_pose_file_flags(args: argparse.Namespace) -> None:
    given = [f"--{k.replace('_', '-')}" for k in _POSE_FILE_FLAGS if getattr(args, k, None) is not None]
    if given:
        raise ConfigError(
            f"{args.predictions}: {', '.join(given)} apply to hloc pose files only; this file is read as "
            "a predictions CSV (utime,x,y[,theta]); give --format hloc if it is a pose file"
        )


def pose_file_measurements(args: argparse.Namespace) -> Measurements:
    """The measurements of the pose file ``args.predictions`` under the flags' transforms."""
    if args.heading_sigma is None:
        raise ConfigError(
            f"{args.predictions}: the poses of an hloc pose file have headings; give --heading-sigma RAD"
        )
    if args.up_axis is not None and args.world_frame is None:
        raise ConfigError("--up-axis needs --world-frame NED|ENU (the log's world frame)")
    if args.world_frame is not None and args.up_axis is None:
        raise ConfigError("--world-frame is used only with --up-axis")
    if args.up_axis is not None:
        world_S_model = hloc.similarity_from_up_axis(args.up_axis, args.world_frame)
    elif args.similarity is not None:
        world_S_model = _similarity(args.similarity)
    else:
        world_S_model = hloc.Similarity3()
    base_T_camera = hloc.Rigid3() if args.camera_to_base is None else _camera_to_base(args.camera_to_base)
    times = None if args.image_times is None else hloc.read_image_times(args.image_times)
    return hloc.measurements_from_pose_file(
        args.predictions,
        position_sigma_m=args.position_sigma,
        heading_sigma_rad=args.heading_sigma,
        image_times=times,
        world_S_model=world_S_model,
        base_T_camera=base_T_camera,
    )


def _numbers(text: str, count: int, flag: str, spelled: str) -> list[float] | None:
    """``count`` comma-separated finite numbers, None when ``text`` names an existing file."""
    if Path(text).is_file():
        return None
    fields = text.split(",")
    try:
        values = [float(f) for f in fields]
    except ValueError:
        values = []
    if len(values) != count or not all(math.isfinite(v) for v in values):
        raise ConfigError(f"{flag}: expected {spelled} or a 4×4 matrix file, found {text!r}")
    return values


def _similarity(text: str) -> Similarity3:
    values = _numbers(text, 7, "--similarity", "S,X,Y,Z,ROLL,PITCH,YAW (scale, m, deg)")
    if values is None:
        return hloc.similarity_from_matrix(hloc.read_matrix4(text), f"--similarity {text}")
    scale, x, y, z, roll, pitch, yaw = values
    if not scale > 0:
        raise ConfigError(f"--similarity: the scale must be positive, found {scale!r}")
    rotation = hloc.rotation_from_rpy(*(math.radians(a) for a in (roll, pitch, yaw)))
    return hloc.Similarity3(scale, rotation, np.array([x, y, z]))


def _camera_to_base(text: str) -> Rigid3:
    values = _numbers(text, 6, "--camera-to-base", "X,Y,Z,ROLL,PITCH,YAW (m, deg)")
    if values is None:
        return hloc.rigid_from_matrix(hloc.read_matrix4(text), f"--camera-to-base {text}")
    x, y, z, roll, pitch, yaw = values
    rotation = hloc.rotation_from_rpy(*(math.radians(a) for a in (roll, pitch, yaw)))
    return hloc.Rigid3(rotation, np.array([x, y, z]))


def _write(args: argparse.Namespace, measurements: Measurements, source: str) -> int:
    measurements = with_modes(args, measurements)
    write_measurements(Path(args.out), measurements)
    note = _modes_note(args, measurements)
    print(f"wrote {len(measurements)} full-pose measurements from {source} to {args.out}{note}")
    return 0
