"""APE/RPE against the spec's test vector and against evo itself; alignment and handedness."""

from __future__ import annotations

import json

import numpy as np
import pytest
from evo.core import metrics as evo_metrics
from evo.core import sync as evo_sync
from evo.core.trajectory import PoseTrajectory3D

from relocalize.errors import ConfigError, DataError
from relocalize.evaluation import (
    EvaluationConfig,
    RpeDelta,
    align_se2,
    ape,
    associate,
    evaluate_trajectory,
    is_plane_flip,
    pair_indices,
    rpe,
    umeyama,
)
from relocalize.evaluation.association import matching_time_indices
from relocalize.types import PoseSeries


def _spec_vector() -> tuple[PoseSeries, PoseSeries]:
    """formats.md §3.7: ref (i, 0.05 i², 0), identity; est (i, 0.05 i² + 0.1 i, 0), yaw 2° i; t = i s."""
    i = np.arange(10, dtype=np.float64)
    utime = np.arange(10, dtype=np.int64) * 1_000_000
    ref = PoseSeries(utime, np.c_[i, 0.05 * i**2, np.zeros(10)], name="ref")
    est = PoseSeries(utime, np.c_[i, 0.05 * i**2 + 0.1 * i, np.radians(2.0 * i)], name="est")
    return est, ref


def _check(stats: object, expected: dict[str, float], tol: float = 1e-6) -> None:
    for key, value in expected.items():
        assert getattr(stats, key) == pytest.approx(value, abs=tol), key


def test_spec_vector_ape() -> None:
    est, ref = _spec_vector()
    _check(
        ape(est, ref).statistics,
        {"rmse": 0.533854, "mean": 0.45, "median": 0.45, "std": 0.287228, "min": 0, "max": 0.9, "sse": 2.85},
    )
    # The spec's SE(3) Umeyama numbers: on this planar vector the planar (SE(2)) alignment equals it.
    se2 = ape(est, ref, align="se2")
    _check(
        se2.statistics,
        {
            "rmse": 0.131557,
            "mean": 0.114604,
            "median": 0.111811,
            "std": 0.064598,
            "min": 0.015816,
            "max": 0.244007,
            "sse": 0.173071,
        },
    )
    assert se2.alignment is not None and not se2.alignment.reflection_detected
    traj_est, traj_ref = _evo_pair(est, ref)
    r_a, _, _ = traj_est.align(traj_ref)  # evo's SE(3) Umeyama on the same vector
    assert not is_plane_flip(r_a)
    evo_se3 = _evo_stats(evo_metrics.APE(evo_metrics.PoseRelation.translation_part), traj_ref, traj_est)
    for key, value in evo_se3.items():
        assert se2.statistics[key] == pytest.approx(value, abs=1e-12), key
    _check(ape(est, ref, kind="angle_deg").statistics, {"rmse": 10.677078, "mean": 9, "max": 18, "sse": 1140})
    _check(ape(est, ref, kind="rot_part").statistics, {"rmse": 0.262820, "max": 0.442463})
    _check(ape(est, ref, kind="full").statistics, {"rmse": 0.595041, "max": 1.002883})


def test_spec_vector_rpe() -> None:
    est, ref = _spec_vector()
    _check(
        rpe(est, ref, delta="1f").statistics,
        {
            "rmse": 0.159028,
            "mean": 0.131856,
            "median": 0.1,
            "std": 0.088903,
            "min": 0.0367,
            "max": 0.308077,
            "sse": 0.227608,
        },
        tol=1e-4,  # the spec gives min to 4 decimals
    )
    angle = rpe(est, ref, delta="1f", kind="angle_deg")
    np.testing.assert_allclose(angle.errors, 2.0, atol=1e-9)
    _check(angle.statistics, {"rmse": 2.0, "sse": 36.0})
    _check(
        rpe(est, ref, delta="3m").statistics,
        {"rmse": 0.397793, "mean": 0.352517, "median": 0.3, "max": 0.599882},
    )
    _check(
        rpe(est, ref, delta="3f", all_pairs=True).statistics,
        {"rmse": 0.336050, "mean": 0.297965, "median": 0.278007, "sse": 0.790509},
    )


def test_metres_pairs_start_at_index_zero() -> None:
    """evo ≥ 1.38: the anchor list starts with index 0 (older versions started where the sum reached Δ)."""
    pose = np.c_[np.arange(8.0), np.zeros(8), np.zeros(8)]
    pairs = pair_indices(pose, RpeDelta(3.0, "m"))
    np.testing.assert_array_equal(pairs, [[0, 3], [3, 6]])
    np.testing.assert_array_equal(pair_indices(pose, RpeDelta(3, "f")), [[0, 3], [3, 6]])
    np.testing.assert_array_equal(pair_indices(pose, RpeDelta(6, "f"), all_pairs=True), [[0, 6], [1, 7]])
    with pytest.raises(DataError, match="no pose pair"):
        pair_indices(pose, RpeDelta(100.0, "m"))


def _random_planar(rng: np.random.Generator, n: int, t0_us: int = 1_300_000_000_000_000) -> PoseSeries:
    heading = np.cumsum(rng.normal(0.0, 0.15, n))
    step = rng.uniform(0.5, 1.5, n)
    xy = np.cumsum(np.c_[step * np.cos(heading), step * np.sin(heading)], axis=0)
    utime = t0_us + np.cumsum(rng.integers(90_000, 110_000, n)).astype(np.int64)
    return PoseSeries(utime, np.c_[xy, np.angle(np.exp(1j * heading))], name="ref")


def _perturbed(rng: np.random.Generator, ref: PoseSeries) -> PoseSeries:
    """An estimate: drifting, noisy, at jittered times, some rows missing."""
    n = len(ref)
    keep = np.sort(rng.choice(n, int(0.8 * n), replace=False))
    drift = np.cumsum(rng.normal(0.0, 0.05, (n, 3)), axis=0)
    pose = ref.pose + drift + rng.normal(0.0, 0.2, (n, 3))
    c, s = np.cos(0.3), np.sin(0.3)
    pose[:, :2] = pose[:, :2] @ np.array([[c, -s], [s, c]]).T + [5.0, -3.0]
    pose[:, 2] = np.angle(np.exp(1j * (pose[:, 2] + 0.3)))
    utime = ref.utime + rng.integers(-4_000, 4_000, n)
    return PoseSeries(utime[keep], pose[keep], name="est")


def _to_evo(series: PoseSeries) -> PoseTrajectory3D:
    th = series.pose[:, 2]
    n = len(series)
    quat = np.c_[np.cos(th / 2), np.zeros(n), np.zeros(n), np.sin(th / 2)]
    xyz = np.c_[series.pose[:, :2], np.zeros(n)]
    return PoseTrajectory3D(positions_xyz=xyz, orientations_quat_wxyz=quat, timestamps=series.utime / 1e6)


def _evo_pair(est: PoseSeries, ref: PoseSeries) -> tuple[PoseTrajectory3D, PoseTrajectory3D]:
    traj_ref, traj_est = evo_sync.associate_trajectories(_to_evo(ref), _to_evo(est), max_diff=0.01)
    return traj_est, traj_ref


def _evo_stats(
    metric: evo_metrics.PE, traj_ref: PoseTrajectory3D, traj_est: PoseTrajectory3D
) -> dict[str, float]:
    metric.process_data((traj_ref, traj_est))
    return dict(metric.get_all_statistics())


RELATIONS = {
    "trans_part": evo_metrics.PoseRelation.translation_part,
    "angle_deg": evo_metrics.PoseRelation.rotation_angle_deg,
    "full": evo_metrics.PoseRelation.full_transformation,
}


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_ape_matches_evo_on_random_planar_trajectories(seed: int) -> None:
    rng = np.random.default_rng(seed)
    ref = _random_planar(rng, 300)
    est = _perturbed(rng, ref)
    for align in ("none", "se2"):
        for kind, relation in RELATIONS.items():
            traj_est, traj_ref = _evo_pair(est, ref)
            if align == "se2":
                r_a, _, _ = traj_est.align(traj_ref)
                assert not is_plane_flip(r_a)
            expected = _evo_stats(evo_metrics.APE(relation), traj_ref, traj_est)
            ours = ape(est, ref, kind=kind, align=align)  # type: ignore[arg-type]
            assert ours.statistics.n == traj_est.num_poses
            for key, value in expected.items():
                assert ours.statistics[key] == pytest.approx(value, rel=1e-9, abs=1e-9), (align, kind, key)


@pytest.mark.parametrize(
    ("delta", "unit", "all_pairs"),
    [(1, "f", False), (5, "f", True), (10.0, "m", False), (10.0, "m", True), (30.0, "d", False)],
)
def test_rpe_matches_evo_on_random_planar_trajectories(delta: float, unit: str, all_pairs: bool) -> None:
    rng = np.random.default_rng(3)
    ref = _random_planar(rng, 250)
    est = _perturbed(rng, ref)
    evo_unit = {"f": evo_metrics.Unit.frames, "m": evo_metrics.Unit.meters, "d": evo_metrics.Unit.degrees}[
        unit
    ]
    for kind, relation in RELATIONS.items():
        traj_est, traj_ref = _evo_pair(est, ref)
        metric = evo_metrics.RPE(relation, delta=delta, delta_unit=evo_unit, all_pairs=all_pairs)
        expected = _evo_stats(metric, traj_ref, traj_est)
        ours = rpe(est, ref, delta=RpeDelta(delta, unit), kind=kind, all_pairs=all_pairs)  # type: ignore[arg-type]
        assert ours.statistics.n == len(metric.error)
        for key, value in expected.items():
            assert ours.statistics[key] == pytest.approx(value, rel=1e-9, abs=1e-9), (kind, key)


def test_association_matches_evo() -> None:
    rng = np.random.default_rng(4)
    a = np.sort(rng.choice(10_000_000, 400, replace=False)).astype(np.int64)
    b = np.sort(rng.choice(10_000_000, 300, replace=False)).astype(np.int64)
    ours = matching_time_indices(b, a, 20_000)
    theirs = evo_sync.matching_time_indices(b / 1e6, a / 1e6, 0.02)
    np.testing.assert_array_equal(ours[0], theirs[0])
    np.testing.assert_array_equal(ours[1], theirs[1])
    # Ties go to the earlier stamp; beyond the tolerance nothing matches.
    i1, i2 = matching_time_indices(np.array([15, 100], np.int64), np.array([10, 20], np.int64), 5)
    np.testing.assert_array_equal(i1, [0])
    np.testing.assert_array_equal(i2, [0])
    ref = PoseSeries(np.array([0, 100], np.int64), np.zeros((2, 3)), name="ref")
    far = PoseSeries(np.array([50_000], np.int64), np.zeros((1, 3)), name="est")
    with pytest.raises(DataError, match="within 10000 µs"):
        associate(far, ref)


def _mirror(series: PoseSeries) -> PoseSeries:
    pose = series.pose * [1.0, -1.0, -1.0]
    return PoseSeries(series.utime, pose, name="mirrored")


def test_mirrored_estimate_is_not_fixed_by_a_proper_rotation_but_evo_flips_it() -> None:
    rng = np.random.default_rng(5)
    ref = _random_planar(rng, 200)
    est = _mirror(ref)
    ours = ape(est, ref, align="se2")
    assert ours.alignment is not None and ours.alignment.reflection_detected
    extent = float(np.ptp(ref.pose[:, :2], axis=0).max())
    assert ours.statistics.rmse > 0.1 * extent  # the handedness error stays visible
    # evo's 3-D Umeyama turns the plane over (a 180° rotation about an in-plane axis) and hides it.
    traj_est, traj_ref = _evo_pair(est, ref)
    r_a, _, _ = traj_est.align(traj_ref)
    assert is_plane_flip(r_a)
    hidden = _evo_stats(evo_metrics.APE(evo_metrics.PoseRelation.translation_part), traj_ref, traj_est)
    assert hidden["rmse"] < 1e-6
    # A correctly handed estimate: evo's rotation is diag(R₂, 1) with our R₂ and translation.
    good = _perturbed(rng, ref)
    traj_est, traj_ref = _evo_pair(good, ref)
    r_a, t_a, _ = traj_est.align(traj_ref)
    assert not is_plane_flip(r_a)
    p = traj_est.positions_xyz  # already aligned by evo; re-align the originals with ours
    assoc = associate(good, ref)
    aligned, info = align_se2(good.pose[assoc.est_index], ref.pose[assoc.ref_index])
    np.testing.assert_allclose(aligned[:, :2], p[:, :2], atol=1e-9)
    assert info.rotation_rad == pytest.approx(np.arctan2(r_a[1, 0], r_a[0, 0]), abs=1e-12)
    np.testing.assert_allclose(info.translation_m, t_a[:2], atol=1e-9)


def test_umeyama_recovers_a_known_transform_and_refuses_degenerate_input() -> None:
    rng = np.random.default_rng(6)
    x = rng.normal(size=(2, 50))
    angle = 1.1
    r = np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
    y = 2.5 * r @ x + np.array([[3.0], [-1.0]])
    res = umeyama(x, y, with_scale=True)
    np.testing.assert_allclose(res.rotation, r, atol=1e-12)
    assert res.scale == pytest.approx(2.5)
    np.testing.assert_allclose(res.translation, [3.0, -1.0], atol=1e-12)
    assert not res.reflection
    with pytest.raises(DataError, match="degenerate"):
        umeyama(np.zeros((2, 5)), np.zeros((2, 5)))


def test_evaluate_trajectory_is_json_serialisable_and_skips_impossible_deltas() -> None:
    est, ref = _spec_vector()
    result = evaluate_trajectory(est, ref, EvaluationConfig(align="se2", rpe_deltas=("1f", "3m", "100m")))
    text = json.dumps(result.as_dict())
    data = json.loads(text)
    assert data["ape_translation_m"]["rmse"] == pytest.approx(0.131557, abs=1e-6)
    assert data["rpe"]["1f"]["translation_m"]["rmse"] == pytest.approx(0.159028, abs=1e-6)
    assert data["rpe"]["3m"]["heading_deg"]["n"] == 3
    assert "100m" in data["rpe_skipped"]
    assert data["alignment"]["reflection_detected"] is False
    assert result.n_associated == 10


def test_delta_parsing() -> None:
    assert RpeDelta.parse("10m") == RpeDelta(10.0, "m")
    assert RpeDelta.parse("1") == RpeDelta(1.0, "f")
    assert RpeDelta.parse("90d").label == "90d"
    for bad in ("10x", "m", "-1m", "1.5f", "200d"):
        with pytest.raises(ConfigError):
            RpeDelta.parse(bad)
    with pytest.raises(ConfigError):
        ape(*_spec_vector(), align="sim3")  # type: ignore[arg-type]
