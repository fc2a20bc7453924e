"""``relocalize predict``: run a trained regressor over a session's images, write a measurements CSV."""

from __future__ import annotations

import argparse

from relocalize.cli.common import add_progress_argument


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
    add_progress_argument(parser)
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from relocalize.io.csvfiles import write_measurements
    from relocalize.io.nclt import NcltReadConfig
    from relocalize.io.source import open_source
    from relocalize.regressor.checkpoint import read_config
    from relocalize.regressor.device import set_threads
    from relocalize.regressor.predict import predict_session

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
    )
    write_measurements(args.out, measurements)
    print(f"wrote {args.out}: {len(measurements)} measurements from session {session.name} camera {camera}")
    return 0
