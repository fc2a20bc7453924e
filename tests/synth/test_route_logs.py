"""Route logs on KITTI 00's real ground truth: each error kind has the properties it claims, and replays."""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

import numpy as np
import pytest

from relocalize.errors import ConfigError, DataError
from relocalize.geometry import compose, rotation_matrix, wrap_angle
from relocalize.replay.config import ReplayConfig
from relocalize.replay.loop import replay
from relocalize.synth.route_logs import (
    CHI2_3_MEDIAN,
    ROUTE_LOG_KINDS,
    RouteLog,
    RouteLogConfig,
    build_route_log,
    look_alike_transform,
    route_log,
    route_truth,
)
from relocalize.types import PoseSeries

SLICE_S = 120.0


@lru_cache(maxsize=2)
def _truth(folder: Path) -> PoseSeries:
    return route_truth(folder / "KITTI_00_gt.txt", folder / "KITTI_00_gt_times.txt")


@lru_cache(maxsize=8)
def _log(folder: Path, kind: str, seed: int = 0) -> RouteLog:
    return build_route_log(_truth(folder), kind, seed=seed)


def _errors(log: RouteLog) -> np.ndarray:
    e = log.measurements.pose - log.truth
    e[:, 2] = wrap_angle(e[:, 2])
    return e


def _autocorrelation(x: np.ndarray, lag: int, keep: np.ndarray | None = None) -> float:
    """Correlation of x[k] with x[k + lag] over the pairs where both are kept."""
    ok = np.ones(x.shape[0], dtype=bool) if keep is None else keep
    pair = ok[:-lag] & ok[lag:]
    return float(np.corrcoef(x[:-lag][pair], x[lag:][pair])[0, 1])


def test_route_truth_is_the_planar_kitti_route(shared_fixtures: Path) -> None:
    truth = _truth(shared_fixtures)
    assert len(truth) == 4541 and truth.utime[0] == 0 and truth.utime[-1] == 470_581_600
    length = float(np.sum(np.hypot(*np.diff(truth.pose[:, :2], axis=0).T)))
    assert 3700.0 < length < 3750.0  # KITTI 00: a 3.7 km drive


def test_good_errors_have_the_stated_sigma_and_the_ar1_share(shared_fixtures: Path) -> None:
    cfg = RouteLogConfig()
    log = _log(shared_fixtures, "good")
    e, clean = _errors(log), ~log.outlier_mask
    stated = np.diag([cfg.sigma_m**2, cfg.sigma_m**2, cfg.heading_sigma_rad**2])
    np.testing.assert_allclose(log.measurements.covariance, np.broadcast_to(stated, (len(e), 3, 3)))
    assert np.std(e[clean, :2]) == pytest.approx(cfg.sigma_m, rel=0.10)
    assert np.std(e[clean, 2]) == pytest.approx(cfg.heading_sigma_rad, rel=0.10)
    # lag 1 (0.5 s): only the AR(1) part is correlated, with ρ = exp(−Δt/τ)
    expected = cfg.correlated_fraction * np.exp(-1.0 / cfg.measurement_rate_hz / cfg.correlation_time_s)
    lag1 = np.mean([_autocorrelation(e[:, i], 1, clean) for i in range(3)])
    assert lag1 == pytest.approx(expected, abs=0.08)
    white = build_route_log(
        _truth(shared_fixtures), "good", seed=0, config=RouteLogConfig(correlated_fraction=0.0)
    )
    assert abs(_autocorrelation(_errors(white)[:, 0], 1, ~white.outlier_mask)) < 0.1


def test_good_outliers_are_gross_and_about_the_configured_share(shared_fixtures: Path) -> None:
    cfg = RouteLogConfig()
    log = _log(shared_fixtures, "good")
    n, k = len(log.measurements), int(np.count_nonzero(log.outlier_mask))
    assert abs(k - cfg.outlier_fraction * n) < 4.0 * np.sqrt(n * cfg.outlier_fraction)
    distance = np.linalg.norm(_errors(log)[log.outlier_mask, :2], axis=1)
    assert np.all(distance <= cfg.outlier_radius_m) and np.median(distance) > 20.0
    # the stated covariance of an outlier is the same small one: confidently wrong
    np.testing.assert_allclose(log.measurements.covariance[log.outlier_mask], log.measurements.covariance[:k])
    assert not np.any(log.look_alike_mask) and log.look_alike_runs == ()


def test_biased_kind_looks_calibrated_but_is_tens_of_metres_off(shared_fixtures: Path) -> None:
    log = _log(shared_fixtures, "biased")
    e, cov = _errors(log), log.measurements.covariance
    nees = np.einsum("ni,nij,nj->n", e, np.linalg.inv(cov), e)
    assert np.median(nees) == pytest.approx(CHI2_3_MEDIAN, rel=0.05)
    assert abs(CHI2_3_MEDIAN - 2.366) < 1e-3
    assert np.allclose(cov[:, 0, 0], cov[:, 1, 1]) and np.allclose(cov[:, 0, 1], 0.0)  # isotropic
    assert np.sqrt(np.mean(np.sum(e[:, :2] ** 2, axis=1))) > 10.0
    lag = round(10.0 * RouteLogConfig().measurement_rate_hz)  # 10 s
    assert min(_autocorrelation(e[:, i], lag) for i in range(2)) > 0.5
    assert not np.any(log.outlier_mask | log.look_alike_mask)


def test_look_alike_runs_are_offset_and_move_with_the_robot(shared_fixtures: Path) -> None:
    cfg = RouteLogConfig()
    log, good = _log(shared_fixtures, "look-alike"), _log(shared_fixtures, "good")
    m, truth = log.measurements, log.truth
    assert len(log.look_alike_runs) >= 2
    in_run = np.zeros(len(m), dtype=bool)
    sigma_step = np.sqrt(2.0) * cfg.sigma_m  # σ of the difference of two frames' errors, at most
    for run in log.look_alike_runs:
        k = np.arange(run.first, run.last + 1)
        in_run[k] = True
        assert (run.last - run.first) / cfg.measurement_rate_hz <= cfg.look_alike_duration_s[1]
        mapped = np.linalg.norm(compose(run.world_T_world, truth[k])[:, :2] - truth[k, :2], axis=1)
        assert np.all((mapped >= 40.0 - 1e-9) & (mapped <= 120.0 + 1e-9))
        offset = np.linalg.norm(m.pose[k, :2] - truth[k, :2], axis=1)
        assert np.all((offset > 40.0 - 5 * cfg.sigma_m) & (offset < 120.0 + 5 * cfg.sigma_m))
        # moving with the robot: each step is the true step, turned by the run's rotation
        step = np.diff(m.pose[k, :2], axis=0)
        true_step = np.diff(truth[k, :2], axis=0) @ rotation_matrix(run.world_T_world[2]).T
        assert np.all(np.linalg.norm(step - true_step, axis=1) < 5.0 * sigma_step)
        assert np.median(np.linalg.norm(true_step, axis=1)) > 2.0  # the car moves metres per frame
    np.testing.assert_array_equal(in_run, log.look_alike_mask)
    assert not np.any(log.outlier_mask & log.look_alike_mask)
    # outside the runs the look-alike log is the good one; the stated covariance is the same small one
    np.testing.assert_array_equal(m.pose[~in_run], good.measurements.pose[~in_run])
    np.testing.assert_array_equal(m.covariance, good.measurements.covariance)
    assert "look-alike" in m.name


def test_look_alike_transform_falls_back_to_a_constant_offset() -> None:
    # a straight 2 km run and a 1 mm offset range: only no rotation keeps every frame in range
    truth = np.column_stack([np.linspace(0.0, 2000.0, 50), np.zeros(50), np.zeros(50)])
    t = look_alike_transform(np.random.default_rng(1), truth, (100.0, 100.001), 0.3)
    offset = np.linalg.norm(compose(t, truth)[:, :2] - truth[:, :2], axis=1)
    assert t[2] == 0.0 and np.ptp(offset) < 1e-9 and 100.0 <= offset[0] <= 100.001


def test_odometry_covers_the_route_and_every_kind_shares_it(shared_fixtures: Path) -> None:
    truth = _truth(shared_fixtures)
    logs = [_log(shared_fixtures, kind) for kind in ROUTE_LOG_KINDS]
    session = logs[0].session
    odometry = session.primary_odometry()
    assert session.groundtruth is truth and session.world_frame == "ENU"
    assert odometry.utime[0] == truth.utime[0] and odometry.utime[-1] <= truth.utime[-1]
    assert np.all(np.diff(odometry.utime) == 10_000)  # 100 Hz
    assert odometry.step_covariance is not None and odometry.covariance_source == "per-step"
    m = logs[0].measurements
    assert odometry.utime[0] <= m.utime[0] and m.utime[-1] <= odometry.utime[-1]
    assert np.all(np.diff(m.utime) == 500_000)  # 2 Hz
    for other in logs[1:]:
        np.testing.assert_array_equal(other.session.primary_odometry().pose, odometry.pose)
        np.testing.assert_array_equal(other.measurements.utime, m.utime)


@pytest.mark.parametrize("kind", ROUTE_LOG_KINDS)
def test_a_120_s_slice_replays(shared_fixtures: Path, kind: str) -> None:
    truth = _truth(shared_fixtures)
    piece = truth.slice(truth.utime <= truth.utime[0] + round(SLICE_S * 1e6))
    session, measurements = route_log(piece, kind, seed=0)
    assert kind in measurements.name
    result = replay(session, measurements, ReplayConfig(strategy="gate"))
    ate = result.metrics["trajectories"]["online"]["ate"]["translation_m"]["rmse"]
    assert np.isfinite(ate)
    if kind == "good":
        assert ate < 5.0  # the gate keeps the outliers out: metres, not tens of metres


def test_route_logs_are_seeded(shared_fixtures: Path) -> None:
    truth = _truth(shared_fixtures)
    piece = truth.slice(truth.utime <= truth.utime[0] + round(SLICE_S * 1e6))
    a, b = (build_route_log(piece, "look-alike", seed=3) for _ in range(2))
    c = build_route_log(piece, "look-alike", seed=4)
    np.testing.assert_array_equal(a.measurements.pose, b.measurements.pose)
    np.testing.assert_array_equal(a.session.primary_odometry().pose, b.session.primary_odometry().pose)
    assert not np.allclose(a.measurements.pose, c.measurements.pose)


def test_an_unknown_kind_is_named(shared_fixtures: Path) -> None:
    with pytest.raises(ConfigError, match=r"kind 'lookalike' is unknown.*'look-alike'"):
        route_log(_truth(shared_fixtures), "lookalike", seed=0)


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("sigma_m", 0.0),
        ("odometry_rate_hz", float("nan")),
        ("measurement_rate_hz", 200.0),
        ("correlated_fraction", 1.5),
        ("outlier_fraction", 1.0),
        ("bias_shrink", -0.1),
        ("look_alike_runs_per_km", -1.0),
        ("look_alike_duration_s", (60.0, 20.0)),
        ("look_alike_offset_m", (0.0, 120.0)),
        ("look_alike_rotation_rad", 4.0),
    ],
)
def test_a_bad_config_names_its_field(field: str, value: object) -> None:
    with pytest.raises(ConfigError, match=f"route_log.{field}"):
        RouteLogConfig(**{field: value})  # type: ignore[arg-type]


def test_a_too_short_route_is_refused() -> None:
    truth = PoseSeries(np.array([0, 400_000]), np.zeros((2, 3)), name="short")
    with pytest.raises(DataError, match=r"short: 0\.400 s of route is too short"):
        route_log(truth, "good", seed=0)
