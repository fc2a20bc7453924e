"""``relocalize train``: train the pose regressor on sessions (or a Cambridge / 7-Scenes scene)."""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

from relocalize.cli.common import add_progress_argument, add_root_argument, dates, root_from_args
from relocalize.regressor.config import BACKBONES, SPATIAL_LSTM_BACKBONES

logger = logging.getLogger(__name__)


def add_data_arguments(parser: argparse.ArgumentParser) -> None:
    """ROOT (``--data ROOT``: deprecated), ``--dataset``, the frame selection, the device and
    ``--no-progress``, shared by train, evaluate-regressor, calibrate and ensemble."""
    add_root_argument(parser, "an NCLT-layout root (real or synthetic), or one Cambridge / 7-Scenes scene")
    parser.add_argument(
        "--dataset",
        choices=("nclt", "cambridge", "7scenes"),
        default="nclt",
        help="the layout of ROOT (default nclt)",
    )
    parser.add_argument(
        "--frame-stride",
        type=int,
        default=None,
        metavar="K",
        help="use every K-th frame (default: the config's input.frame_stride)",
    )
    parser.add_argument(
        "--max-frames",
        type=int,
        default=None,
        metavar="N",
        help="at most N frames per session (default: all, or the config's input.max_frames)",
    )
    parser.add_argument(
        "--device",
        choices=("auto", "cpu", "cuda"),
        default=None,
        help="where to run (default auto: CUDA when available)",
    )
    parser.add_argument(
        "--threads", type=int, default=None, metavar="N", help="CPU threads for torch (default: torch's)"
    )
    add_progress_argument(parser)


_dates = dates  # the name calibrate.py imports


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    parser = subparsers.add_parser(
        "train",
        help="train the pose regressor",
        description="Train a pose regressor (backbone + uncertainty head) on the images and ground truth of "
        "one or more sessions; calibrate its covariances on the validation sessions (or a held-out part of "
        "the training frames) and write a checkpoint (rewritten after every epoch).",
    )
    add_data_arguments(parser)
    parser.add_argument(
        "--sessions",
        metavar="D1,D2",
        help="training session dates, YYYY-MM-DD (required for an NCLT-layout ROOT; default: none)",
    )
    parser.add_argument(
        "--val-sessions",
        metavar="D3,...",
        help="validation session dates (NCLT layout; default: none, a held-out part of the training frames)",
    )
    parser.add_argument(
        "--head",
        choices=("fixed", "mc-dropout", "svgp", "heteroscedastic", "mixture"),
        default=None,
        help="the uncertainty head (default: the config's model.head, fixed)",
    )
    parser.add_argument(
        "--backbone",
        default=None,
        choices=(*BACKBONES, *SPATIAL_LSTM_BACKBONES),
        metavar="NAME",
        help=f"the image backbone: {', '.join(BACKBONES)}; NAME-lstm (e.g. small-lstm) adds the four "
        "spatial LSTMs of Walch et al. after its feature layer (model.lstm_hidden units each); the "
        "torchvision ones need the vision extra (default: the config's model.backbone, small)",
    )
    parser.add_argument("--out", required=True, metavar="CKPT", help="the checkpoint to write")
    parser.add_argument(
        "--config", action="append", default=[], metavar="FILE", help="TOML config file(s) (default: none)"
    )
    parser.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        dest="overrides",
        help="override a config key, e.g. train.epochs=20, repeatable (default: none)",
    )
    parser.add_argument(
        "--seed",
        type=int,
        default=None,
        metavar="S",
        help="training seed (default: the config's train.seed, 0)",
    )
    parser.add_argument(
        "--epochs",
        type=int,
        default=None,
        metavar="N",
        help="epochs (default: the config's train.epochs, 30)",
    )
    parser.add_argument("--resume", action="store_true", help="continue the run stored in --out")
    parser.set_defaults(func=run)


def flag_overrides(args: argparse.Namespace) -> list[str]:
    """Explicit flags as ``key=value`` overrides (they win over --config and --set)."""
    out: list[str] = []
    pairs = (
        ("head", "model.head"),
        ("backbone", "model.backbone"),
        ("device", "train.device"),
        ("seed", "train.seed"),
        ("epochs", "train.epochs"),
        ("frame_stride", "input.frame_stride"),
    )
    for flag, key in pairs:
        value = getattr(args, flag, None)
        if value is not None:
            out.append(f'{key}="{value}"' if isinstance(value, str) else f"{key}={value}")
    return out


def run(args: argparse.Namespace) -> int:
    from relocalize.config import dumps_toml, resolve, to_dict
    from relocalize.errors import ConfigError
    from relocalize.io.atomic import write_text_atomic
    from relocalize.regressor.config import RegressorConfig
    from relocalize.regressor.datasets import PoseImageSet, open_dataset
    from relocalize.regressor.device import set_threads
    from relocalize.regressor.train import train_model

    config = resolve(RegressorConfig, files=args.config, overrides=[*args.overrides, *flag_overrides(args)])
    set_threads(args.threads)
    inp = config.input
    root = root_from_args(args, "train")
    sessions, val_sessions = _dates(args.sessions), _dates(args.val_sessions)
    if args.dataset == "nclt" and not sessions:
        raise ConfigError("train: --sessions D1,D2 is required for an NCLT-layout ROOT")
    max_frames = args.max_frames or inp.max_frames

    def data(dates: list[str]) -> PoseImageSet:
        return open_dataset(
            args.dataset,
            root,
            dates,
            split="train",
            camera=inp.camera,
            frame_stride=inp.frame_stride,
            max_frames=max_frames,
        )

    train_data = data(sessions)
    val_data = data(val_sessions) if val_sessions else None
    out = Path(args.out)
    write_text_atomic(out.with_suffix(".config.toml"), dumps_toml(to_dict(config)))
    result = train_model(
        train_data, val_data, config, out, resume=args.resume, progress=not (args.no_progress or args.quiet)
    )
    last = result.history[-1] if result.history else {}
    if result.mixture_calibration is not None:
        t_place, t_heading, factor = result.mixture_calibration
        calibration = (
            f"place temperature {t_place:.3g}, heading temperature {t_heading:.3g}, within-place variance "
            f"x {factor:.3g}"
        )
    else:
        calibration = f"scales {result.calibration[0]:.3g} (position) {result.calibration[1]:.3g} (heading)"
    print(
        f"wrote {result.checkpoint}: {result.epochs_run} epochs (best {result.best_epoch + 1}), "
        f"validation median {last.get('val_median_position_m', float('nan')):.2f} m / "
        f"{last.get('val_median_heading_deg', float('nan')):.2f} deg, calibration {calibration}, "
        f"{result.seconds:.0f} s"
    )
    return 0
