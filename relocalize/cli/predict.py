"""``relocalize predict``: run a trained regressor over a session's images, write a measurements CSV (and,
for a ``mixture`` model, the modes file beside it: docs/formats.md "Measurement modes")."""

from __future__ import annotations

import argparse

from relocalize.cli.common import add_progress_argument
from relocalize.errors import ConfigError


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    parser = subparsers.add_parser(
        "predict",
        help="predict measurements from a session's images",
        description="Run a trained regressor over every frame of a session's camera and write the "
        "measurements CSV (utime, x, y, theta and the calibrated world-axes covariance), ready for "
        "`relocalize replay --measurements`.",
    )
    parser.add_argument(
        "source", metavar="SOURCE", help="an NCLT-layout root folder, a .mcap file or a rosbag2 bag folder"
    )
    parser.add_argument(
        "--session", metavar="DATE", help="the session, when SOURCE holds several (default: its only one)"
    )
    parser.add_argument("--model", required=True, metavar="CKPT", help="a checkpoint of `relocalize train`")
    parser.add_argument("--out", required=True, metavar="FILE", help="the measurements CSV to write")
    parser.add_argument("--camera", type=int, default=None, help="camera index (default: the model's)")
    parser.add_argument(
        "--batch-size", type=int, default=128, metavar="N", help="images per forward pass (default 128)"
    )
    parser.add_argument(
        "--device",
        choices=("auto", "cpu", "cuda"),
        default="auto",
        help="where to run (default auto: CUDA when available)",
    )
    parser.add_argument(
        "--threads", type=int, default=None, metavar="N", help="CPU threads for torch (default: torch's)"
    )
    parser.add_argument("--uncalibrated", action="store_true", help="write the raw, uncalibrated covariances")
    parser.add_argument(
        "--max-modes",
        type=int,
        default=None,
        metavar="K",
        help="a mixture model's modes per frame, written beside --out (0 … 8; 0: none, the single "
        "Gaussian only) (default 4)",
    )
    add_progress_argument(parser)
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from relocalize.io.csvfiles import write_measurements
    from relocalize.io.measurement_modes import measurement_modes_path
    from relocalize.io.nclt import NcltReadConfig
    from relocalize.io.source import open_source
    from relocalize.regressor.checkpoint import read_config
    from relocalize.regressor.device import set_threads
    from relocalize.regressor.heads import MIXTURE_MAX_MODES
    from relocalize.regressor.predict import predict_session

    if args.max_modes is not None and not 0 <= args.max_modes <= 8:
        raise ConfigError(f"--max-modes: expected 0 … 8 modes per frame, got {args.max_modes}")
    set_threads(args.threads)
    camera = read_config(args.model).input.camera if args.camera is None else args.camera
    session = open_source(args.source, args.session, config=NcltReadConfig(cameras=(camera,)))
    measurements = predict_session(
        session,
        args.model,
        batch_size=args.batch_size,
        device=args.device,
        camera=camera,
        calibrated=not args.uncalibrated,
        max_modes=MIXTURE_MAX_MODES if args.max_modes is None else args.max_modes,
    )
    write_measurements(args.out, measurements)
    print(f"wrote {args.out}: {len(measurements)} measurements from session {session.name} camera {camera}")
    if measurements.modes is not None:
        print(f"wrote {measurement_modes_path(args.out)}: their {len(measurements.modes)} modes")
    return 0
