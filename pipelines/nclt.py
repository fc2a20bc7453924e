"""The PoseNet++ study on NCLT: train the regressor on some sessions, localize on another, fuse, tabulate.

The chain, top to bottom (each a library call or a few lines around one):

1. ``read_sessions``: the training sessions and the test session (``relocalize.io.nclt.read_session``;
   files are found by name under ``root``, whatever the download's layout);
2. ``choose_area``: the whole route, a box ``xmin,xmax,ymin,ymax`` (m, NED), or ``overlap``: the part of
   the test route within ``overlap_radius_m`` of every training route (PoseNet++ trained and tested on the
   overlapping part of its four training routes; ``relocalize.evaluation.posenet_overlap``);
3. ``training_frames``: Cam5 frames with interpolated ground truth inside the area, thinned by
   ``frame_stride`` and ``max_frames_per_session``; validation sessions, or a held-out block split;
4. ``train_heads``: one checkpoint per uncertainty head (``fixed`` and ``mc-dropout`` share one training);
   a checkpoint is reused when the key it was trained under (config and data choice) is unchanged;
5. ``predict``: each head's calibrated measurements on the test session's frames inside the area;
6. ``fuse``: a replay per head × back-end strategy × initial prior (PoseNet++'s good / medium / bad);
7. ``tabulate``: ``OUT/tables.md`` — PoseNet++'s Table I form (regressor alone and fused), its Table II
   form (bad / medium / good prior) and the extended tables (per head × strategy: online and smoothed
   ATE, NEES) — and ``OUT/results.json`` with every number.

Usage::

    .venv/bin/python pipelines/nclt.py --root /data/nclt --out out/nclt [--area overlap]
        [--train 2012-01-08,2012-03-17,2012-10-28,2012-11-04] [--test 2012-03-31]
        [--heads fixed,mc-dropout,svgp,heteroscedastic] [--strategies none,robust,gate,kernel,detect]
        [--config FILE] [--set key=value ...]

``--set`` reaches every key of :class:`NcltStudyConfig`, including the nested regressor and replay
configurations (``--set regressor.model.backbone=resnet34``, ``--set replay.backend.lag_frames=100``).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import math
import sys
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from relocalize.config import from_dict, resolve, to_dict
from relocalize.errors import ConfigError, DataError, RelocalizeError
from relocalize.evaluation import posenet_overlap
from relocalize.io.atomic import write_text_atomic
from relocalize.io.csvfiles import write_measurements
from relocalize.io.nclt import NcltReadConfig, read_session
from relocalize.provenance import write_run_record
from relocalize.regressor.config import HEADS, RegressorConfig
from relocalize.regressor.datasets import PoseImageSet, concatenate, from_session
from relocalize.replay import ReplayConfig, replay, write_outputs
from relocalize.report import write_report
from relocalize.types import ImageStream, Measurements, Session, interpolate_poses

logger = logging.getLogger("nclt")

FloatArray = NDArray[np.float64]

#: PoseNet++'s sessions: four for training, one for the test.
POSENET_PP_TRAIN: tuple[str, ...] = ("2012-01-08", "2012-03-17", "2012-10-28", "2012-11-04")
POSENET_PP_TEST = "2012-03-31"
PRIOR_NAMES: tuple[str, ...] = ("bad", "medium", "good", "first")


@dataclass(frozen=True)
class NcltStudyConfig:
    """The study's settings (metres, radians, seconds).

    Attributes:
        root: the NCLT root (any layout; files are found by name).
        out: output folder (tables, results, checkpoints, one replay folder per run).
        train_dates, test_date: PoseNet++'s sessions by default.
        val_dates: sessions for early stopping and calibration; empty: ``holdout_fraction`` of the
            training frames, held out in blocks of 25 consecutive frames.
        holdout_fraction: see ``val_dates``.
        area: ``""`` (the whole route), ``"overlap"``, or ``"xmin,xmax,ymin,ymax"`` (m, world frame).
        overlap_radius_m: ``overlap``: a point is inside when every training route passes this close.
        heads: uncertainty heads to train and compare.
        strategies: back-end strategy presets to compare (``none`` is PoseNet++'s plain Gaussian fusion).
        priors: initial priors, from ``bad``, ``medium``, ``good`` (ground truth at the first frame plus
            ``bad_prior_offset`` / ``medium_prior_offset`` / nothing, σ ``replay.prior.default_sigmas``)
            and ``first`` (the project's default: the first measurement, inflated).
        medium_prior_offset, bad_prior_offset: (dx m, dy m, dθ rad) in world axes; PoseNet++'s medium is
            100 m and 90° off, its bad 1 km and 180° off.
        reference_head, reference_strategy: the PoseNet++ configuration of Tables I (fused) and II.
        extended_prior: the prior of the extended per head × strategy table.
        epochs: training epochs (``regressor.train.epochs`` is replaced by this).
        image_short_side_px, crop_px: resize so the short side is this, then crop (height, width) px;
            PoseNet's 256 and 224 × 224 by default (the regressor's input keys are replaced by these).
        frame_stride, max_frames_per_session: thinning of each training session's frames inside the
            area (PoseNet++ used about 650 per session); ``max_frames_per_session`` ≤ 0: all.
        test_frame_stride: thinning of the test session's frames.
        seed: training seed.
        device: ``auto``, ``cpu`` or ``cuda``.
        threads: torch intra-op threads on a CPU (0: torch's default).
        outputs: the files each replay writes (a subset of tum, estimates, metrics, mcap).
        report: write report.md with figures for the reference run at the extended prior.
        regressor: everything else of the regressor (backbone, head sizes, learning rates).
        replay: everything else of the replay (back-end keys, accumulator, measurement floors); its
            ``strategy``, ``prior.mode``, ``prior.offset`` and ``outputs`` are set per run.
    """

    root: str = ""
    out: str = "out/nclt"
    train_dates: tuple[str, ...] = POSENET_PP_TRAIN
    test_date: str = POSENET_PP_TEST
    val_dates: tuple[str, ...] = ()
    holdout_fraction: float = 0.15
    area: str = ""
    overlap_radius_m: float = 10.0
    heads: tuple[str, ...] = HEADS
    strategies: tuple[str, ...] = ("none", "robust", "gate", "kernel", "detect")
    priors: tuple[str, ...] = ("bad", "medium", "good")
    medium_prior_offset: tuple[float, float, float] = (
        100.0 / math.sqrt(2),
        100.0 / math.sqrt(2),
        math.pi / 2,
    )
    bad_prior_offset: tuple[float, float, float] = (1000.0 / math.sqrt(2), 1000.0 / math.sqrt(2), math.pi)
    reference_head: str = "fixed"
    reference_strategy: str = "none"
    extended_prior: str = "good"
    epochs: int = 30
    image_short_side_px: int = 256
    crop_px: tuple[int, int] = (224, 224)
    frame_stride: int = 1
    max_frames_per_session: int = 650
    test_frame_stride: int = 1
    seed: int = 0
    device: str = "auto"
    threads: int = 0
    outputs: tuple[str, ...] = ("tum", "estimates", "metrics")
    report: bool = True
    regressor: RegressorConfig = field(default_factory=RegressorConfig)
    replay: ReplayConfig = field(default_factory=ReplayConfig)

    def regressor_config(self, head: str) -> RegressorConfig:
        """The regressor config of one head: ``regressor`` with this study's knobs written in."""
        r = self.regressor
        return replace(
            r,
            input=replace(
                r.input,
                resize_short=self.image_short_side_px,
                crop_height=self.crop_px[0],
                crop_width=self.crop_px[1],
            ),
            model=replace(r.model, head=head),  # type: ignore[arg-type]
            train=replace(r.train, epochs=self.epochs, seed=self.seed, device=self.device),  # type: ignore[arg-type]
        )

    def check(self) -> None:
        """Refuse unusable settings before anything runs.

        Raises:
            ConfigError: naming the key.
        """
        if not self.root:
            raise ConfigError("root: the NCLT root folder is required (--root DIR)")
        if not self.train_dates:
            raise ConfigError("train_dates: at least one training session is required")
        if self.test_date in self.train_dates:
            raise ConfigError(f"test_date {self.test_date} is also a training session")
        for key, values, known in (
            ("heads", self.heads, HEADS),
            ("priors", self.priors, PRIOR_NAMES),
        ):
            unknown = [v for v in values if v not in known]
            if unknown or not values:
                raise ConfigError(f"{key}: expected a non-empty subset of {list(known)}, got {list(values)}")
        if not self.strategies:
            raise ConfigError("strategies: at least one back-end strategy is required")
        for s in self.strategies:
            replace(self.replay, strategy=s).resolved()  # an unknown strategy is a ConfigError here
        if self.reference_head not in self.heads:
            raise ConfigError(f"reference_head {self.reference_head!r} is not in heads {list(self.heads)}")
        if self.reference_strategy not in self.strategies:
            raise ConfigError(
                f"reference_strategy {self.reference_strategy!r} is not in strategies {list(self.strategies)}"
            )
        if self.extended_prior not in self.priors:
            raise ConfigError(f"extended_prior {self.extended_prior!r} is not in priors {list(self.priors)}")
        if self.epochs < 1 or self.frame_stride < 1 or self.test_frame_stride < 1:
            raise ConfigError("epochs, frame_stride and test_frame_stride must be at least 1")
        if not self.overlap_radius_m > 0:
            raise ConfigError(f"overlap_radius_m must be > 0, got {self.overlap_radius_m}")
        parse_area(self.area)


# ------------------------------------------------------------------------------------------------ area


@dataclass(frozen=True)
class Area:
    """Where frames are kept: everywhere, inside a box, or where every training route passes near.

    Attributes:
        spec: the ``area`` setting it came from.
        box: (xmin, xmax, ymin, ymax) in metres (world frame), or None.
        routes: ``overlap``: each training route's ground-truth positions (M_i, 2).
        radius_m: ``overlap``: the distance a route must pass within.
    """

    spec: str
    box: tuple[float, float, float, float] | None = None
    routes: tuple[FloatArray, ...] = ()
    radius_m: float = 0.0

    def contains(self, xy: FloatArray) -> NDArray[np.bool_]:
        """(N,) whether each of the (N, 2) positions is inside."""
        inside = np.ones(xy.shape[0], dtype=bool)
        if self.box is not None:
            x0, x1, y0, y1 = self.box
            inside &= (xy[:, 0] >= x0) & (xy[:, 0] <= x1) & (xy[:, 1] >= y0) & (xy[:, 1] <= y1)
        if self.routes:
            inside &= posenet_overlap(self.routes, xy, radius_m=self.radius_m)
        return inside

    def describe(self) -> str:
        """One phrase for the tables."""
        if self.box is not None:
            return "box x ∈ [{:g}, {:g}] m, y ∈ [{:g}, {:g}] m".format(*self.box)
        if self.routes:
            return f"overlap of the {len(self.routes)} training routes (within {self.radius_m:g} m of each)"
        return "whole route"


def parse_area(spec: str) -> tuple[float, float, float, float] | None:
    """The box of an ``xmin,xmax,ymin,ymax`` spec; None for ``""`` and ``"overlap"``.

    Raises:
        ConfigError: anything else, or an empty box.
    """
    if spec in ("", "overlap"):
        return None
    try:
        values = tuple(float(v) for v in spec.split(","))
    except ValueError:
        values = ()
    if len(values) != 4 or not all(math.isfinite(v) for v in values):
        raise ConfigError(f"area: expected '', 'overlap' or xmin,xmax,ymin,ymax (m), got {spec!r}")
    x0, x1, y0, y1 = values
    if not (x0 < x1 and y0 < y1):
        raise ConfigError(f"area: expected xmin < xmax and ymin < ymax, got {spec!r}")
    return (x0, x1, y0, y1)


def route_positions(session: Session, spacing_m: float = 1.0) -> FloatArray:
    """(M, 2) ground-truth positions of a session, thinned to about one per ``spacing_m`` of travel."""
    if session.groundtruth is None or len(session.groundtruth) == 0:
        raise DataError(f"session {session.name}: the area needs ground truth")
    xy = session.groundtruth.pose[:, :2]
    travelled = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(xy, axis=0), axis=1))])
    keep = np.unique(np.searchsorted(travelled, np.arange(0.0, travelled[-1] + spacing_m, spacing_m)))
    return np.ascontiguousarray(xy[np.minimum(keep, len(xy) - 1)])


def choose_area(config: NcltStudyConfig, train_sessions: Sequence[Session]) -> Area:
    """The area of ``config.area`` (``overlap`` is computed from the training routes)."""
    if config.area == "overlap":
        routes = tuple(route_positions(s) for s in train_sessions)
        return Area("overlap", routes=routes, radius_m=config.overlap_radius_m)
    return Area(config.area, box=parse_area(config.area))


# ---------------------------------------------------------------------------------------------- frames


def select_frames(data: PoseImageSet, area: Area, stride: int, max_frames: int) -> PoseImageSet:
    """The frames of ``data`` inside ``area``, every ``stride``-th, at most ``max_frames`` evenly spread.

    Raises:
        DataError: no frame is left.
    """
    keep = np.flatnonzero(area.contains(data.pose[:, :2]))[::stride]
    if 0 < max_frames < keep.size:
        keep = keep[np.linspace(0, keep.size - 1, max_frames).round().astype(np.int64)]
    if keep.size == 0:
        raise DataError(f"{data.name}: no frame lies inside the area ({area.describe()})")
    return data.subset(keep)


def training_frames(
    config: NcltStudyConfig, train_sessions: Sequence[Session], val_sessions: Sequence[Session], area: Area
) -> tuple[PoseImageSet, PoseImageSet]:
    """(training, validation) frames inside the area; without validation sessions, a block hold-out."""
    from relocalize.regressor.train import holdout_split

    camera = config.regressor.input.camera

    def frames(sessions: Sequence[Session]) -> PoseImageSet:
        return concatenate(
            [
                select_frames(
                    from_session(s, camera=camera), area, config.frame_stride, config.max_frames_per_session
                )
                for s in sessions
            ]
        )

    train = frames(train_sessions)
    if val_sessions:
        return train, frames(val_sessions)
    tr, va = holdout_split(len(train), config.holdout_fraction, seed=config.seed)
    if va.size < 2 or tr.size < 2:
        raise DataError(f"{len(train)} training frames are too few to hold out a validation split")
    return train.subset(tr), train.subset(va)


# -------------------------------------------------------------------------------------------- training


def _training_key(config: NcltStudyConfig, head: str, n_train: int, n_val: int) -> dict[str, Any]:
    """What a checkpoint was trained from; a checkpoint is reused only when this is unchanged."""
    from relocalize.regressor.checkpoint import config_to_json

    return {
        "regressor": json.loads(config_to_json(config.regressor_config(head))),
        "root": str(Path(config.root).resolve()),
        "train_dates": list(config.train_dates),
        "val_dates": list(config.val_dates),
        "holdout_fraction": config.holdout_fraction,
        "area": config.area,
        "overlap_radius_m": config.overlap_radius_m,
        "frame_stride": config.frame_stride,
        "max_frames_per_session": config.max_frames_per_session,
        "frames": [n_train, n_val],
    }


def _reusable(ckpt: Path, key: Mapping[str, Any]) -> bool:
    key_file = ckpt.with_suffix(".key.json")
    if not (ckpt.is_file() and key_file.is_file()):
        return False
    return bool(json.loads(key_file.read_text(encoding="utf-8")) == key)


def train_heads(
    config: NcltStudyConfig, train: PoseImageSet, val: PoseImageSet, models_dir: Path
) -> dict[str, Path]:
    """One finished checkpoint per head under ``models_dir`` (``mc-dropout`` derived from ``fixed``)."""
    from relocalize.regressor.train import derive_head, train_model

    models_dir.mkdir(parents=True, exist_ok=True)
    order = sorted(config.heads, key=lambda h: h == "mc-dropout")  # fixed first, so mc-dropout can share it
    checkpoints: dict[str, Path] = {}
    for head in order:
        ckpt = models_dir / f"{head}.pt"
        derived = head == "mc-dropout" and "fixed" in checkpoints
        key = _training_key(config, head, len(train), len(val))
        if derived:
            key["derived_from"] = _training_key(config, "fixed", len(train), len(val))
        if _reusable(ckpt, key):
            logger.info("%s: reusing %s (same configuration and frames)", head, ckpt)
        elif derived:
            derive_head(checkpoints["fixed"], "mc-dropout", val, ckpt)
            logger.info("%s: derived from the fixed head's training", head)
        else:
            result = train_model(train, val, config.regressor_config(head), ckpt, progress=False)
            logger.info("%s: trained in %.0f s (%d epochs)", head, result.seconds, result.epochs_run)
        write_text_atomic(ckpt.with_suffix(".key.json"), json.dumps(key, indent=2, sort_keys=True) + "\n")
        checkpoints[head] = ckpt
    return {h: checkpoints[h] for h in config.heads}


# ------------------------------------------------------------------------------------------ prediction


def kept_test_frames(
    session: Session, utime: NDArray[np.int64], area: Area, stride: int
) -> NDArray[np.bool_]:
    """(N,) the test frames kept: inside the area (by ground truth at the frame), every ``stride``-th.

    With an area, frames outside the ground truth's coverage cannot be placed and are left out."""
    keep = np.ones(utime.shape[0], dtype=bool)
    if area.box is not None or area.routes:
        gt = session.groundtruth
        if gt is None or len(gt) == 0:
            raise DataError(f"session {session.name}: restricting the test to an area needs ground truth")
        covered = (utime >= gt.utime[0]) & (utime <= gt.utime[-1])
        keep = covered.copy()
        keep[covered] = area.contains(interpolate_poses(gt, utime[covered])[:, :2])
    index = np.flatnonzero(keep)[::stride]
    out = np.zeros(utime.shape[0], dtype=bool)
    out[index] = True
    return out


def restrict_test_session(config: NcltStudyConfig, test: Session, area: Area) -> Session:
    """The test session with only the regressor camera's frames that are kept (so only they are predicted).

    Raises:
        DataError: no frame is kept.
    """
    camera = config.regressor.input.camera
    if camera not in test.images:
        raise DataError(f"session {test.name}: no images of camera {camera}; have {sorted(test.images)}")
    stream = test.images[camera]
    index = np.flatnonzero(kept_test_frames(test, stream.utime, area, config.test_frame_stride))
    if index.size == 0:
        raise DataError(f"session {test.name}: no test frame lies inside the area ({area.describe()})")
    kept = ImageStream(
        stream.utime[index], camera, lambda i: stream.load(int(index[i])), source=stream.source
    )
    logger.info(
        "test session %s: %d of %d frames kept (%s)", test.name, index.size, len(stream), area.describe()
    )
    return replace(test, images={camera: kept})


def predict(
    config: NcltStudyConfig, test: Session, checkpoints: Mapping[str, Path], out: Path
) -> dict[str, Measurements]:
    """Each head's measurements on the test session's frames (also written as CSV files)."""
    from relocalize.regressor.predict import predict_session

    measurements: dict[str, Measurements] = {}
    for head, ckpt in checkpoints.items():
        measurements[head] = predict_session(test, ckpt, device=config.device)
        write_measurements(out / f"measurements_{head}_{test.name}.csv", measurements[head])
    return measurements


# ------------------------------------------------------------------------------------------------ fuse


def prior_settings(config: NcltStudyConfig, name: str) -> tuple[str, tuple[float, float, float]]:
    """(replay prior mode, offset) of a named prior."""
    if name == "first":
        return "first", (0.0, 0.0, 0.0)
    offsets = {"good": (0.0, 0.0, 0.0), "medium": config.medium_prior_offset, "bad": config.bad_prior_offset}
    return "truth", offsets[name]


def run_dir(out: Path, head: str, strategy: str, prior: str) -> Path:
    """The folder of one replay."""
    return out / "runs" / head / strategy / prior


def fuse(
    config: NcltStudyConfig, test: Session, measurements: Mapping[str, Measurements], out: Path
) -> dict[tuple[str, str, str], dict[str, Any]]:
    """A replay per head × strategy × prior; returns each run's metrics.json content."""
    metrics: dict[tuple[str, str, str], dict[str, Any]] = {}
    for head, m in measurements.items():
        for strategy in config.strategies:
            for prior in config.priors:
                mode, offset = prior_settings(config, prior)
                cfg = replace(
                    config.replay,
                    strategy=strategy,
                    prior=replace(config.replay.prior, mode=mode, offset=offset),
                    outputs=config.outputs,
                )
                result = replay(test, m, cfg)
                folder = run_dir(out, head, strategy, prior)
                write_outputs(result, folder, config.outputs)
                metrics[(head, strategy, prior)] = result.metrics
                logger.info(
                    "%s / %s / %s prior: online ATE mean %s m",
                    head,
                    strategy,
                    prior,
                    _fmt(_get(result.metrics, ONLINE, "mean")),
                )
    if config.report and {"tum", "estimates", "metrics"} <= set(config.outputs):
        folder = run_dir(out, config.reference_head, config.reference_strategy, config.extended_prior)
        write_report(
            folder,
            title=f"NCLT {test.name}: {config.reference_head} head, {config.reference_strategy} strategy, "
            f"{config.extended_prior} prior",
        )
    return metrics


# -------------------------------------------------------------------------------------------- tabulate

ONLINE = ("trajectories", "online", "ate")
SMOOTHED = ("trajectories", "smoothed", "ate")
MEASURED = ("trajectories", "measurements", "ate")


def _get(metrics: Mapping[str, Any], path: Sequence[str], stat: str, what: str = "translation_m") -> Any:
    node: Any = metrics
    for part in (*path, what, stat):
        if not isinstance(node, Mapping) or node.get(part) is None:
            return None
        node = node[part]
    return node


def _fmt(value: Any, digits: int = 2, factor: float = 1.0) -> str:
    if value is None or not isinstance(value, (int, float)) or not math.isfinite(value):
        return "—"
    return f"{value * factor:.{digits}f}"


def _pair(metrics: Mapping[str, Any], path: Sequence[str], stat: str) -> str:
    """'position m, heading °' of one statistic, as PoseNet++ printed them."""
    pos = _fmt(_get(metrics, path, stat))
    head = _fmt(_get(metrics, path, stat, "heading_rad"), 2, 180.0 / math.pi)
    return f"{pos} m, {head}°"


def _table(header: Sequence[str], rows: Sequence[Sequence[str]], align: str = "") -> list[str]:
    spec = align or "|".join(["---"] + ["---:"] * (len(header) - 1))
    lines = ["| " + " | ".join(header) + " |", "|" + spec + "|"]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return lines


@dataclass(frozen=True)
class StudyFacts:
    """What the tables say about the data."""

    test_date: str
    train_dates: tuple[str, ...]
    area: str
    train_frames: int
    val_frames: int
    test_frames: int
    extent_m: tuple[float, float]


def table_one(
    config: NcltStudyConfig, facts: StudyFacts, runs: Mapping[tuple[str, str, str], Any]
) -> list[str]:
    """PoseNet++ Table I: per head, the regressor alone and fused (reference strategy, extended prior)."""
    rows = []
    for head in config.heads:
        m = runs[(head, config.reference_strategy, config.extended_prior)]
        rows.append(
            [
                head,
                str(facts.train_frames),
                str(facts.test_frames),
                f"{facts.extent_m[0]:.0f}m x {facts.extent_m[1]:.0f}m",
                _pair(m, MEASURED, "mean"),
                _pair(m, MEASURED, "median"),
                _pair(m, MEASURED, "std"),
                _pair(m, ONLINE, "mean"),
                _pair(m, ONLINE, "median"),
                _pair(m, SMOOTHED, "mean"),
                _pair(m, SMOOTHED, "median"),
            ]
        )
    header = [
        "head",
        "train frames",
        "test frames",
        "spatial extent",
        "regressor mean",
        "regressor median",
        "regressor std dev",
        "fused online mean",
        "fused online median",
        "fused smoothed mean",
        "fused smoothed median",
    ]
    return [
        f"### Table I: regressor alone and fused (test {facts.test_date}, {facts.area})",
        "",
        *_table(header, rows),
        "",
        f"Fused: back-end strategy `{config.reference_strategy}`, {config.extended_prior} prior. Errors are "
        "absolute (no alignment) position errors in metres and heading errors in degrees against the "
        "ground truth interpolated at each test frame.",
        "",
    ]


def table_two(
    config: NcltStudyConfig, facts: StudyFacts, runs: Mapping[tuple[str, str, str], Any]
) -> list[str]:
    """PoseNet++ Table II: the reference head and strategy with each prior."""
    h, s = config.reference_head, config.reference_strategy
    rows = []
    for prior in config.priors:
        m = runs[(h, s, prior)]
        rows.append(
            [
                f"{prior.capitalize()} Prior",
                _pair(m, SMOOTHED, "mean"),
                _pair(m, SMOOTHED, "std"),
                _pair(m, ONLINE, "mean"),
                _pair(m, ONLINE, "std"),
            ]
        )
    header = ["Prior", "Mean Error (smoothed)", "Standard Deviation (smoothed)", "Mean Error (online)",
              "Standard Deviation (online)"]  # fmt: skip
    return [
        f"### Table II: the initial prior (head `{h}`, strategy `{s}`)",
        "",
        *_table(header, rows),
        "",
        prior_legend(config),
        "",
    ]


def prior_legend(config: NcltStudyConfig) -> str:
    """What each prior is."""
    prior = config.replay.prior
    sx, sy, st = prior.sigmas if prior.sigmas is not None else prior.default_sigmas
    parts = []
    for name in config.priors:
        mode, (dx, dy, dt) = prior_settings(config, name)
        if mode == "first":
            parts.append("first = the first measurement, its covariance inflated")
        else:
            parts.append(f"{name} = ground truth + ({dx:.1f} m, {dy:.1f} m, {math.degrees(dt):.0f}°)")
    return (
        "Priors on the first frame: " + "; ".join(parts) + f"; σ = ({sx:g} m, {sy:g} m, {st:g} rad) "
        "for the ground-truth-based ones."
    )


def _nees(m: Mapping[str, Any]) -> str:
    nees = (m.get("consistency") or {}).get("nees")
    if not nees:
        return "—"
    lo, hi = nees["mean_bounds_95"]
    return f"{_fmt(nees['mean'])} [{_fmt(lo)}, {_fmt(hi)}]"


def _inside(m: Mapping[str, Any]) -> str:
    nees = (m.get("consistency") or {}).get("nees")
    return _fmt(nees.get("fraction_inside_95"), 2) if nees else "—"


def _counts(m: Mapping[str, Any]) -> str:
    c = m.get("counts") or {}
    return f"{c.get('used', 0)} / {c.get('down_weighted', 0)} / {c.get('rejected', 0)}"


def table_extended(config: NcltStudyConfig, runs: Mapping[tuple[str, str, str], Any]) -> list[str]:
    """Per head × strategy at the extended prior: online and smoothed ATE, NEES, measurement counts."""
    rows = []
    for head in config.heads:
        for strategy in config.strategies:
            m = runs[(head, strategy, config.extended_prior)]
            rows.append(
                [
                    head,
                    strategy,
                    _fmt(_get(m, ONLINE, "mean")),
                    _fmt(_get(m, ONLINE, "median")),
                    _fmt(_get(m, ONLINE, "rmse")),
                    _fmt(_get(m, ONLINE, "mean", "heading_rad"), 2, 180.0 / math.pi),
                    _fmt(_get(m, SMOOTHED, "mean")),
                    _fmt(_get(m, SMOOTHED, "median")),
                    _fmt(_get(m, SMOOTHED, "rmse")),
                    _nees(m),
                    _inside(m),
                    _counts(m),
                ]
            )
    header = [
        "head",
        "strategy",
        "online mean (m)",
        "online median (m)",
        "online RMSE (m)",
        "online mean θ (°)",
        "smoothed mean (m)",
        "smoothed median (m)",
        "smoothed RMSE (m)",
        "NEES mean [95 % bounds]",
        "NEES inside 95 %",
        "used / down-weighted / rejected",
    ]
    return [
        f"### Extended: every head × strategy ({config.extended_prior} prior)",
        "",
        *_table(header, rows, "---|---|" + "|".join(["---:"] * (len(header) - 2))),
        "",
        "NEES of the online estimate against ground truth (3 dof; a calibrated filter has its mean inside "
        "the bounds).",
        "",
    ]


def table_priors_extended(config: NcltStudyConfig, runs: Mapping[tuple[str, str, str], Any]) -> list[str]:
    """Table II for every head × strategy: online / smoothed mean position error per prior."""
    rows = []
    for head in config.heads:
        for strategy in config.strategies:
            cells = [head, strategy]
            for prior in config.priors:
                m = runs[(head, strategy, prior)]
                cells.append(f"{_fmt(_get(m, ONLINE, 'mean'))} / {_fmt(_get(m, SMOOTHED, 'mean'))}")
            rows.append(cells)
    header = ["head", "strategy", *(f"{p} prior: online / smoothed mean (m)" for p in config.priors)]
    return [
        "### Extended Table II: every head × strategy with each prior",
        "",
        *_table(header, rows, "---|---|" + "|".join(["---:"] * len(config.priors))),
        "",
    ]


def tables_markdown(
    config: NcltStudyConfig, facts: StudyFacts, runs: Mapping[tuple[str, str, str], Any]
) -> str:
    """The whole ``tables.md``."""
    lines = [
        f"## PoseNet++ study on NCLT: train {', '.join(facts.train_dates)}, test {facts.test_date}",
        "",
        f"Area: {facts.area}. Frames: {facts.train_frames} training, {facts.val_frames} validation / "
        f"calibration, {facts.test_frames} test. Backbone `{config.regressor.model.backbone}`, "
        f"{config.epochs} epochs, input {config.image_short_side_px} px short side, crop "
        f"{config.crop_px[0]}×{config.crop_px[1]}.",
        "",
        *table_one(config, facts, runs),
        *table_two(config, facts, runs),
        *table_extended(config, runs),
        *table_priors_extended(config, runs),
    ]
    return "\n".join(lines)


# ---------------------------------------------------------------------------------------------- the run


def read_sessions(config: NcltStudyConfig) -> tuple[list[Session], list[Session], Session]:
    """(training, validation, test) sessions, each with the regressor's camera."""
    read = NcltReadConfig(cameras=(config.regressor.input.camera,))
    train = [read_session(config.root, d, config=read) for d in config.train_dates]
    val = [read_session(config.root, d, config=read) for d in config.val_dates]
    return train, val, read_session(config.root, config.test_date, config=read)


def _extent(data: PoseImageSet) -> tuple[float, float]:
    span = np.ptp(data.pose[:, :2], axis=0)
    return float(span[0]), float(span[1])


def _json_runs(runs: Mapping[tuple[str, str, str], Any]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for (head, strategy, prior), m in runs.items():
        out.setdefault(head, {}).setdefault(strategy, {})[prior] = m
    return out


def run(config: NcltStudyConfig) -> Path:
    """The study, top to bottom; returns the output folder (``tables.md`` in it)."""
    config.check()
    if config.threads:
        from relocalize.regressor.device import set_threads

        set_threads(config.threads)
    out = Path(config.out)
    out.mkdir(parents=True, exist_ok=True)
    write_run_record(out, to_dict(config))
    timing: dict[str, float] = {}
    t0 = time.perf_counter()
    train_sessions, val_sessions, test = read_sessions(config)
    area = choose_area(config, train_sessions)
    train, val = training_frames(config, train_sessions, val_sessions, area)
    logger.info("area: %s; %d training and %d validation frames", area.describe(), len(train), len(val))
    timing["read"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    checkpoints = train_heads(config, train, val, out / "models")
    timing["train"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    measurements = predict(config, restrict_test_session(config, test, area), checkpoints, out)
    timing["predict"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    runs = fuse(config, test, measurements, out)
    timing["fuse"] = time.perf_counter() - t0
    facts = StudyFacts(
        test_date=test.name,
        train_dates=config.train_dates,
        area=area.describe(),
        train_frames=len(train),
        val_frames=len(val),
        test_frames=len(next(iter(measurements.values()))),
        extent_m=_extent(train),
    )
    tables = out / "tables.md"
    write_text_atomic(tables, tables_markdown(config, facts, runs) + "\n")
    results = {"facts": dataclasses.asdict(facts), "timing_s": timing, "runs": _json_runs(runs)}
    write_text_atomic(out / "results.json", json.dumps(results, indent=2) + "\n")
    logger.info("timing: %s", ", ".join(f"{k} {v:.1f} s" for k, v in timing.items()))
    return out


def parse_args(argv: Sequence[str] | None) -> NcltStudyConfig:
    """The command line → a resolved NcltStudyConfig (flags win over ``--config`` and ``--set``)."""
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0] if __doc__ else None)
    p.add_argument("--root", help="the NCLT root folder (any layout; files are found by name)")
    p.add_argument("--out", help="output folder (default out/nclt)")
    p.add_argument("--train", help="training sessions, comma-separated (default PoseNet++'s four)")
    p.add_argument("--val", help="validation sessions (default: a block hold-out of the training frames)")
    p.add_argument("--test", help=f"test session (default {POSENET_PP_TEST})")
    p.add_argument(
        "--area", help="'overlap' or xmin,xmax,ymin,ymax (m, world frame); default the whole route"
    )
    p.add_argument("--heads", help="uncertainty heads, comma-separated (default all four)")
    p.add_argument(
        "--strategies", help="back-end strategies, comma-separated (default none,robust,gate,kernel,detect)"
    )
    p.add_argument("--epochs", type=int, help="training epochs (default 30)")
    p.add_argument("--config", action="append", default=[], metavar="FILE", help="TOML config file(s)")
    p.add_argument("--set", action="append", default=[], dest="overrides", metavar="KEY=VALUE")
    p.add_argument("-q", "--quiet", action="store_true", help="only warnings and errors")
    a = p.parse_args(argv)
    logging.basicConfig(
        level=logging.WARNING if a.quiet else logging.INFO, format="%(levelname)s %(name)s: %(message)s"
    )
    flags: dict[str, Any] = {}
    for name, key in (("root", "root"), ("out", "out"), ("test", "test_date"), ("area", "area")):
        if getattr(a, name) is not None:
            flags[key] = getattr(a, name)
    for name, key in (("train", "train_dates"), ("val", "val_dates"), ("heads", "heads"),
                      ("strategies", "strategies")):  # fmt: skip
        if getattr(a, name) is not None:
            flags[key] = [v for v in getattr(a, name).split(",") if v]
    if a.epochs is not None:
        flags["epochs"] = a.epochs
    config = resolve(NcltStudyConfig, files=a.config, overrides=a.overrides)
    return from_dict(NcltStudyConfig, flags, base=config)


def main(argv: Sequence[str] | None = None) -> int:
    """Run the study and print the path of tables.md."""
    try:
        config = parse_args(argv)
        t0 = time.perf_counter()
        tables = run(config) / "tables.md"
    except RelocalizeError as e:
        print(f"nclt: error: {e}", file=sys.stderr)
        return 2
    logger.info("done in %.1f s", time.perf_counter() - t0)
    print(tables)
    return 0


if __name__ == "__main__":
    sys.exit(main())
