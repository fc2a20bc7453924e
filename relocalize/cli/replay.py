"""``relocalize replay SOURCE --out DIR``: replay a log through the back end and write the results.

Measurements come from ``--measurements FILE`` (a measurements CSV), ``--model CKPT`` (the regressor run
on the session's images, cached in ``CKPT.cache/``), or else the session's own
(``measurements_<date>.csv`` beside an NCLT log, or the MCAP measurement topic). The flags ``--prior``,
``--prior-offset``, ``--prior-sigmas``, ``--strategy`` and ``--outputs`` are shorthands for config keys;
the order of precedence is defaults ← ``--config`` files ← these flags ← ``--set key=value``. Units:
metres and radians (``--prior-offset DX,DY,DTHETA`` is m, m, rad, while a sweep's prior_bearing_deg and
prior_heading_offset_deg axes are in degrees). Write negative values with ``=``, e.g.
``--prior-offset=-5,0,0``.
"""

from __future__ import annotations

import argparse
import contextlib
import logging
from pathlib import Path
from typing import TYPE_CHECKING

from relocalize.backend.strategies import DEFAULT_STRATEGY, STRATEGIES
from relocalize.cli.common import add_progress_argument
from relocalize.cli.info import add_source_arguments, open_from_args
from relocalize.replay.config import OUTPUTS, ReplayConfig, parse_prior_mode, parse_triple

if TYPE_CHECKING:  # the back end and the readers are imported when the replay runs, not for --help
    from relocalize.types import Measurements, Session

logger = logging.getLogger(__name__)

# Written during the online pass, removed once the outputs are complete (docs/formats.md).
JOURNAL_NAME = "estimates.partial.csv"


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    parser = subparsers.add_parser(
        "replay",
        help="replay a log through the back end (online + smoothed estimates, metrics, report)",
        description=__doc__.split("\n\n")[1] if __doc__ else None,
    )
    add_source_arguments(parser)
    parser.add_argument("--out", required=True, metavar="DIR", help="output folder")
    src = parser.add_mutually_exclusive_group()
    src.add_argument(
        "--measurements", metavar="FILE",
        help="a measurements CSV (covariance in world axes) (default: the session's own measurements)",
    )  # fmt: skip
    src.add_argument(
        "--model", metavar="CKPT",
        help="a regressor checkpoint, run on the session's images (cached in CKPT.cache/) (default: none)",
    )  # fmt: skip
    parser.add_argument(
        "--max-modes", type=int, default=None, metavar="K",
        help="with --model: a mixture model's modes per frame, fused by the max-mixture factor (0 … 8; "
        "0: the single Gaussian only) (default 4)",
    )  # fmt: skip
    parser.add_argument(
        "--no-model-cache", action="store_true",
        help="with --model: predict again instead of reading or writing CKPT.cache/",
    )  # fmt: skip
    parser.add_argument(
        "--prior", metavar="MODE", help="first (default) | truth | none | X,Y,THETA (m, m, rad, world frame)"
    )
    parser.add_argument(
        "--prior-offset", metavar="DX,DY,DTHETA",
        help="added to the prior in world axes, in m, m, rad (not degrees) (default: 0,0,0)",
    )  # fmt: skip
    parser.add_argument(
        "--prior-sigmas", metavar="SX,SY,STHETA",
        help="prior standard deviations in m, m, rad (default: the prior mode's, prior.sigmas)",
    )  # fmt: skip
    parser.add_argument(
        "--strategy",
        metavar="NAME",
        help=f"outlier-handling preset: {' | '.join(STRATEGIES)} (default: {DEFAULT_STRATEGY})",
    )
    parser.add_argument(
        "--config", metavar="FILE", action="append", default=[], help="TOML config file(s) (default: none)"
    )
    parser.add_argument(
        "--set", metavar="KEY=VALUE", action="append", default=[], dest="overrides",
        help="override a key of ReplayConfig, repeatable (default: none)",
    )  # fmt: skip
    parser.add_argument(
        "--outputs", metavar="LIST", help=f"comma-separated subset of {','.join(OUTPUTS)} (default: all)"
    )
    add_progress_argument(parser)
    parser.set_defaults(func=run)


def flag_overrides(args: argparse.Namespace) -> list[str]:
    """The shorthand flags as ``key=value`` overrides (TOML values)."""
    out: list[str] = []
    if args.prior is not None:
        parse_prior_mode(args.prior)
        out.append(f'prior.mode="{args.prior}"')
    if args.prior_offset is not None:
        out.append(f"prior.offset={list(parse_triple(args.prior_offset, '--prior-offset'))}")
    if args.prior_sigmas is not None:
        out.append(f"prior.sigmas={list(parse_triple(args.prior_sigmas, '--prior-sigmas'))}")
    if args.strategy is not None:
        out.append(f'strategy="{args.strategy}"')
    if args.outputs is not None:
        names = [n.strip() for n in args.outputs.split(",") if n.strip()]
        out.append("outputs=[" + ",".join(f'"{n}"' for n in names) + "]")
    # The library is quiet by default; the command line shows a progress bar on long replays.
    out.append("progress=false" if args.no_progress or getattr(args, "quiet", False) else "progress=true")
    return out


def load_measurements(args: argparse.Namespace, session: Session, config: ReplayConfig) -> Measurements:
    """The measurements the flags name (file, model or the session's own)."""
    if args.measurements is not None:
        from relocalize.io.csvfiles import read_measurements

        sigmas = config.measurements.fallback_sigmas
        fallback = (
            None
            if sigmas is None
            else [[s * s if i == j else 0.0 for j in range(3)] for i, s in enumerate(sigmas)]
        )
        found = read_measurements(args.measurements, fallback_covariance=fallback)
        for note in found.notes:
            logger.info("%s", note)
        return found.measurements
    if args.model is not None:
        from relocalize.regressor.heads import MIXTURE_MAX_MODES
        from relocalize.regressor.predict import cached_predict_session, predict_session

        given = getattr(args, "max_modes", None)
        max_modes = MIXTURE_MAX_MODES if given is None else int(given)
        if not 0 <= max_modes <= 8:
            from relocalize.errors import ConfigError

            raise ConfigError(f"--max-modes: expected 0 … 8 modes per frame, got {max_modes}")
        if getattr(args, "no_model_cache", False):
            return predict_session(session, args.model, max_modes=max_modes)
        return cached_predict_session(session, args.model, max_modes=max_modes)
    if session.measurements is None:
        from relocalize.errors import MissingInputError

        raise MissingInputError(
            f"{args.source}: the session has no measurements; give --measurements FILE or --model CKPT"
        )
    return session.measurements


def run(args: argparse.Namespace) -> int:
    from relocalize.config import resolve
    from relocalize.io.atomic import check_output_dir, removing_new_files_on_error
    from relocalize.replay import replay, write_outputs
    from relocalize.replay.outputs import output_file_names

    config = resolve(ReplayConfig, files=args.config, overrides=[*flag_overrides(args), *args.overrides])
    config = config.resolved()
    # Checked before anything is read or written: a bad --out fails in a second, leaving nothing.
    out = check_output_dir(args.out, files=(*output_file_names(config.outputs), JOURNAL_NAME))
    session = open_from_args(args)
    for note in session.notes:
        logger.info("%s: %s", session.name, note)
    measurements = load_measurements(args, session, config)
    # The online estimates are journaled frame by frame: an interrupted replay keeps what it computed;
    # a failed one leaves the folder as it was.
    journal = out / JOURNAL_NAME
    existed = out.is_dir()
    try:
        with removing_new_files_on_error(out):
            result = replay(session, measurements, config, journal=journal)
            write_outputs(result, out)
            if "report" in config.outputs:
                from relocalize.report import write_report

                write_report(out)
    except KeyboardInterrupt:
        raise KeyboardInterrupt(_kept_after_interrupt(journal, remove_folder=not existed)) from None
    journal.unlink(missing_ok=True)  # the complete estimates.csv is written
    _summary(result.metrics, result.counts, out)
    return 0


def _kept_after_interrupt(journal: Path, *, remove_folder: bool) -> str:
    """What an interrupted replay leaves: the journal's rows, or nothing (an empty journal is removed,
    and its folder too when this replay created it)."""
    try:
        with journal.open(encoding="utf-8") as f:
            rows = sum(1 for _ in f) - 1
    except OSError:
        rows = 0
    if rows > 0:
        return f"the online estimates of {rows} frames kept in {journal}"
    journal.unlink(missing_ok=True)
    if remove_folder:
        with contextlib.suppress(OSError):
            journal.parent.rmdir()  # only when empty
    return "no frame was replayed; nothing kept"


def _summary(metrics: dict[str, object], counts: dict[str, int | None], out: Path) -> None:
    trajectories = metrics.get("trajectories")
    parts = []
    if isinstance(trajectories, dict):
        for name in ("online", "smoothed", "measurements", "odometry"):
            block = trajectories.get(name)
            if isinstance(block, dict) and isinstance(block.get("ate"), dict):
                mean = block["ate"].get("translation_m") or {}
                if isinstance(mean, dict) and mean.get("mean") is not None:
                    parts.append(f"{name} {mean['mean']:.2f} m")
    counted = ", ".join(f"{k.replace('_', ' ')} {v}" for k, v in counts.items() if k in _SHOWN and v)
    print(f"replay written to {out}" + (f"; mean position error: {', '.join(parts)}" if parts else ""))
    if counted:
        print(f"measurements: {counted}")


_SHOWN = ("frames", "used", "down_weighted", "rejected", "dropped_outside_odometry", "recoveries")
