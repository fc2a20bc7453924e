"""Real-data replay: NCLT 2012-01-08 odometry + DSAC* position-only predictions + real ground truth.

The chain, top to bottom (the same as the two documented commands)::

    relocalize import-predictions ROOT/dsacstar_predictions_2012-01-08.csv --position-sigma 10 \\
        --out OUT/dsacstar_measurements_2012-01-08.csv
    relocalize replay ROOT --measurements OUT/dsacstar_measurements_2012-01-08.csv --out OUT

The dataset's own relative odometry (``odometry_mu.csv``, no covariance file, so the configured odometry
noise model applies and is announced), the predictions with a fixed isotropic σ = 10 m, every other
setting at its default. Prints the mean position errors; published on exactly this input: predictions
alone 12.32 m, GODSAC* 8.99 m, the PoseNet++ solver 20.4 m.

Usage::

    .venv/bin/python pipelines/nclt_fixture.py [--root ../shared/fixtures/nclt_2012-01-08]
        [--out out/nclt_fixture] [--set key=value ...] [--outputs tum,estimates,metrics]
"""

from __future__ import annotations

import argparse
import json
import logging
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from relocalize.config import resolve, to_dict
from relocalize.io.csvfiles import read_measurements, read_predictions_csv, write_measurements
from relocalize.io.nclt import read_session
from relocalize.provenance import write_run_record
from relocalize.replay import ReplayConfig, replay, write_outputs

DATE = "2012-01-08"
POSITION_SIGMA_M = 10.0
DEFAULT_ROOT = Path(__file__).resolve().parents[1].parent / "shared" / "fixtures" / f"nclt_{DATE}"


@dataclass(frozen=True)
class NcltFixtureConfig:
    """The script's settings: the fixture's folder, the output folder, and the replay's config (every
    key at its default unless ``--set`` says otherwise; saved as ``OUT/config.toml`` by the replay, and
    the whole of this config as ``OUT/nclt_fixture.toml``)."""

    root: str = str(DEFAULT_ROOT)
    out: str = "out/nclt_fixture"
    replay: ReplayConfig = field(default_factory=ReplayConfig)


def import_predictions(root: Path, out: Path) -> Path:
    """Step 1: predictions (utime,x,y) → a measurements file with σ = 10 m, as
    ``relocalize import-predictions`` does (named so that the report does not take it for its own)."""
    path = out / f"dsacstar_measurements_{DATE}.csv"
    write_measurements(
        path,
        read_predictions_csv(root / f"dsacstar_predictions_{DATE}.csv", position_sigma_m=POSITION_SIGMA_M),
    )
    return path


def run(cfg: NcltFixtureConfig) -> Path:
    """Steps 1–3: import the predictions, replay with the defaults, write the outputs and the run
    record, print the errors; returns the output folder."""
    root, out = Path(cfg.root), Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    write_run_record(out, to_dict(cfg), config_name="nclt_fixture.toml")
    measurements = read_measurements(import_predictions(root, out)).measurements
    session = read_session(root, DATE)
    result = replay(session, measurements, cfg.replay)
    write_outputs(result, out)
    print(summary(result.metrics))
    print(json.dumps(result.metrics["counts"]))
    return out


def summary(metrics: dict[str, Any]) -> str:
    """One line per series: mean and median position error (m)."""
    lines = []
    for name, block in metrics["trajectories"].items():
        t = block["ate"]["translation_m"]
        lines.append(f"{name:13s} mean {t['mean']:6.2f} m   median {t['median']:6.2f} m   (n = {t['n']})")
    counts = metrics["counts"]
    lines.append(
        f"measurements: used {counts['used']}, down-weighted {counts['down_weighted']}, "
        f"rejected {counts['rejected']}; odometry noise: {metrics['odometry_noise']['source']}"
    )
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    parser.add_argument("--root", default=NcltFixtureConfig.root)
    parser.add_argument("--out", default=NcltFixtureConfig.out)
    parser.add_argument("--set", action="append", default=[], dest="overrides", metavar="KEY=VALUE")
    parser.add_argument("--outputs", default="tum,estimates,metrics")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    outputs = "outputs=[" + ",".join(f'"{o}"' for o in args.outputs.split(",")) + "]"
    config = resolve(ReplayConfig, overrides=[outputs, *args.overrides])
    run(NcltFixtureConfig(root=str(args.root), out=str(args.out), replay=config))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
