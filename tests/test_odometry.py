"""The odometry accumulator against GTSAM's own composition, Monte Carlo, and its contracts."""

from __future__ import annotations

import itertools
from pathlib import Path

import gtsam
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from relocalize import geometry
from relocalize.errors import ConfigError, DataError
from relocalize.odometry import (
    AccumulatorConfig,
    OdometryNoiseConfig,
    RelativePoses,
    accumulate,
    coverage_mask,
    integrate,
    model_step_covariance,
)
from relocalize.types import FloatArray, Odometry

NO_FLOOR = OdometryNoiseConfig(min_position_sigma_m=0.0, min_heading_sigma_rad=0.0)
EXACT = AccumulatorConfig(noise=NO_FLOOR)


def _random_cov(rng: np.random.Generator, n: int, scale: float) -> FloatArray:
    """Anisotropic, correlated PSD step covariances."""
    a = rng.normal(size=(n, 3, 3)) * scale
    a[:, 2, :] *= 0.3
    return np.asarray(a @ np.swapaxes(a, 1, 2))


def _turning_stream(rng: np.random.Generator, n: int = 300) -> Odometry:
    """Relative odometry with sharp turns (up to ±0.8 rad per step) and anisotropic covariances."""
    utime = np.cumsum(rng.integers(8_000, 12_000, n)).astype(np.int64)
    inc = np.c_[rng.normal(0.3, 0.1, n), rng.normal(0.0, 0.05, n), rng.uniform(-0.8, 0.8, n)]
    return Odometry(utime, inc, "relative", _random_cov(rng, n, 0.02), "per-step")


def _to_absolute(odo: Odometry) -> Odometry:
    """The same motion as integrated poses (row 0 at an arbitrary odometry-frame pose)."""
    poses = [np.array([3.0, -2.0, 2.5])]
    for d in odo.pose[1:]:
        poses.append(geometry.compose(poses[-1], d))
    cov = None if odo.step_covariance is None else odo.step_covariance.copy()
    if cov is not None:
        cov[0] = 0.0
    return Odometry(odo.utime, np.array(poses), "absolute", cov, "per-step")


def _gtsam_loop(inc: FloatArray, cov: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Sequential reference: gtsam.Pose2.compose with its H1/H2 Jacobians."""
    pose, sigma = gtsam.Pose2(), np.zeros((3, 3))
    for d, q in zip(inc, cov, strict=True):
        h1, h2 = np.zeros((3, 3), order="F"), np.zeros((3, 3), order="F")
        pose = pose.compose(gtsam.Pose2(*d), h1, h2)
        sigma = h1 @ sigma @ h1.T + h2 @ q @ h2.T
    return np.array([pose.x(), pose.y(), pose.theta()]), sigma


def _step_cov(odo: Odometry) -> FloatArray:
    assert odo.step_covariance is not None
    return odo.step_covariance


def test_matches_gtsam_sequential_compose_on_row_aligned_queries() -> None:
    rng = np.random.default_rng(1)
    odo = _turning_stream(rng)
    rows = np.array([2, 3, 30, 31, 32, 120, 299])
    result = accumulate(odo, odo.utime[rows], EXACT)
    assert len(result) == rows.size - 1
    assert result.covariance_source == "log" and result.mode == "se2"
    np.testing.assert_array_equal(result.utime_start, odo.utime[rows[:-1]])
    np.testing.assert_array_equal(result.utime_end, odo.utime[rows[1:]])
    for i, (a, b) in enumerate(itertools.pairwise(rows)):
        mean, sigma = _gtsam_loop(odo.pose[a + 1 : b + 1], _step_cov(odo)[a + 1 : b + 1])
        np.testing.assert_allclose(result.delta[i], mean, atol=1e-12)
        np.testing.assert_allclose(result.covariance[i], sigma, atol=1e-13, rtol=1e-10)
        assert result.n_increments[i] == b - a
        assert result.path_length_m[i] == pytest.approx(np.hypot(*odo.pose[a + 1 : b + 1, :2].T).sum())


def test_split_at_a_query_between_rows_is_exact() -> None:
    rng = np.random.default_rng(3)
    rel = _turning_stream(rng, 60)
    odo = _to_absolute(rel)
    t, s1, s2 = odo.utime, 0.3, 0.75
    q = np.array([t[10] + round(s1 * (t[11] - t[10])), t[25] + round(s2 * (t[26] - t[25]))], dtype=np.int64)
    f1 = (q[0] - t[10]) / (t[11] - t[10])
    f2 = (q[1] - t[25]) / (t[26] - t[25])
    result = accumulate(odo, q, EXACT)
    # Mean: the SE(2) geodesic interpolation of the integrated poses at both ends.
    start = geometry.interpolate_se2(odo.pose[10], odo.pose[11], f1)
    end = geometry.interpolate_se2(odo.pose[25], odo.pose[26], f2)
    np.testing.assert_allclose(result.delta[0], geometry.between(start, end), atol=1e-12)
    # Covariance: the GTSAM loop over the two split parts and the whole rows between them.
    cov = _step_cov(odo)
    first = geometry.expmap((1 - f1) * geometry.logmap(rel.pose[11]))
    last = geometry.expmap(f2 * geometry.logmap(rel.pose[26]))
    inc = np.vstack([first, rel.pose[12:26], last])
    qs = np.concatenate([(1 - f1) * cov[11:12], cov[12:26], f2 * cov[26:27]])
    mean, sigma = _gtsam_loop(inc, qs)
    np.testing.assert_allclose(result.delta[0], mean, atol=1e-12)
    np.testing.assert_allclose(result.covariance[0], sigma, atol=1e-13, rtol=1e-10)
    assert result.n_increments[0] == 16


def test_several_queries_inside_one_increment_compose_back_to_it() -> None:
    rng = np.random.default_rng(4)
    odo = _turning_stream(rng, 5)
    t = odo.utime
    q = np.linspace(t[2], t[3], 5).round().astype(np.int64)
    parts = accumulate(odo, q, EXACT)
    total = parts.delta[0]
    for d in parts.delta[1:]:
        total = geometry.compose(total, d)
    np.testing.assert_allclose(total, odo.pose[3], atol=1e-12)
    frac = np.diff(q) / (t[3] - t[2])
    np.testing.assert_allclose(parts.covariance, frac[:, None, None] * _step_cov(odo)[3], rtol=1e-12)


def test_relative_and_absolute_inputs_agree() -> None:
    rng = np.random.default_rng(5)
    rel = _turning_stream(rng, 200)
    odo = _to_absolute(rel)
    t = rel.utime
    q = np.sort(rng.choice(np.arange(t[0], t[-1]), 25, replace=False)).astype(np.int64)
    a, b = accumulate(rel, q, EXACT), accumulate(odo, q, EXACT)
    np.testing.assert_allclose(a.delta, b.delta, atol=1e-10)
    np.testing.assert_allclose(a.covariance, b.covariance, atol=1e-12, rtol=1e-9)


def _sample_noisy_intervals(
    inc: FloatArray, cov: FloatArray, n_samples: int, rng: np.random.Generator
) -> FloatArray:
    """Log(Δ_true⁻¹ ∘ Δ_noisy) for noisy increments δ_k ⊕ Exp(ξ_k), ξ_k ~ N(0, Q_k) (GTSAM's tangent)."""
    true = np.zeros(3)
    noisy = np.zeros((n_samples, 3))
    for d, q in zip(inc, cov, strict=True):
        xi = rng.multivariate_normal(np.zeros(3), q, size=n_samples)
        noisy = geometry.compose(noisy, geometry.retract(d, xi))
        true = geometry.compose(true, d)
    return geometry.local_coordinates(true, noisy)


def test_monte_carlo_covariance_matches_the_gtsam_tangent() -> None:
    rng = np.random.default_rng(6)
    n = 25
    utime = np.arange(n, dtype=np.int64) * 10_000
    inc = np.c_[np.full(n, 0.5), rng.normal(0.0, 0.05, n), np.full(n, 0.12)]  # 3 rad over the interval
    cov = _random_cov(rng, n, 0.01)
    odo = Odometry(utime, inc, "relative", cov, "per-step")
    result = accumulate(odo, utime[[0, -1]], EXACT)
    err = _sample_noisy_intervals(inc[1:], cov[1:], 40_000, rng)
    sampled = np.cov(err.T)
    predicted = result.covariance[0]
    scale = np.sqrt(np.outer(np.diag(predicted), np.diag(predicted)))
    assert np.max(np.abs(sampled - predicted) / scale) < 0.04
    # The same covariance on the start pose's axes is measurably wrong (the test can fail).
    rotated = geometry.covariance_body_to_world(predicted, result.delta[0, 2])
    assert np.max(np.abs(sampled - rotated) / scale) > 0.2


def test_naive_sum_differs_on_a_turning_path_and_agrees_on_a_straight_one() -> None:
    n = 101
    utime = np.arange(n, dtype=np.int64) * 10_000
    step_cov = np.broadcast_to(np.diag([1e-4, 4e-5, 1e-6]), (n, 3, 3)).copy()
    turning = Odometry(utime, np.tile([0.1, 0.0, np.pi / 100], (n, 1)), "relative", step_cov, "per-step")
    se2 = accumulate(turning, utime[[0, -1]], EXACT)
    naive = accumulate(turning, utime[[0, -1]], AccumulatorConfig(mode="naive", noise=NO_FLOOR))
    assert naive.mode == "naive"
    # A half circle of length 10 m: the chord is 2r = 20/π ≈ 6.37 m across; the naive sum walks 10 m ahead.
    np.testing.assert_allclose(se2.delta[0, :2], [0.0, 20 / np.pi], atol=0.11)  # a 100-gon, not a circle
    np.testing.assert_allclose(naive.delta[0], [10.0, 0.0, geometry.wrap_angle(np.pi)], atol=1e-9)
    np.testing.assert_allclose(naive.covariance[0], 100 * step_cov[0], rtol=1e-12)
    assert np.abs(se2.covariance[0] - naive.covariance[0]).max() > 1e-3
    straight = Odometry(utime, np.tile([0.1, 0.0, 0.0], (n, 1)), "relative", step_cov, "per-step")
    a = accumulate(straight, utime[[0, 50, 100]], EXACT)
    b = accumulate(straight, utime[[0, 50, 100]], AccumulatorConfig(mode="naive", noise=NO_FLOOR))
    np.testing.assert_allclose(a.delta, b.delta, atol=1e-12)


def test_noise_model_is_used_and_announced_when_the_log_has_none() -> None:
    rng = np.random.default_rng(7)
    rel = _turning_stream(rng, 40)
    missing = Odometry(rel.utime, rel.pose, "relative", None, "missing")
    zero = Odometry(rel.utime, rel.pose, "relative", np.zeros((40, 3, 3)), "per-step")
    q = rel.utime[[0, 20, 39]]
    a, b = accumulate(missing, q), accumulate(zero, q)
    assert a.covariance_source == b.covariance_source == "model"
    assert "missing" in a.covariance_detail and "all zero" in b.covariance_detail
    dropped = Odometry(rel.utime, rel.pose, "relative", None, "zero")  # as the readers record it
    assert "all zero" in accumulate(dropped, q).covariance_detail
    assert "m/√m" in a.covariance_detail
    np.testing.assert_allclose(a.covariance, b.covariance)
    assert np.all(np.linalg.eigvalsh(a.covariance) > 0)
    forced = accumulate(rel, q, AccumulatorConfig(covariance_source="model"))
    assert forced.covariance_source == "model" and "configured" in forced.covariance_detail
    with pytest.raises(DataError, match="missing"):
        accumulate(missing, q, AccumulatorConfig(covariance_source="log"))


def test_noise_model_does_not_depend_on_the_odometry_rate() -> None:
    """The same constant-curvature arc logged at 100 Hz and at 5 Hz gets the same interval covariance."""
    duration_us = 10_000_000

    def arc(rate_hz: int) -> Odometry:
        n = duration_us * rate_hz // 1_000_000
        utime = np.arange(n + 1, dtype=np.int64) * (1_000_000 // rate_hz)
        step = geometry.expmap(np.array([1.0, 0.0, 0.2]) / rate_hz)  # 1 m/s, 0.2 rad/s
        return Odometry(utime, np.tile(step, (n + 1, 1)), "relative", None, "missing")

    q = np.array([0, 3_000_000, duration_us], dtype=np.int64)
    fast, slow = accumulate(arc(100), q, EXACT), accumulate(arc(5), q, EXACT)
    np.testing.assert_allclose(fast.delta, slow.delta, atol=1e-12)
    # Variances add exactly; what remains is the discretisation of where along a step the noise enters
    # (a 5 Hz step is 0.2 m long), a few per cent of the lever-arm terms. A per-step sigma would differ 20×.
    np.testing.assert_allclose(fast.covariance[:, 2, 2], slow.covariance[:, 2, 2], rtol=1e-5)  # chord vs arc
    diff = np.linalg.norm(fast.covariance - slow.covariance, axis=(1, 2))
    assert np.all(diff < 0.06 * np.linalg.norm(fast.covariance, axis=(1, 2)))


def test_model_step_covariance_units() -> None:
    noise = OdometryNoiseConfig(
        along_sigma_m_per_sqrt_m=0.1,
        across_sigma_m_per_sqrt_m=0.05,
        heading_sigma_rad_per_sqrt_rad=0.02,
        heading_sigma_rad_per_sqrt_m=0.01,
        position_sigma_m_per_sqrt_s=0.003,
        heading_sigma_rad_per_sqrt_s=0.001,
    )
    cov = model_step_covariance(np.array([[3.0, 4.0, -0.5]]), np.array([2.0]), noise)[0]
    np.testing.assert_allclose(
        np.diag(cov),
        [0.01 * 5 + 9e-6 * 2, 0.0025 * 5 + 9e-6 * 2, 4e-4 * 0.5 + 1e-4 * 5 + 1e-6 * 2],
    )
    assert np.count_nonzero(cov - np.diag(np.diag(cov))) == 0


def test_scale_and_floors() -> None:
    rng = np.random.default_rng(8)
    rel = _turning_stream(rng, 30)
    q = rel.utime[[0, 15, 29]]
    base = accumulate(rel, q, EXACT)
    scaled = accumulate(rel, q, AccumulatorConfig(covariance_scale=4.0, noise=NO_FLOOR))
    np.testing.assert_allclose(scaled.covariance, 4.0 * base.covariance, rtol=1e-12)


def test_log_source_refuses_an_all_zero_covariance_and_floors_apply_to_the_model() -> None:
    utime = np.arange(11, dtype=np.int64) * 10_000
    still = Odometry(utime, np.zeros((11, 3)), "relative", np.zeros((11, 3, 3)), "per-step")
    with pytest.raises(DataError, match="all zero"):
        accumulate(still, utime[[0, 10]], AccumulatorConfig(covariance_source="log"))
    noise = OdometryNoiseConfig(
        position_sigma_m_per_sqrt_s=0.0,
        heading_sigma_rad_per_sqrt_s=0.0,
        min_position_sigma_m=0.01,
        min_heading_sigma_rad=0.001,
    )
    parked = accumulate(still, utime[[0, 10]], AccumulatorConfig(noise=noise))
    np.testing.assert_allclose(parked.covariance[0], np.diag([1e-4, 1e-4, 1e-6]))


def test_coverage() -> None:
    rng = np.random.default_rng(9)
    odo = _turning_stream(rng, 20)
    t = odo.utime
    q = np.array([t[0] - 1, t[0], t[5] + 7, t[-1], t[-1] + 1], dtype=np.int64)
    np.testing.assert_array_equal(coverage_mask(odo, q), [False, True, True, True, False])
    with pytest.raises(DataError, match=r"query 0\) is outside the odometry coverage"):
        accumulate(odo, q)
    gappy = Odometry(np.array([0, 10, 5_000, 5_010], dtype=np.int64), np.zeros((4, 3)), "relative")
    np.testing.assert_array_equal(
        coverage_mask(gappy, np.array([5, 10, 100, 5_005], dtype=np.int64), max_gap_us=1_000),
        [True, True, False, True],
    )
    with pytest.raises(DataError, match="strictly increasing"):
        accumulate(odo, t[[3, 3, 4]])
    assert len(accumulate(odo, t[:1])) == 0


def test_config_validation() -> None:
    with pytest.raises(ConfigError):
        AccumulatorConfig(mode="sum")  # type: ignore[arg-type]
    with pytest.raises(ConfigError):
        AccumulatorConfig(covariance_scale=0.0)
    with pytest.raises(ConfigError):
        OdometryNoiseConfig(along_sigma_m_per_sqrt_m=-1.0)


def test_long_session_keeps_interval_precision() -> None:
    """200 km of driving in circles: the last interval is as exact as the first."""
    n = 200_001
    rng = np.random.default_rng(10)
    utime = np.arange(n, dtype=np.int64) * 10_000
    inc = np.c_[np.full(n, 1.0), np.zeros(n), rng.normal(0.01, 0.01, n)]
    cov = np.broadcast_to(np.diag([1e-4, 1e-5, 1e-7]), (n, 3, 3))
    odo = Odometry(utime, inc, "relative", cov, "per-step")
    q = utime[::100]
    result = accumulate(odo, q, EXACT)
    mean, sigma = _gtsam_loop(inc[-100:], cov[-100:])
    np.testing.assert_allclose(result.delta[-1], mean, atol=1e-9)
    np.testing.assert_allclose(result.covariance[-1], sigma, rtol=1e-8, atol=1e-14)


def test_integrate_matches_sequential_dead_reckoning() -> None:
    rng = np.random.default_rng(11)
    rel = _turning_stream(rng, 80)
    odo = _to_absolute(rel)
    start = np.array([10.0, -5.0, -2.0])
    start_cov = np.array([[0.04, 0.01, 0.002], [0.01, 0.09, -0.003], [0.002, -0.003, 0.01]])
    rows = np.array([4, 5, 20, 79])
    series = integrate(odo, odo.utime[rows], start, EXACT, start_covariance=start_cov)
    assert series.covariance is not None
    np.testing.assert_allclose(series.pose[0], start)
    np.testing.assert_allclose(series.covariance[0], start_cov, atol=1e-15)
    cov = _step_cov(odo)
    for i, r in enumerate(rows[1:], start=1):
        pose = gtsam.Pose2(*start)
        sigma = geometry.covariance_world_to_body(start_cov, start[2])
        for k in range(rows[0] + 1, r + 1):
            h1, h2 = np.zeros((3, 3), order="F"), np.zeros((3, 3), order="F")
            pose = pose.compose(gtsam.Pose2(*rel.pose[k]), h1, h2)
            sigma = h1 @ sigma @ h1.T + h2 @ cov[k] @ h2.T
        np.testing.assert_allclose(series.pose[i], [pose.x(), pose.y(), pose.theta()], atol=1e-10)
        world = geometry.covariance_body_to_world(sigma, pose.theta())
        np.testing.assert_allclose(series.covariance[i], world, atol=1e-12, rtol=1e-9)


def test_real_nclt_odometry_dead_reckoning_tracks_the_ground_truth(shared_fixtures: Path) -> None:
    """NCLT 2012-01-08: the dataset's relative odometry (no covariance) integrated from the first
    ground-truth pose stays within metres of the truth over the 677 m of the fixture."""
    from relocalize.evaluation import ape
    from relocalize.io.nclt import read_groundtruth, read_odometry_relative

    root = shared_fixtures / "nclt_2012-01-08"
    odo, _ = read_odometry_relative(root / "sensor_data/2012-01-08/odometry_mu.csv", None)
    truth, _ = read_groundtruth(root / "groundtruth_2012-01-08.csv")
    truth = truth.slice(coverage_mask(odo, truth.utime))
    assert len(truth) == 1500
    track = integrate(odo, truth.utime, truth.pose[0])
    ate = ape(track, truth).statistics
    assert ate.mean < 4.0 and ate.max < 8.0  # measured: 2.86 m mean, 5.39 m max
    assert ape(track, truth, align="se2").statistics.mean < 1.5  # measured: 0.79 m
    intervals = accumulate(odo, truth.utime)
    assert intervals.covariance_source == "model" and "missing" in intervals.covariance_detail
    assert np.all(np.linalg.eigvalsh(intervals.covariance) > 0)


def test_integrate_degenerate_query_counts() -> None:
    rng = np.random.default_rng(12)
    odo = _turning_stream(rng, 10)
    start = np.array([1.0, 2.0, 3.0])
    assert len(integrate(odo, odo.utime[:0], start)) == 0
    one = integrate(odo, odo.utime[3:4], start)
    np.testing.assert_array_equal(one.pose, [start])
    assert one.covariance is not None and not one.covariance.any()


def _compose_parts(parts: RelativePoses) -> tuple[FloatArray, FloatArray]:
    delta, sigma = parts.delta[0], parts.covariance[0]
    for d, c in zip(parts.delta[1:], parts.covariance[1:], strict=True):
        ad = geometry.adjoint(geometry.inverse(d))
        delta, sigma = geometry.compose(delta, d), ad @ sigma @ ad.T + c
    return delta, sigma


@settings(derandomize=True, max_examples=25, deadline=None)
@given(
    st.lists(st.integers(min_value=0, max_value=299), min_size=3, max_size=12, unique=True),
    st.lists(st.integers(min_value=0, max_value=2_900_000), min_size=3, max_size=12, unique=True),
)
def test_intervals_compose_to_the_whole(rows: list[int], cuts: list[int]) -> None:
    """Δ_AC = Δ_AB ∘ Δ_BC and Σ_AC = Ad(Δ_BC⁻¹) Σ_AB Ad(Δ_BC⁻¹)ᵀ + Σ_BC: exactly at odometry rows; at
    arbitrary times the proportional split of the straddling increments' covariance is exact to first
    order in the increment: the second-order remainder is about s(1 − s)·|ad(δ)| for a split at fraction s
    of one increment δ, which on this 100 Hz stream (0.01 m, 0.004 rad per step, covariances scaled so the
    normalised cross terms reach ~4e-3) stays below 2e-3. An interval of one split increment (cuts 0 µs and
    155 µs inside a 10,000 µs step) measured 1.00005e-3."""
    rng = np.random.default_rng(13)
    odo = _turning_stream(rng, 300)
    q = odo.utime[np.sort(rows)]
    delta, sigma = _compose_parts(accumulate(odo, q, EXACT))
    whole = accumulate(odo, q[[0, -1]], EXACT)
    np.testing.assert_allclose(delta, whole.delta[0], atol=1e-9)
    np.testing.assert_allclose(sigma, whole.covariance[0], rtol=1e-8, atol=1e-15)
    n = 300
    utime = np.arange(n, dtype=np.int64) * 10_000
    smooth = Odometry(utime, np.tile([0.01, 0.0005, 0.004], (n, 1)), "relative", _random_cov(rng, n, 1e-3))
    q = np.sort(np.asarray(cuts, dtype=np.int64))
    delta, sigma = _compose_parts(accumulate(smooth, q, EXACT))
    whole = accumulate(smooth, q[[0, -1]], EXACT)
    np.testing.assert_allclose(delta, whole.delta[0], atol=1e-12)
    scale = np.sqrt(np.outer(np.diag(whole.covariance[0]), np.diag(whole.covariance[0])))
    assert np.max(np.abs(sigma - whole.covariance[0]) / scale) < 2e-3


def test_config_merges_from_overrides() -> None:
    from relocalize.config import resolve

    cfg = resolve(AccumulatorConfig, overrides=["mode=naive", "noise.along_sigma_m_per_sqrt_m=0.1"])
    assert cfg.mode == "naive" and cfg.noise.along_sigma_m_per_sqrt_m == 0.1
    assert cfg.noise.across_sigma_m_per_sqrt_m == OdometryNoiseConfig().across_sigma_m_per_sqrt_m
    with pytest.raises(ConfigError, match=r"unknown configuration key noise\.along_sigma"):
        resolve(AccumulatorConfig, overrides=["noise.along_sigma=0.1"])
