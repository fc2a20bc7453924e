"""The embedded demo: a synthetic campus session, replayed with simulated measurements, and its report.

Everything runs from the clone, with no dataset and no network:

1. ``synthesize``: a synthetic NCLT-layout root (ground truth, 100 Hz odometry with drift, rendered
   Cam5 frames, simulated regressor measurements) under ``OUT/synthetic``;
2. ``read``: the session read back through the NCLT reader, summarised as ``relocalize info`` does
   (``OUT/session_info.txt``);
3. ``replay``: odometry and measurements fused by the back end; the replay's outputs in ``OUT``
   (online, smoothed and odometry-only trajectories, estimates, the frames' measurements, metrics,
   config, ``replay.mcap``);
4. ``report``: ``OUT/report.md`` with its PNG figures;
5. ``kidnap``: a second synthetic session in which the robot is carried away twice without odometry
   noticing (no frames rendered: the measurements are simulated from ground truth), written under
   ``OUT/kidnap/synthetic`` and replayed with the default strategy (``detect``) and, for contrast,
   ``robust``: each replay's outputs and report in ``OUT/kidnap/<strategy>/``, the recovery table in
   ``OUT/kidnap/kidnap.md`` and ``OUT/kidnap/summary.json``;
6. ``prior sweep``: the demo session replayed over a small grid of wrong initial priors (offset ×
   sigma × heading offset × strategy) by the sweep runner with a local process pool
   (``OUT/prior_sweep/results.csv``), and a heatmap of final error and convergence time per strategy
   (``OUT/prior_sweep/heatmap.png``);
7. ``regressor``: the learned front end. The ``mixture`` pose regressor shipped in ``data/demo/``
   (``regressor_model``; made by ``make demo-model``: trained on twelve 900 s synthetic sessions of
   this world, calibrated on three more) is run on every frame of a session it never saw
   (``regressor_date``, the demo's length and camera, rendered under ``OUT/regressor/synthetic``); its
   measurements, each frame's top modes with them (``OUT/regressor/measurements.csv`` and the modes
   file beside it), are replayed with the default strategy from the ground-truth start pose
   (``OUT/regressor/replay/``, with its own report): the regressor alone and odometry alone against
   the fused estimate. With ``regressor_model`` empty a ``train`` step first trains the small CNN
   (``train_*`` settings) on other sessions instead — a minute or two on a CPU, and it generalises
   poorly to an unseen session;
8. ``extras``: a "Demo extras" section appended to ``OUT/report.md``: the kidnap table and figure, the
   prior heatmap, the regressor's table, with links to their folders.

    .venv/bin/python pipelines/demo.py --out out/demo [--seed 0] [--duration-s 480] [--model CKPT]
                                       [--no-train]

With ``--model CKPT`` (a checkpoint of ``relocalize train``, trained on other synthetic sessions of
the same seed) the learned front end's steps are skipped and a ``predict`` step replaces the simulated
measurements of the main replay with the regressor's predictions from the rendered frames.
``--no-train`` leaves the learned front end out.

Each step takes what it needs and returns what it made, so no step can run before its inputs exist;
:func:`run` is the chain, read top to bottom. ``--config FILE`` and ``--set key=value`` set any key of
:class:`DemoConfig` (the flags win); the resolved config is saved as ``OUT/demo.toml`` (``OUT/config.toml``
is the main replay's) and the machine's description as ``OUT/machine.json``.
"""

from __future__ import annotations

import argparse
import itertools
import json
import logging
import math
import sys
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from relocalize.backend import DEFAULT_STRATEGY
from relocalize.config import from_dict, resolve, to_dict
from relocalize.describe import describe
from relocalize.errors import MissingInputError, RelocalizeError
from relocalize.evaluation import frame_errors, recovery_after_events
from relocalize.experiments.results import Cell, number
from relocalize.experiments.runner import RESULTS_NAME, SPEC_NAME, make_executor, read_results, run_sweep
from relocalize.experiments.sweep import parse_spec
from relocalize.io.atomic import write_text_atomic
from relocalize.io.csvfiles import write_events, write_measurements
from relocalize.io.nclt import read_session, write_session
from relocalize.plots import new_figure, plot_heatmap, plot_kidnap_recovery, save_png, seconds_since
from relocalize.provenance import write_run_record
from relocalize.replay import ReplayConfig, ReplayResult, replay, write_outputs
from relocalize.replay.config import PriorConfig
from relocalize.report import write_report
from relocalize.synth import make_session, make_world
from relocalize.synth.config import SynthConfig
from relocalize.synth.session import write_synthetic_root
from relocalize.types import Measurements, Session

logger = logging.getLogger("demo")

#: The clone's root: a relative ``regressor_model`` is found there when not found from the working folder.
REPO = Path(__file__).resolve().parents[1]


@dataclass(frozen=True)
class DemoConfig:
    """What the demo makes.

    Attributes:
        out: where everything goes (the report, its figures, replay.mcap; the synthetic root in
            ``synthetic/`` below it).
        seed: world, route, odometry and measurement seed.
        date: the synthetic session's name (an NCLT date: it sets the season).
        duration_s: length of the synthetic drive (s).
        image_width_px, image_height_px: size of the rendered Cam5 frames (small: the measurements are
            simulated, the frames are only written and shown in the MCAP).
        strategy: the back end's outlier-handling preset of the main replay (see
            relocalize.replay.ReplayConfig); the library's default, as `relocalize replay` uses it.
        model: a regressor checkpoint (``relocalize train``); when given, the measurements are its
            predictions from the rendered frames instead of the simulated ones.
        kidnap_duration_s: length of the kidnap example's drive (s); its teleports split it evenly.
        kidnap_teleports: how many times the robot is carried away (never into the featureless field).
        kidnap_strategies: the strategies the kidnap example compares (the default first).
        recovery_tolerance_m: position error (m) below which the robot counts as found again (kidnap
            recovery, staying for 10 s) or converged (prior sweep, staying to the end).
        sweep_offsets_m: prior position offsets of the sweep (bearing ``sweep_bearing_deg``).
        sweep_bearing_deg: direction of those offsets in world axes.
        sweep_heading_offsets_deg: prior heading errors of the sweep.
        sweep_sigmas_m: prior position sigmas of the sweep (heading sigma ``sweep_sigma_heading_deg``).
        sweep_sigma_heading_deg: prior heading sigma of the sweep.
        sweep_strategies: the strategies the sweep compares.
        sweep_workers: worker processes of the sweep.
        learned: whether the demo runs its learned front end (the ``regressor`` step, after ``train``
            when ``regressor_model`` is empty).
        regressor_model: the learned front end's checkpoint, relative to the clone (or absolute): the
            ``mixture`` head shipped in ``data/demo/`` (``make demo-model``); empty: train the small
            CNN here (the ``train_*`` settings).
        regressor_date: the session the learned front end is run on: one the checkpoint never saw
            (``make demo-model`` holds 2012-10-28 out of its training and calibration), of the demo's
            length and camera.
        train_dates: the regressor's training sessions (other seasons and light than ``date``).
        val_date: the session its covariance is calibrated on (and its early stopping watches).
        train_duration_s: length of each of those sessions (s).
        train_frame_stride: every how many frames of them the regressor trains on (5 Hz frames are
            nearly alike from one to the next).
        train_overrides: ``key=value`` settings of the regressor (relocalize.regressor.config), as
            ``relocalize train --set`` takes them.
        regressor_max_modes: a ``mixture`` model's modes per frame that the ``regressor`` step feeds the
            back end (its max-mixture factor); 0 for the moment-matched Gaussian only. A Gaussian head
            always gives one.
    """

    out: str = "out/demo"
    seed: int = 0
    date: str = "2012-01-08"
    duration_s: float = 480.0
    image_width_px: int = 128
    image_height_px: int = 32
    strategy: str = DEFAULT_STRATEGY
    model: str | None = None
    kidnap_duration_s: float = 300.0
    kidnap_teleports: int = 2
    kidnap_strategies: tuple[str, ...] = ("detect", "robust")
    recovery_tolerance_m: float = 5.0
    sweep_offsets_m: tuple[float, ...] = (0.0, 50.0, 300.0)
    sweep_bearing_deg: float = 45.0
    sweep_heading_offsets_deg: tuple[float, ...] = (0.0, 90.0)
    sweep_sigmas_m: tuple[float, ...] = (1.0, 10.0, 100.0)
    sweep_sigma_heading_deg: float = 10.0
    sweep_strategies: tuple[str, ...] = ("robust", "detect")
    sweep_workers: int = 2
    learned: bool = True
    regressor_model: str = "data/demo/mixture.pt"
    regressor_date: str = "2012-10-28"
    train_dates: tuple[str, ...] = ("2012-04-29", "2012-06-15", "2012-09-28")
    val_date: str = "2012-02-04"
    train_duration_s: float = 360.0
    train_frame_stride: int = 2
    train_overrides: tuple[str, ...] = (
        'model.head="heteroscedastic"',
        "input.resize_short=32",
        "input.crop_height=32",
        "input.crop_width=128",
        "input.grayscale=true",
        "input.local_contrast_px=7",
        "train.epochs=8",
        "train.patience=3",
        "train.heteroscedastic_warmup_epochs=3",
    )
    regressor_max_modes: int = 4

    def synth_config(self) -> SynthConfig:
        """The synthetic world's config: the defaults, with this demo's route length and image size."""
        base = SynthConfig()
        return replace(
            base,
            route=replace(base.route, duration_s=self.duration_s),
            camera=replace(base.camera, width_px=self.image_width_px, height_px=self.image_height_px),
            dates=(self.date,),
        )

    def train_synth_config(self) -> SynthConfig:
        """The regressor's training and calibration sessions: the demo's world and camera, other dates."""
        base = self.synth_config()
        return replace(
            base,
            route=replace(base.route, duration_s=self.train_duration_s),
            dates=(*self.train_dates, self.val_date),
            measurements=False,
        )

    def regressor_synth_config(self) -> SynthConfig:
        """The learned front end's session: the demo's world, length and camera, ``regressor_date``."""
        return replace(self.synth_config(), dates=(self.regressor_date,), measurements=False)

    def kidnap_synth_config(self) -> SynthConfig:
        """The kidnap example's world: the defaults, with its drive length and teleports (none into the
        featureless field, where no regressor could re-localize)."""
        base = SynthConfig()
        return replace(
            base,
            route=replace(base.route, duration_s=self.kidnap_duration_s),
            kidnap=replace(base.kidnap, count=self.kidnap_teleports, featureless_fraction=0.0),
            dates=(self.date,),
        )

    def sweep_runs(self) -> int:
        """How many replays the prior sweep makes."""
        return (
            len(self.sweep_strategies)
            * len(self.sweep_offsets_m)
            * len(self.sweep_heading_offsets_deg)
            * len(self.sweep_sigmas_m)
        )


@dataclass(frozen=True)
class Trained:
    """What the ``train`` step made: the checkpoint and how it was trained."""

    model: Path
    train_frames: int
    val_frames: int
    epochs: int
    seconds: float
    calibration: tuple[float, ...]


def synthesize(c: DemoConfig) -> Path:
    """Write the synthetic session in the NCLT layout (with simulated measurements); returns the root."""
    root = Path(c.out) / "synthetic"
    dates = write_synthetic_root(root, c.synth_config(), [c.date], seed=c.seed)
    logger.info("synthetic root %s: sessions %s", root, ", ".join(dates))
    return root


def read(c: DemoConfig, root: Path) -> Session:
    """Read the session back through the NCLT reader and write what ``relocalize info`` would print."""
    session = read_session(root, c.date)
    summary = describe(session)
    write_text_atomic(Path(c.out) / "session_info.txt", summary + "\n")
    logger.info("session read back:\n%s", summary)
    return session


def simulated(session: Session) -> Measurements:
    """The session's own (simulated) measurements."""
    if session.measurements is None:
        raise RelocalizeError(f"session {session.name} has no measurements to replay")
    return session.measurements


def predict(session: Session, model: Path) -> Measurements:
    """The regressor's measurements from the session's rendered frames (replacing the simulated ones)."""
    from relocalize.regressor.predict import predict_session  # torch is loaded only for this step

    measurements = predict_session(session, model)
    logger.info("predicted %d measurements with %s", len(measurements), model)
    return measurements


def fuse(c: DemoConfig, session: Session, measurements: Measurements) -> ReplayResult:
    """Replay the session's odometry with the measurements; write the replay's outputs."""
    result = replay(session, measurements, ReplayConfig(strategy=c.strategy))
    write_outputs(result, Path(c.out))
    return result


def report(c: DemoConfig) -> Path:
    """Write report.md and its figures beside the replay's outputs; returns report.md."""
    source = f"measurements predicted by {Path(c.model).name}" if c.model else "simulated measurements"
    return write_report(
        Path(c.out),
        title=f"relocalize demo: synthetic session {c.date} ({c.duration_s:g} s, seed {c.seed}, {source})",
    )


# ------------------------------------------------------------------------------------------ kidnap example

#: What each kidnap replay writes (its report needs no MCAP; no frames are rendered for this session).
KIDNAP_OUTPUTS = ("tum", "estimates", "metrics")
#: The recovery criterion besides the position tolerance (relocalize.evaluation.recovery_after_events).
KIDNAP_HEADING_TOLERANCE_DEG = 10.0
KIDNAP_HOLD_S = 10.0


def kidnap(c: DemoConfig) -> list[dict[str, Any]]:
    """A session with teleports, replayed per strategy: outputs, reports, recovery table and figure;
    returns the table's rows (one per strategy)."""
    out = Path(c.out) / "kidnap"
    synth = c.kidnap_synth_config()
    made = make_session(make_world(synth.world, c.seed), c.date, synth, c.seed)
    # Written without images (the measurements are simulated from ground truth), then read back as
    # any NCLT root is: ``relocalize replay OUT/kidnap/synthetic`` replays the same session.
    write_session(out / "synthetic", replace(made, images={}))
    session = read_session(out / "synthetic", c.date)
    if session.events is None or len(session.events) == 0 or session.groundtruth is None:
        raise RelocalizeError(f"the kidnap session {out / 'synthetic'} has no teleports or no ground truth")
    results = {s: _kidnap_replay(session, s, out / s, c) for s in c.kidnap_strategies}
    rows = [row for row, _ in results.values()]
    summary = {
        "session": str(out / "synthetic"),
        "teleports": [
            {"utime": int(t), "kind": k}
            for t, k in zip(session.events.utime, session.events.kind, strict=True)
        ],
        "criterion": {
            "position_tolerance_m": c.recovery_tolerance_m,
            "heading_tolerance_deg": KIDNAP_HEADING_TOLERANCE_DEG,
            "hold_s": KIDNAP_HOLD_S,
        },
        "strategies": rows,
    }
    write_text_atomic(out / "summary.json", json.dumps(summary, indent=2) + "\n")
    _kidnap_figure(session, {s: r for s, (_, r) in results.items()}, out / "kidnap_recovery.png", c)
    write_text_atomic(out / "kidnap.md", "\n".join(kidnap_markdown(rows, c, "")) + "\n")
    logger.info("kidnap example:\n%s", "\n".join(kidnap_table(rows, "")))
    return rows


def _kidnap_replay(
    session: Session, strategy: str, folder: Path, c: DemoConfig
) -> tuple[dict[str, Any], ReplayResult]:
    """One strategy on the kidnap session: its outputs and report in ``folder``; its table row."""
    assert session.measurements is not None and session.events is not None and session.groundtruth
    result = replay(session, session.measurements, ReplayConfig(strategy=strategy, outputs=KIDNAP_OUTPUTS))
    write_outputs(result, folder)
    write_events(folder / "events.csv", session.events)  # the report draws its recovery figure from it
    write_report(folder, title=f"Kidnap example: strategy {strategy} ({len(session.events)} teleports)")
    rec = recovery_after_events(
        result.online,
        session.groundtruth,
        session.events.utime,
        position_tolerance_m=c.recovery_tolerance_m,
        heading_tolerance_deg=KIDNAP_HEADING_TOLERANCE_DEG,
        hold_s=KIDNAP_HOLD_S,
    )
    online = result.metrics["trajectories"]["online"]["ate"]["translation_m"]["rmse"]
    row = {
        "strategy": strategy,
        "folder": folder.name,
        "events": [e.as_dict() for e in rec.events],
        "kidnaps_declared": list(result.online.status).count("kidnap"),
        "online_ate_rmse_m": float(online),
    }
    return row, result


def kidnap_table(rows: Sequence[dict[str, Any]], link_prefix: str) -> list[str]:
    """The kidnap example's markdown table, one row per strategy; links start with ``link_prefix``."""
    lines = [
        "| strategy | recovered? | time to recover [s] | online ATE RMSE [m] | kidnaps declared | report |",
        "|---|---|---|---|---|---|",
    ]
    for r in rows:
        events = r["events"]
        done = sum(bool(e["recovered"]) for e in events)
        verdict = "yes" if done == len(events) else ("partly" if done else "no")
        times = ", ".join(f"{e['time_to_recover_s']:.1f}" if e["recovered"] else "never" for e in events)
        name = f"{r['strategy']} (default)" if r["strategy"] == DEFAULT_STRATEGY else r["strategy"]
        lines.append(
            f"| {name} | {verdict} ({done} / {len(events)}) | {times} | {r['online_ate_rmse_m']:.2f} | "
            f"{r['kidnaps_declared']} | [report]({link_prefix}{r['folder']}/report.md) |"
        )
    return lines


def kidnap_markdown(rows: Sequence[dict[str, Any]], c: DemoConfig, link_prefix: str) -> list[str]:
    """The table with what it measures and the comparison figure."""
    return [
        f"A second synthetic drive ({c.kidnap_duration_s:g} s, simulated measurements) in which the robot "
        f"is carried to another place on the paths {_times(c.kidnap_teleports)} while its odometry reports "
        "no motion. Recovered: the online estimate back within "
        f"{c.recovery_tolerance_m:g} m and {KIDNAP_HEADING_TOLERANCE_DEG:g}° of the truth and staying "
        f"there for {KIDNAP_HOLD_S:g} s, before the next teleport; times from the teleport. The ATE is "
        "over the whole drive, the moments of each teleport included.",
        "",
        *kidnap_table(rows, link_prefix),
        "",
        f"![position error around the teleports, per strategy]({link_prefix}kidnap_recovery.png)",
    ]


def _times(n: int) -> str:
    return {1: "once", 2: "twice"}.get(n, f"{n} times")


def _kidnap_figure(session: Session, results: dict[str, ReplayResult], path: Path, c: DemoConfig) -> Path:
    """Online position error against time, one panel per strategy, with the teleports."""
    assert session.groundtruth is not None and session.events is not None
    fig, axes = new_figure(9.0, 2.9 * len(results), nrows=len(results), sharex=True)
    t0 = int(session.groundtruth.utime[0])
    for ax, (strategy, result) in zip(axes, results.items(), strict=True):
        online = result.online
        gap_us = round(result.config.max_groundtruth_gap_s * 1e6)  # the replay's gap rule
        errors = frame_errors(session.groundtruth, online.utime, online.pose, max_gap_us=gap_us)
        v = errors.scored
        err = errors.position_m[v]
        declared = online.utime[np.array([st == "kidnap" for st in online.status], dtype=bool)]
        plot_kidnap_recovery(
            ax,
            seconds_since(online.utime[v], t0),
            np.maximum(err, 1e-2),
            seconds_since(session.events.utime, t0),
            c.recovery_tolerance_m,
            declared_time_s=seconds_since(declared, t0),
            title=f"strategy {strategy}" + (" (default)" if strategy == DEFAULT_STRATEGY else ""),
        )
    return save_png(fig, path)


# ------------------------------------------------------------------------------------------- prior sweep


def sweep_document(root: Path, measurements: Path, c: DemoConfig) -> dict[str, Any]:
    """The sweep spec (relocalize.experiments.sweep): every prior is the truth plus an offset."""
    return {
        "sweep": {
            "root": str(root.resolve()),
            "sessions": [c.date],
            "measurements": str(measurements.resolve()),
            "convergence_threshold_m": c.recovery_tolerance_m,
        },
        "base": {"prior": {"mode": "truth"}},
        "axes": {
            "strategy": list(c.sweep_strategies),
            "prior_offset_m": list(c.sweep_offsets_m),
            "prior_bearing_deg": [c.sweep_bearing_deg],
            "prior_heading_offset_deg": list(c.sweep_heading_offsets_deg),
            "prior_sigma_m": list(c.sweep_sigmas_m),
            "prior_sigma_heading_deg": [c.sweep_sigma_heading_deg],
        },
    }


def prior_sweep(c: DemoConfig, root: Path, replayed: Measurements) -> list[dict[str, Cell]]:
    """The demo session over a grid of wrong priors (local process pool); result table and heatmap;
    returns the table's rows."""
    out = Path(c.out) / "prior_sweep"
    # The demo remakes its session every time: an earlier demo's table is not this session's.
    for name in (RESULTS_NAME, SPEC_NAME):
        (out / name).unlink(missing_ok=True)
    measurements = out / "measurements.csv"  # the replay step's measurements (simulated or predicted)
    write_measurements(measurements, replayed)
    spec = parse_spec(sweep_document(root, measurements, c))
    done = run_sweep(spec, out, executor=make_executor("local", workers=c.sweep_workers))
    rows = list(read_results(done.results))
    logger.info("prior sweep: %d runs (%d failed) in %.1f s", done.ran, done.failed, done.wall_s)
    heatmap(rows, c, out / "heatmap.png")
    return rows


def sweep_matrices(rows: Sequence[dict[str, Cell]], c: DemoConfig) -> tuple[np.ndarray, np.ndarray]:
    """Final error and convergence time of every run: rows (strategy, prior σ), columns (offset, heading
    offset); NaN where a run failed or, for the time, never converged."""
    shape = (
        len(c.sweep_strategies) * len(c.sweep_sigmas_m),
        len(c.sweep_offsets_m) * len(c.sweep_heading_offsets_deg),
    )
    err, conv = np.full(shape, np.nan), np.full(shape, np.nan)
    rows_at = list(itertools.product(c.sweep_strategies, c.sweep_sigmas_m))
    cols_at = list(itertools.product(c.sweep_offsets_m, c.sweep_heading_offsets_deg))
    for r in rows:
        if r["status"] != "ok":
            continue
        i = rows_at.index((str(r["strategy"]), number(r, "prior_sigma_m")))
        j = cols_at.index((number(r, "prior_offset_m"), number(r, "prior_heading_offset_deg")))
        err[i, j] = number(r, "final_error_m")
        if r["converged"] is True:
            conv[i, j] = number(r, "convergence_time_s")
    return err, conv


def heatmap(rows: Sequence[dict[str, Cell]], c: DemoConfig, path: Path) -> Path:
    """Final error and convergence time of every run, the strategies stacked on one colour scale."""
    err, conv = sweep_matrices(rows, c)
    row_labels = [
        f"{s}{' (default)' if s == DEFAULT_STRATEGY else ''}, σ {g:g}"
        for s, g in itertools.product(c.sweep_strategies, c.sweep_sigmas_m)
    ]
    col_labels = [
        f"{o:g} m\n{h:g}°" for o, h in itertools.product(c.sweep_offsets_m, c.sweep_heading_offsets_deg)
    ]
    finite = err[np.isfinite(err) & (err > 0)]
    spread = finite.size > 0 and float(finite.max()) > 10.0 * float(finite.min())
    fig, axes = new_figure(14.0, 1.2 + 0.55 * len(row_labels), ncols=2)
    titles: dict[str, Any] = {
        "row_title": "strategy, prior σ [m]",
        "col_title": "prior offset [m], heading offset [°]",
    }
    plot_heatmap(
        axes[0], err, row_labels, col_labels, colorbar_label="final position error [m]", fmt="{:.1f}",
        title="Final online position error", log_scale=spread, **titles,
    )  # fmt: skip
    plot_heatmap(
        axes[1], conv, row_labels, col_labels, fmt="{:.0f}", cmap="magma",
        colorbar_label=f"time to stay within {c.recovery_tolerance_m:g} m [s]",
        title=f"Convergence time (– = never within {c.recovery_tolerance_m:g} m)", **titles,
    )  # fmt: skip
    fig.suptitle(f"Prior sweep over the demo session: {len(rows)} replays, one cell each")
    for ax in axes:  # a line between the strategies' blocks of rows
        for k in range(1, len(c.sweep_strategies)):
            ax.axhline(k * len(c.sweep_sigmas_m) - 0.5, color="white", lw=3)
    return save_png(fig, path)


def sweep_markdown(rows: Sequence[dict[str, Cell]], c: DemoConfig, link_prefix: str) -> list[str]:
    """What the sweep ran, how many runs converged per strategy, and the heatmap."""
    failed = sum(r["status"] != "ok" for r in rows)
    converged = []
    for strategy in c.sweep_strategies:
        mine = [r for r in rows if r["strategy"] == strategy]
        converged.append(f"`{strategy}` {sum(r['converged'] == 'true' for r in mine)} / {len(mine)}")
    return [
        f"The session above, replayed {len(rows)} times ({failed} failed) by the sweep runner "
        f"(relocalize.experiments, {c.sweep_workers} local workers) from wrong initial priors: the true "
        f"start pose moved by {_listed(c.sweep_offsets_m)} m (bearing {c.sweep_bearing_deg:g}°) and "
        f"turned by {_listed(c.sweep_heading_offsets_deg)}°, with position σ {_listed(c.sweep_sigmas_m)} m "
        f"and heading σ {c.sweep_sigma_heading_deg:g}°. Converged (online error below "
        f"{c.recovery_tolerance_m:g} m, staying to the end): {', '.join(converged)}. One cell per run; "
        f"every run in [results.csv]({link_prefix}{RESULTS_NAME}).",
        "",
        f"![final error and convergence time of each prior]({link_prefix}heatmap.png)",
    ]


def _listed(values: Sequence[float]) -> str:
    return ", ".join(f"{v:g}" for v in values)


# ------------------------------------------------------------------------------------------- front page

EXTRAS_HEADING = "## Demo extras"


def extras(
    c: DemoConfig,
    report_md: Path,
    kidnap_rows: Sequence[dict[str, Any]],
    sweep_rows: Sequence[dict[str, Cell]],
    trained: dict[str, Any] | None,
) -> None:
    """The kidnap example, the prior sweep and (when trained) the regressor on the report's page, before
    its configuration section."""
    section = [
        EXTRAS_HEADING,
        "",
        "### Kidnapped robot: `detect` against `robust`",
        "",
        *kidnap_markdown(kidnap_rows, c, "kidnap/"),
        "",
        "### Prior sensitivity: a small sweep",
        "",
        *sweep_markdown(sweep_rows, c, "prior_sweep/"),
        "",
    ]
    if trained is not None and trained.get("metrics"):
        section += ["### The learned regressor", "", *regressor_markdown(trained, c, "regressor/"), ""]
    text = report_md.read_text(encoding="utf-8")
    at = text.find("\n## Configuration")
    at = len(text) if at < 0 else at + 1
    write_text_atomic(report_md, text[:at].rstrip("\n") + "\n\n" + "\n".join(section) + "\n" + text[at:])


# ------------------------------------------------------------------------------------------ the regressor

#: The regressor's metrics shown in the extras table: (label, trajectory in metrics.json).
REGRESSOR_ROWS = (
    ("regressor alone", "measurements"),
    ("fused, online", "online"),
    ("fused, smoothed", "smoothed"),
    ("odometry alone", "odometry"),
)


def train(c: DemoConfig) -> Trained:
    """Train and calibrate the small CNN on other synthetic sessions (``OUT/regressor/model.pt``)."""
    from relocalize.regressor.config import RegressorConfig  # torch is loaded only by the regressor steps
    from relocalize.regressor.datasets import open_dataset
    from relocalize.regressor.train import train_model

    folder = Path(c.out) / "regressor"
    root = folder / "synthetic"
    write_synthetic_root(root, c.train_synth_config(), [*c.train_dates, c.val_date], seed=c.seed)
    config = resolve(RegressorConfig, overrides=[f"train.seed={c.seed}", *c.train_overrides])
    cam, stride = config.input.camera, c.train_frame_stride
    train_data = open_dataset("nclt", root, list(c.train_dates), camera=cam, frame_stride=stride)
    val_data = open_dataset("nclt", root, [c.val_date], camera=cam, frame_stride=stride)
    result = train_model(train_data, val_data, config, folder / "model.pt", progress=False)
    logger.info(
        "trained %s on %d frames (%d epochs, %.0f s)",
        folder / "model.pt",
        len(train_data),
        result.epochs_run,
        result.seconds,
    )
    return Trained(
        model=folder / "model.pt",
        train_frames=len(train_data),
        val_frames=len(val_data),
        epochs=result.epochs_run,
        seconds=result.seconds,
        calibration=tuple(float(v) for v in result.calibration),
    )


def checkpoint_path(c: DemoConfig) -> Path:
    """The learned front end's checkpoint (``regressor_model``: as given, or relative to the clone)."""
    given = Path(c.regressor_model)
    path = given if given.is_absolute() or given.is_file() else REPO / given
    if not path.is_file():
        raise MissingInputError(
            f"{c.regressor_model}: the demo's regressor checkpoint is missing (`make demo-model` makes "
            'it; --set regressor_model="" trains the small CNN instead)'
        )
    return path


def regressor(c: DemoConfig, model: Path, trained: Trained | None) -> dict[str, Any]:
    """The checkpoint's measurements on an unseen session, replayed: the regressor alone and odometry
    alone against the fused estimate; returns ``OUT/regressor/summary.json``'s content (the model and
    where it came from, the session, the ATEs, their ratio, the NIS)."""
    from relocalize.regressor.predict import predict_session  # torch is loaded only by the regressor steps

    folder = Path(c.out) / "regressor"
    root = folder / "session"
    write_synthetic_root(root, c.regressor_synth_config(), [c.regressor_date], seed=c.seed)
    session = read_session(root, c.regressor_date)
    measurements = predict_session(session, model, max_modes=c.regressor_max_modes)
    write_measurements(folder / "measurements.csv", measurements)
    # from the known start pose (PoseNet++'s good prior): the regressor's first answer may be far off
    config = ReplayConfig(strategy=c.strategy, prior=PriorConfig(mode="truth"))
    result = replay(session, measurements, config)
    write_outputs(result, folder / "replay")
    write_report(
        folder / "replay",
        title=f"relocalize demo: synthetic session {c.regressor_date}, the learned regressor's measurements",
    )
    metrics = result.metrics  # what metrics.json holds
    ate = {
        key: metrics["trajectories"][key]["ate"]
        for _, key in REGRESSOR_ROWS
        if key in metrics["trajectories"]
    }
    rmse = {key: float(v["translation_m"]["rmse"]) for key, v in ate.items()}
    summary = {
        "model": str(model),
        "source": "trained" if trained is not None else "shipped",
        "training": (
            {**asdict(trained), "model": str(trained.model)}
            if trained is not None
            else _shipped_about(model.with_suffix(".json"))
        ),
        "session": c.regressor_date,
        "frames": len(measurements),
        "max_modes": c.regressor_max_modes,
        "multimodal": measurements.modes is not None,
        "metrics": ate,
        "online_over_best_input": rmse["online"] / min(rmse["measurements"], rmse["odometry"]),
        "kidnaps_declared": metrics["counts"]["kidnaps_declared"],
        "kidnaps_retracted": metrics["counts"]["kidnaps_retracted"],
        "measurement_nis": metrics["consistency"].get("nis", {}).get("full_pose", {}),
    }
    write_text_atomic(folder / "summary.json", json.dumps(summary, indent=2) + "\n")
    logger.info("regressor on %s:\n%s", c.regressor_date, "\n".join(regressor_markdown(summary, c, "")))
    return summary


def _shipped_about(path: Path) -> dict[str, Any]:
    """What a shipped checkpoint's metrics file (``make demo-model``: pipelines/uncertainty.py's
    ``mixture.json``) says of it; empty when it has none."""
    if not path.is_file():
        return {}
    about = json.loads(path.read_text(encoding="utf-8"))
    keys = ("head", "data", "training_seconds", "position_error_median_m", "heading_error_median_deg")
    return {k: about[k] for k in keys if k in about}


def regressor_markdown(summary: dict[str, Any], c: DemoConfig, link_prefix: str) -> list[str]:
    """The regressor's paragraph and table (ATE of the regressor alone, odometry alone and fused)."""
    metrics = summary.get("metrics", {})
    training = summary.get("training", {})
    modes = (
        f"its top {c.regressor_max_modes} modes per frame"
        if summary.get("multimodal")
        else "one Gaussian per frame"
    )
    if summary.get("source") == "trained":
        made = (
            f"The small CNN trained here on {training['train_frames']} frames of {', '.join(c.train_dates)} "
            f"({training['epochs']} epochs, {training['seconds']:.0f} s), calibrated on {c.val_date}. A CNN "
            "trained for a minute or two on a CPU generalises poorly to an unseen session (docs/results.md)."
        )
    else:
        test = training.get("data", "its held-out session")
        head = training.get("head", "mixture")
        accuracy = ""
        if "position_error_median_m" in training:
            accuracy = (
                f"; {training['position_error_median_m']:.2f} m / "
                f"{training['heading_error_median_deg']:.2f}° median error on its 900 s session {test}"
            )
        made = (
            f"The `{head}` head shipped in `{c.regressor_model}` (`make demo-model`: trained on twelve "
            "900 s synthetic sessions of this world across the seasons, calibrated on three more, never "
            f"on {c.regressor_date}{accuracy})."
        )
    ratio = summary.get("online_over_best_input")
    lines = [
        f"{made} Run on every frame of a {c.duration_s:g} s session on {c.regressor_date} that it never saw, "
        f"and replayed with `{c.strategy}` from the known start pose, {modes} fused with the odometry.",
        "",
        "| trajectory | ATE RMSE [m] | median [m] | heading RMSE [°] |",
        "|---|---|---|---|",
    ]
    for label, key in REGRESSOR_ROWS:
        if key in metrics:
            t, h = metrics[key]["translation_m"], metrics[key]["heading_rad"]
            lines.append(f"| {label} | {t['rmse']:.2f} | {t['median']:.2f} | {math.degrees(h['rmse']):.1f} |")
    if ratio is not None:
        lines += [
            "",
            f"Fused online ATE RMSE over the better input alone (min of the regressor alone and odometry "
            f"alone): **{ratio:.2f}**. Kidnaps declared on this kidnap-free session: "
            f"{summary.get('kidnaps_declared', 0)} (retracted: {summary.get('kidnaps_retracted', 0)}).",
        ]
    nis = summary.get("measurement_nis", {})
    if nis:
        lines += [
            "",
            f"Mean NIS of the measurements (χ²₃: 3): {nis['mean']:.2f}; median {nis['median']:.2f}.",
        ]
    model_link = f"[model]({link_prefix}model.pt) · " if summary.get("source") == "trained" else ""
    lines += [
        "",
        f"{model_link}[measurements]({link_prefix}measurements.csv) · "
        f"[replay report]({link_prefix}replay/report.md)",
    ]
    return lines


def steps_for(config: DemoConfig) -> tuple[str, ...]:
    """The names of the steps this config runs, in order (what :func:`run` logs)."""
    steps: tuple[str, ...] = ("synthesize", "read")
    steps += ("predict",) if config.model is not None else ()
    steps += ("replay", "report", "kidnap", "prior sweep")
    if config.model is None and config.learned:
        steps += ("regressor",) if config.regressor_model else ("train", "regressor")
    return (*steps, "extras")


class _Clock:
    """Times each step of the chain and logs it."""

    def __init__(self) -> None:
        self.timing_s: dict[str, float] = {}
        self._t0 = time.perf_counter()

    def done(self, name: str) -> None:
        now = time.perf_counter()
        self.timing_s[name] = now - self._t0
        logger.info("step %s: %.1f s", name, self.timing_s[name])
        self._t0 = now


def run(cfg: DemoConfig) -> Path:
    """The demo, top to bottom (:func:`steps_for`); returns the output folder (``report.md`` in it).

    With a ``model`` the ``predict`` step replaces the simulated measurements and nothing is trained;
    without ``train`` the regressor steps are left out."""
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    write_run_record(out, to_dict(cfg), config_name="demo.toml")
    clock = _Clock()
    root = synthesize(cfg)
    clock.done("synthesize")
    session = read(cfg, root)
    clock.done("read")
    if cfg.model is not None:
        measurements = predict(session, Path(cfg.model))
        clock.done("predict")
    else:
        measurements = simulated(session)
    fuse(cfg, session, measurements)
    clock.done("replay")
    report_md = report(cfg)
    clock.done("report")
    kidnap_rows = kidnap(cfg)
    clock.done("kidnap")
    sweep_rows = prior_sweep(cfg, root, measurements)
    clock.done("prior sweep")
    front = None
    if cfg.model is None and cfg.learned:
        trained = None
        if cfg.regressor_model:
            model = checkpoint_path(cfg)
        else:
            trained = train(cfg)
            clock.done("train")
            model = trained.model
        front = regressor(cfg, model, trained)
        clock.done("regressor")
    extras(cfg, report_md, kidnap_rows, sweep_rows, front)
    clock.done("extras")
    return out


def parse_args(argv: Sequence[str] | None) -> DemoConfig:
    """The command line → a resolved DemoConfig (flags win over ``--config`` and ``--set``)."""
    d = DemoConfig()
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0] if __doc__ else None)
    p.add_argument("--out", help=f"output folder (default {d.out})")
    p.add_argument("--seed", type=int, help=f"seed (default {d.seed})")
    p.add_argument(
        "--duration-s", type=float, help=f"length of the synthetic drive (s; default {d.duration_s:g})"
    )
    p.add_argument("--strategy", help=f"back-end strategy preset (default {d.strategy})")
    p.add_argument("--model", help="regressor checkpoint: predict the measurements")
    p.add_argument(
        "--no-train", action="store_true", help="leave out the learned front end (the regressor steps)"
    )
    p.add_argument("--config", action="append", default=[], metavar="FILE", help="TOML config file(s)")
    p.add_argument("--set", action="append", default=[], dest="overrides", metavar="KEY=VALUE")
    p.add_argument("-q", "--quiet", action="store_true", help="only warnings and errors")
    a = p.parse_args(argv)
    logging.basicConfig(
        level=logging.WARNING if a.quiet else logging.INFO, format="%(levelname)s %(name)s: %(message)s"
    )
    flags: dict[str, Any] = {
        k: v
        for k, v in (("out", a.out), ("seed", a.seed), ("duration_s", a.duration_s),
                     ("strategy", a.strategy), ("model", a.model))
        if v is not None
    }  # fmt: skip
    if a.no_train:
        flags["learned"] = False
    config = resolve(DemoConfig, files=a.config, overrides=a.overrides)
    return from_dict(DemoConfig, flags, base=config)


def main(argv: Sequence[str] | None = None) -> int:
    """Run the demo and print the report's path."""
    t0 = time.perf_counter()
    try:
        out = run(parse_args(argv))
    except RelocalizeError as e:
        print(f"demo: error: {e}", file=sys.stderr)
        return 2
    logger.info("demo done in %.1f s", time.perf_counter() - t0)
    print(out / "report.md")
    return 0


if __name__ == "__main__":
    sys.exit(main())
