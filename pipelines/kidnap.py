"""Kidnapped-robot experiment (Fox, Burgard & Thrun 1999) on synthetic sessions, per back-end strategy.

    .venv/bin/python pipelines/kidnap.py --out out/kidnap [--workers 2] [--set key=value ...]

Steps, top to bottom:

1. ``run_study`` (relocalize.experiments.kidnap): sessions with random teleports and kidnap-free sessions,
   made in memory without rendering, each replayed with every strategy → events.csv, runs.csv,
   summary.json, config.toml.
2. ``figure_recovery_cdf``: the time to recover of the ordinary teleports, per strategy (unrecovered
   events at the right edge).
3. ``figure_example``: one teleport session replayed with ``none``, ``robust`` and ``detect``: position
   error against time with the teleports and the declared kidnaps.
4. ``markdown``: OUT/kidnap.md — the table with the command, date and machine, to append to
   docs/results.md; the machine's description in OUT/machine.json.

``--config FILE`` and ``--set key=value`` set keys of the study
(:class:`relocalize.experiments.kidnap.KidnapStudyConfig`, saved as OUT/config.toml); ``--workers``
is ``--set workers=N`` placed before the other ``--set``.
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import shlex
import sys
from collections.abc import Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from relocalize.config import resolve
from relocalize.evaluation import frame_errors
from relocalize.experiments.kidnap import (
    EVENT_SCHEMA,
    EVENTS_CSV,
    KidnapStudyConfig,
    make_task_session,
    markdown_table,
    run_study,
    tasks,
)
from relocalize.experiments.results import number, read_table
from relocalize.io.atomic import write_text_atomic
from relocalize.plots import new_figure, plot_kidnap_recovery, save_png, seconds_since
from relocalize.provenance import describe_machine, machine_line, write_run_record
from relocalize.replay import replay
from relocalize.synth import simulate_measurements
from relocalize.synth.kidnap import TELEPORT_FEATURELESS

logger = logging.getLogger("kidnap")

EXAMPLE_STRATEGIES = ("none", "robust", "detect")


def figure_recovery_cdf(out: Path, c: KidnapStudyConfig) -> Path:
    """CDF of the time to recover of the ordinary teleports: of the long-piece set, where every strategy
    ran, or of the short-piece set in a study without long pieces."""
    ordinary = [r for r in read_table(out / EVENTS_CSV, EVENT_SCHEMA) if r["kind"] != TELEPORT_FEATURELESS]
    set_name = "kidnap-long" if any(r["set"] == "kidnap-long" for r in ordinary) else "kidnap"
    rows = [r for r in ordinary if r["set"] == set_name]
    fig, (ax,) = new_figure(7.5, 4.5)
    for s in c.strategies:
        mine = [r for r in rows if r["strategy"] == s]
        if not mine:
            continue
        t = np.sort([number(r, "time_to_recover_s") for r in mine if r["recovered"]])
        y = np.arange(1, t.size + 1) / len(mine)
        xs = np.concatenate([[0.0], t, [c.give_up_s]])
        ys = np.concatenate([[0.0], y, y[-1:] if t.size else [0.0]])
        ax.step(xs, ys, where="post", label=f"{s} ({t.size}/{len(mine)})")
    ax.set_xscale("symlog", linthresh=1.0)
    ax.set_xlim(0.0, c.give_up_s)
    ax.set_ylim(0.0, 1.02)
    ax.set_xlabel("time from teleport to recovery [s] (symlog)")
    ax.set_ylabel("fraction of teleports recovered")
    ax.set_title(f"Kidnap recovery ({set_name} set): within {c.position_tolerance_m:g} m and "
                 f"{c.heading_tolerance_deg:g}° for {c.hold_s:g} s, "
                 f"given up after {c.give_up_s:g} s")  # fmt: skip
    ax.grid(True, color="#dddddd", lw=0.6)
    ax.legend(loc="lower right", fontsize="small")
    return save_png(fig, out / "kidnap_recovery_cdf.png")


def figure_example(out: Path, c: KidnapStudyConfig) -> Path | None:
    """Position error around the teleports of the first teleport session, for three strategies (None
    without a ``kidnap-long`` session)."""
    task = next((t for t in tasks(c) if t.set == "kidnap-long"), None)
    if task is None:
        return None
    world, session = make_task_session(c, task)
    measurements = simulate_measurements(world, session, c.synth.regressor, c.seed)
    assert session.groundtruth is not None and session.events is not None
    names = [s for s in EXAMPLE_STRATEGIES if s in c.strategies]
    fig, axes = new_figure(9.0, 2.8 * len(names), nrows=len(names), sharex=True)
    t0 = int(measurements.utime[0])
    for ax, name in zip(axes, names, strict=True):
        online = replay(session, measurements, dataclasses.replace(c.replay, strategy=name)).online
        gap_us = round(c.replay.max_groundtruth_gap_s * 1e6)  # the replay's gap rule
        errors = frame_errors(session.groundtruth, online.utime, online.pose, max_gap_us=gap_us)
        v = errors.scored
        err = errors.position_m[v]
        declared = online.utime[np.array([st == "kidnap" for st in online.status])]
        events_s = seconds_since(session.events.utime, t0)
        plot_kidnap_recovery(
            ax, seconds_since(online.utime[v], t0), np.maximum(err, 1e-2), events_s, c.position_tolerance_m,
            declared_time_s=seconds_since(declared, t0), title=f"strategy {name}",
        )  # fmt: skip
    return save_png(fig, out / "kidnap_example.png")


def markdown(
    out: Path, summary: dict[str, Any], argv: Sequence[str], elapsed_s: float, machine: dict[str, Any]
) -> Path:
    """OUT/kidnap.md: the results section (command, date, machine, table, figures)."""
    command = "  .venv/bin/python pipelines/kidnap.py " + " ".join(shlex.quote(a) for a in argv)
    text = (
        f"\n## Kidnapped-robot recovery ({datetime.now(UTC):%Y-%m-%d %H:%M} UTC, {machine_line(machine)})\n\n"
        f"Command (wall time {elapsed_s / 60:.1f} min):\n\n    {command.strip()}\n\n"
        + markdown_table(summary)
        + "\n![time to recover](figures/kidnap_recovery_cdf.png)\n"
        + "\n![example](figures/kidnap_example.png)\n"
    )
    write_text_atomic(out / "kidnap.md", text)
    return out / "kidnap.md"


@dataclass(frozen=True)
class KidnapPipelineConfig:
    """The script's settings.

    Attributes:
        out: output folder.
        study: the study (``--config`` / ``--set`` keys; saved as ``OUT/config.toml`` by ``run_study``).
        command: the command line's arguments, quoted in ``kidnap.md``.
    """

    out: str = "out/kidnap"
    study: KidnapStudyConfig = field(default_factory=KidnapStudyConfig)
    command: tuple[str, ...] = ()


def run(cfg: KidnapPipelineConfig) -> Path:
    """The study, its figures and its results section; returns the output folder."""
    out, c = Path(cfg.out), cfg.study
    machine = describe_machine()  # the load average at the start
    start = datetime.now(UTC)
    summary = run_study(c, out, progress=sys.stderr.isatty())
    elapsed = (datetime.now(UTC) - start).total_seconds()
    write_run_record(out, None, machine)  # config.toml: the study's, written by run_study
    figure_recovery_cdf(out, c)
    figure_example(out, c)
    markdown(out, summary, cfg.command, elapsed, machine)
    print(markdown_table(summary), end="")
    return out


def main(argv: Sequence[str] | None = None) -> int:
    args_list = list(sys.argv[1:] if argv is None else argv)
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    parser.add_argument("--out", type=Path, default=Path("out/kidnap"), help="output folder")
    parser.add_argument("--config", action="append", default=[], help="TOML config file(s)")
    parser.add_argument("--set", action="append", default=[], dest="overrides", help="key=value override")
    parser.add_argument("--workers", type=int, default=None, help="worker processes")
    args = parser.parse_args(args_list)
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    overrides = ([f"workers={args.workers}"] if args.workers else []) + list(args.overrides)
    study = resolve(KidnapStudyConfig, files=args.config, overrides=overrides)
    out = run(KidnapPipelineConfig(out=str(args.out), study=study, command=tuple(args_list)))
    print(f"results section: {out / 'kidnap.md'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
