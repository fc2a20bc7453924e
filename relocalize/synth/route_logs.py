"""Study logs on a real route: simulated odometry and regressor measurements along a recorded trajectory.

A route log takes a real planar ground truth (KITTI 00, read by :func:`route_truth`) and makes what a
replay needs — a :class:`~relocalize.types.Session` (odometry + that ground truth) and
:class:`~relocalize.types.Measurements` (absolute planar poses, world-axes covariances) — with one of the
error kinds of :data:`ROUTE_LOG_KINDS`:

- ``"good"``: an honest regressor. The error is white plus an AR(1) process (ρ = exp(−Δt/τ) per step,
  stationary variance ``correlated_fraction`` · σ²), and the stated covariance diag(σ², σ², σθ²) is its
  true marginal covariance; then a share ``outlier_fraction`` of the frames (each independently) is
  replaced by gross outliers — a position uniform in a disc of ``outlier_radius_m`` around the truth,
  a uniform heading — under the same small stated covariance.
- ``"biased"``: a useless regressor that regresses to the mean, z = c + shrink·(truth − c) + e, c the
  centroid of the route, e an AR(1) error of σ ``bias_sigma_m`` and τ ``bias_correlation_time_s``
  (heading: truth + AR(1) of σ ``bias_heading_sigma_rad``). Its isotropic stated covariance is
  "calibrated" as a regressor's calibration would do it: scaled so that the median 3-dof NEES over the
  log is the χ²₃ median (2.366). NIS looks plausible while the errors are tens of metres, biased and
  correlated over a minute.
- ``"look-alike"``: the good log, plus runs in which the measurements confidently report a look-alike
  place that moves with the robot: the true trajectory mapped by one rigid transform per run
  (:func:`look_alike_transform`), plus the frame's ordinary error, under the same small stated
  covariance.

Random streams are keyed by (seed, purpose), so for one seed every kind has the same odometry and the
look-alike log equals the good log outside its runs. The world frame of a KITTI planar pose (X forward,
Y left, θ counter-clockwise about up) is right-handed with z up, recorded as ``"ENU"``.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from relocalize.errors import ConfigError, DataError, quoted
from relocalize.geometry import compose, wrap_angle
from relocalize.io.kitti import read_kitti
from relocalize.stats import chi2_quantile
from relocalize.synth.config import OdometryNoiseConfig, RegressorSimConfig, white_regressor
from relocalize.synth.odometry_model import OdometryErrors, simulate_odometry
from relocalize.synth.regressor_sim import LookAlikeRun, unit_errors
from relocalize.types import Measurements, PoseSeries, Session, interpolate_poses

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
BoolArray = NDArray[np.bool_]

ROUTE_LOG_KINDS: tuple[str, ...] = ("good", "biased", "look-alike")
"""The error kinds a route log can have (see the module docstring)."""

#: The median of χ² with 3 degrees of freedom: the biased kind's median NEES.
CHI2_3_MEDIAN = float(chi2_quantile(0.5, 3))
#: Draws of a look-alike transform before falling back to no rotation (which keeps the offset constant).
_TRANSFORM_TRIES = 50
# Purposes of the random streams, default_rng([seed, purpose]).
_ODOMETRY, _ERRORS, _OUTLIERS, _RUNS, _BIAS = 1, 2, 3, 4, 5


@dataclass(frozen=True)
class RouteLogConfig:
    """How a route log is simulated (units in the names; every field checked on construction)."""

    odometry_rate_hz: float = 100.0
    """Rate of the odometry rows (the truth interpolated to it)."""
    measurement_rate_hz: float = 2.0
    """Rate of the regressor measurements, below the odometry rate."""
    odometry: OdometryNoiseConfig = field(default_factory=OdometryNoiseConfig)
    """The odometry error model: honest white per-step covariance, unmodelled systematic parts (scale,
    gyro bias, slips), as a real wheel odometry."""
    sigma_m: float = 1.5
    """Good regressor: total position error σ per world axis, stated as such."""
    heading_sigma_rad: float = 0.05
    """Good regressor: total heading error σ, stated as such."""
    correlation_time_s: float = 3.0
    """Good regressor: τ of the AR(1) part of the error."""
    correlated_fraction: float = 0.5
    """Good regressor: share of the error variance in the AR(1) part, in [0, 1]."""
    outlier_fraction: float = 0.03
    """Good regressor: probability of each frame being a gross outlier, in [0, 1)."""
    outlier_radius_m: float = 50.0
    """Good regressor: outliers are uniform in a disc of this radius around the truth."""
    bias_shrink: float = 0.6
    """Biased regressor: z = c + shrink·(truth − c) + errors, c the route's centroid; in [0, 1]."""
    bias_sigma_m: float = 15.0
    """Biased regressor: σ per axis of its AR(1) position error."""
    bias_correlation_time_s: float = 60.0
    """Biased regressor: τ of its AR(1) position and heading errors."""
    bias_heading_sigma_rad: float = 0.3
    """Biased regressor: σ of its AR(1) heading error."""
    look_alike_runs_per_km: float = 3.0
    """Look-alike: rate of the runs per km travelled outside runs (the distance from one run's end to
    the next start is exponential with mean 1 km / rate); 0 for none."""
    look_alike_duration_s: tuple[float, float] = (20.0, 60.0)
    """Look-alike: range of a run's duration (uniform)."""
    look_alike_offset_m: tuple[float, float] = (40.0, 120.0)
    """Look-alike: range of the distance from the true to the reported position, at every frame."""
    look_alike_rotation_rad: float = 0.3
    """Look-alike: largest rotation of a run's transform (uniform in ±this, about its first position)."""

    def __post_init__(self) -> None:
        positive = (
            "odometry_rate_hz",
            "measurement_rate_hz",
            "sigma_m",
            "heading_sigma_rad",
            "correlation_time_s",
            "outlier_radius_m",
            "bias_sigma_m",
            "bias_correlation_time_s",
            "bias_heading_sigma_rad",
        )
        for name in positive:
            _require(name, getattr(self, name), lambda v: v > 0, "> 0")
        _require("correlated_fraction", self.correlated_fraction, lambda v: 0 <= v <= 1, "in [0, 1]")
        _require("outlier_fraction", self.outlier_fraction, lambda v: 0 <= v < 1, "in [0, 1)")
        _require("bias_shrink", self.bias_shrink, lambda v: 0 <= v <= 1, "in [0, 1]")
        _require("look_alike_runs_per_km", self.look_alike_runs_per_km, lambda v: v >= 0, ">= 0")
        _require(
            "look_alike_rotation_rad", self.look_alike_rotation_rad, lambda v: 0 <= v <= np.pi, "in [0, π]"
        )
        if not self.measurement_rate_hz < self.odometry_rate_hz:
            raise ConfigError(
                f"route_log.measurement_rate_hz must be below odometry_rate_hz ({self.odometry_rate_hz!r}), "
                f"got {quoted(self.measurement_rate_hz)}"
            )
        for name in ("look_alike_duration_s", "look_alike_offset_m"):
            pair = tuple(getattr(self, name))
            ok = len(pair) == 2 and all(np.isfinite(pair)) and 0 < pair[0] <= pair[1]
            if not ok:
                raise ConfigError(
                    f"route_log.{name} must be (min, max) with 0 < min <= max, got {quoted(pair)}"
                )
        if not isinstance(self.odometry, OdometryNoiseConfig):
            raise ConfigError(
                f"route_log.odometry must be an OdometryNoiseConfig, got {quoted(self.odometry)}"
            )


def _require(name: str, value: object, ok: object, expected: str) -> None:
    good = isinstance(value, (int, float)) and np.isfinite(value) and callable(ok) and ok(float(value))
    if not good:
        raise ConfigError(f"route_log.{name} must be a finite number {expected}, got {quoted(value)}")


@dataclass(frozen=True, eq=False)
class RouteLog:
    """One route log and the record of what was drawn.

    Attributes:
        kind: one of :data:`ROUTE_LOG_KINDS`.
        session: odometry (one absolute stream with per-step covariances) and the route's ground truth.
        measurements: (N,) the simulated regressor outputs, world-axes covariances.
        truth: (N, 3) the true pose at each measurement.
        outlier_mask: (N,) True at the gross outliers of the good error model (never inside a look-alike
            run; all False for ``"biased"``).
        look_alike_mask: (N,) True at the frames of a look-alike run (all False unless ``"look-alike"``).
        look_alike_runs: each run's first and last row and its transform (reported = T ∘ truth + error).
        odometry_errors: the odometry's drawn systematic errors.
        stated_sigma_scale: the factor k on σ of the biased kind's stated covariance (k² Σ₀ with Σ₀ =
            diag(σ², σ², σθ²) of its errors) that sets its median NEES; 1.0 for the other kinds.
    """

    kind: str
    session: Session
    measurements: Measurements
    truth: FloatArray
    outlier_mask: BoolArray
    look_alike_mask: BoolArray
    look_alike_runs: tuple[LookAlikeRun, ...]
    odometry_errors: OdometryErrors
    stated_sigma_scale: float = 1.0


def route_truth(gt_path: str | Path, times_path: str | Path) -> PoseSeries:
    """The planar ground truth of a KITTI pose file with its times file (int64 µs; axes as in
    :mod:`relocalize.io.kitti`: X forward, Y left, θ about up).

    Raises:
        MissingInputError / InputFormatError: from the KITTI readers, naming the file and line.
    """
    return read_kitti(gt_path, times=times_path)


def route_log(
    truth: PoseSeries, kind: str, *, seed: int, config: RouteLogConfig | None = None
) -> tuple[Session, Measurements]:
    """The session and measurements of a route log (:func:`build_route_log` without its record)."""
    log = build_route_log(truth, kind, seed=seed, config=config)
    return log.session, log.measurements


def build_route_log(
    truth: PoseSeries, kind: str, *, seed: int, config: RouteLogConfig | None = None
) -> RouteLog:
    """A route log of ``kind`` along ``truth``, seeded by ``seed``, with the record of what was drawn.

    The odometry is the truth interpolated to ``odometry_rate_hz`` rows from its first time (simulated
    by :func:`~relocalize.synth.odometry_model.simulate_odometry`); the measurements are at
    ``measurement_rate_hz`` from the first odometry row on, inside the odometry's span.

    Raises:
        ConfigError: an unknown kind.
        DataError: a truth too short for two measurements.
    """
    if kind not in ROUTE_LOG_KINDS:
        raise ConfigError(
            f"route log kind {quoted(kind)} is unknown; expected one of {list(ROUTE_LOG_KINDS)}"
        )
    cfg = config if config is not None else RouteLogConfig()
    session, errors = _session(truth, cfg, seed, kind)
    odometry = session.primary_odometry()
    utime = _times(int(odometry.utime[0]), int(odometry.utime[-1]), cfg.measurement_rate_hz)
    if utime.size < 2:
        raise DataError(
            f"{truth.name}: {(odometry.utime[-1] - odometry.utime[0]) / 1e6:.3f} s of route is too short for "
            f"two measurements at {cfg.measurement_rate_hz:g} Hz"
        )
    at = interpolate_poses(truth, utime)
    n = utime.size
    name = f"route log {kind}: {truth.name}, seed {seed}"
    if kind == "biased":
        pose, cov, scale = _biased(at, utime, cfg, np.random.default_rng([seed, _BIAS]))
        none = np.zeros(n, dtype=bool)
        meas = Measurements(utime, pose, cov, name=name)
        return RouteLog(kind, session, meas, at, none, none.copy(), (), errors, scale)
    error = _ar1_errors(
        utime, np.random.default_rng([seed, _ERRORS]), cfg.correlated_fraction, cfg.correlation_time_s
    )
    error *= np.array([cfg.sigma_m, cfg.sigma_m, cfg.heading_sigma_rad])
    pose, outliers = _with_outliers(at, at + error, cfg, np.random.default_rng([seed, _OUTLIERS]))
    runs = (
        look_alike_runs(np.random.default_rng([seed, _RUNS]), utime, at, cfg) if kind == "look-alike" else ()
    )
    in_run = np.zeros(n, dtype=bool)
    for run in runs:
        k = np.arange(run.first, run.last + 1)
        pose[k] = compose(run.world_T_world, at[k]) + error[k]
        in_run[k] = True
    pose[:, 2] = wrap_angle(pose[:, 2])
    stated = np.diag([cfg.sigma_m**2, cfg.sigma_m**2, cfg.heading_sigma_rad**2])
    meas = Measurements(utime, pose, np.broadcast_to(stated, (n, 3, 3)).copy(), name=name)
    return RouteLog(kind, session, meas, at, outliers & ~in_run, in_run, runs, errors)


def _times(first: int, last: int, rate_hz: float) -> IntArray:
    """Row times first + round(k / rate) µs, k = 0, 1, … up to ``last``."""
    period = 1e6 / rate_hz
    k = np.arange(int((last - first) / period) + 1)
    t = first + np.round(k * period).astype(np.int64)
    return np.asarray(t[t <= last], dtype=np.int64)


def _session(truth: PoseSeries, cfg: RouteLogConfig, seed: int, kind: str) -> tuple[Session, OdometryErrors]:
    if len(truth) < 2:
        raise DataError(f"{truth.name}: a route log needs at least two ground-truth poses, got {len(truth)}")
    utime = _times(int(truth.utime[0]), int(truth.utime[-1]), cfg.odometry_rate_hz)
    stream = f"odometry_{cfg.odometry_rate_hz:g}hz"
    odometry, errors = simulate_odometry(
        interpolate_poses(truth, utime),
        utime,
        cfg.odometry,
        np.random.default_rng([seed, _ODOMETRY]),
        name=stream,
    )
    notes = (
        f"route log {kind} on {truth.name} ({len(truth)} poses), seed {seed}",
        f"odometry systematic errors: scale {errors.scale_bias:+.4f}, "
        f"turn scale {errors.turn_scale_bias:+.4f}, gyro bias {errors.gyro_bias_rad_s:+.2e} rad/s, "
        f"{errors.slip_count} slips",
    )
    session = Session(
        name=f"{Path(truth.name).stem} {kind}",
        world_frame="ENU",
        odometry={stream: odometry},
        groundtruth=truth,
        notes=notes,
    )
    return session, errors


def _ar1_errors(
    utime: IntArray, rng: np.random.Generator, correlated_fraction: float, correlation_time_s: float
) -> FloatArray:
    """(N, 3) unit-variance errors: white + AR(1) with ``correlated_fraction`` of the variance."""
    sim = replace(
        white_regressor(RegressorSimConfig()),
        correlated=True,
        correlated_fraction=correlated_fraction,
        correlation_time_s=correlation_time_s,
    )
    return unit_errors(rng, utime, sim)


def _with_outliers(
    truth: FloatArray, pose: FloatArray, config: RouteLogConfig, rng: np.random.Generator
) -> tuple[FloatArray, BoolArray]:
    """(N, 3) ``pose`` with each frame, with probability ``outlier_fraction``, replaced by a gross
    outlier (position uniform in the disc of ``outlier_radius_m`` around the truth, heading uniform),
    and the (N,) mask of those frames."""
    out = pose.copy()
    outlier = np.asarray(rng.random(truth.shape[0]) < config.outlier_fraction)
    k = int(np.count_nonzero(outlier))
    r = config.outlier_radius_m * np.sqrt(rng.random(k))
    a = rng.uniform(-np.pi, np.pi, k)
    out[outlier, 0] = truth[outlier, 0] + r * np.cos(a)
    out[outlier, 1] = truth[outlier, 1] + r * np.sin(a)
    out[outlier, 2] = rng.uniform(-np.pi, np.pi, k)
    return out, outlier


def _biased(
    truth: FloatArray, utime: IntArray, config: RouteLogConfig, rng: np.random.Generator
) -> tuple[FloatArray, FloatArray, float]:
    """The biased regressor: (N, 3) poses, (N, 3, 3) calibrated stated covariances, the factor k on σ.

    z = c + shrink·(truth − c) + e (positions; c the centroid of ``truth``), θ = θ_true + e_θ, with e an
    AR(1) of σ (``bias_sigma_m``, ``bias_sigma_m``, ``bias_heading_sigma_rad``) and τ
    ``bias_correlation_time_s``. The stated covariance is k² Σ₀, Σ₀ = diag(σ²), with k² the median of
    eᵀ Σ₀⁻¹ e over the log divided by the χ²₃ median, so the log's median NEES is :data:`CHI2_3_MEDIAN`.
    """
    sigma = np.array([config.bias_sigma_m, config.bias_sigma_m, config.bias_heading_sigma_rad])
    e = _ar1_errors(utime, rng, 1.0, config.bias_correlation_time_s) * sigma
    centre = truth[:, :2].mean(axis=0)
    pose = truth + e
    pose[:, :2] = centre + config.bias_shrink * (truth[:, :2] - centre) + e[:, :2]
    pose[:, 2] = wrap_angle(pose[:, 2])
    err = pose - truth
    err[:, 2] = wrap_angle(err[:, 2])
    scale2 = float(np.median(np.sum((err / sigma) ** 2, axis=1))) / CHI2_3_MEDIAN
    stated = np.diag(sigma**2) * scale2
    return pose, np.broadcast_to(stated, (truth.shape[0], 3, 3)).copy(), float(np.sqrt(scale2))


def look_alike_transform(
    rng: np.random.Generator, truth: FloatArray, offset_m: tuple[float, float], rotation_rad: float
) -> FloatArray:
    """world_T_world (3,) of one look-alike run over the true poses ``truth`` (M, 3).

    A rotation φ uniform in ±``rotation_rad`` about the run's first true position and a translation of
    length uniform in ``offset_m`` in a uniform direction; drawn again (up to 50 times, then with φ = 0,
    which keeps the offset constant) until every frame's reported position is within ``offset_m`` of its
    true one — so on long runs large rotations are rarer than uniform.
    """
    lo, hi = offset_m
    first = truth[0, :2]
    transform = np.zeros(3)
    for attempt in range(_TRANSFORM_TRIES + 1):
        phi = float(rng.uniform(-rotation_rad, rotation_rad)) if attempt < _TRANSFORM_TRIES else 0.0
        distance, direction = float(rng.uniform(lo, hi)), float(rng.uniform(-np.pi, np.pi))
        c, s = np.cos(phi), np.sin(phi)
        rotated_first = np.array([c * first[0] - s * first[1], s * first[0] + c * first[1]])
        shift = first + distance * np.array([np.cos(direction), np.sin(direction)]) - rotated_first
        transform = np.array([shift[0], shift[1], phi])
        d = np.linalg.norm(compose(transform, truth)[:, :2] - truth[:, :2], axis=1)
        if np.all((d >= lo) & (d <= hi)):
            break
    return transform


def look_alike_runs(
    rng: np.random.Generator, utime: IntArray, truth: FloatArray, config: RouteLogConfig
) -> tuple[LookAlikeRun, ...]:
    """The look-alike runs over measurements at ``utime`` (N,) µs with true poses ``truth`` (N, 3).

    From one run's end (or the log's start) to the next run's start the robot travels an exponential
    distance of mean 1 km / ``look_alike_runs_per_km``; a run lasts uniform in ``look_alike_duration_s``
    and keeps its frames' times inside it; a run that would pass the log's end is not made.
    """
    if config.look_alike_runs_per_km == 0:
        return ()
    step = np.hypot(*np.diff(truth[:, :2], axis=0).T)
    travelled = np.concatenate([[0.0], np.cumsum(step)])
    t = (utime - utime[0]) / 1e6
    mean_gap_m = 1000.0 / config.look_alike_runs_per_km
    runs: list[LookAlikeRun] = []
    start_m = 0.0
    while True:
        start_m += float(rng.exponential(mean_gap_m))
        first = int(np.searchsorted(travelled, start_m))
        duration = float(rng.uniform(*config.look_alike_duration_s))
        if first >= t.size or t[first] + duration > t[-1]:
            break
        last = int(np.searchsorted(t, t[first] + duration, side="right")) - 1
        if last > first:
            transform = look_alike_transform(
                rng, truth[first : last + 1], config.look_alike_offset_m, config.look_alike_rotation_rad
            )
            runs.append(LookAlikeRun(first, last, transform))
        start_m = float(travelled[last])
    return tuple(runs)
