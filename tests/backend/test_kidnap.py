"""The kidnap detector alone: consistent offsets are kidnaps, unrelated outliers are not, dof by dimension."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import chi2

from relocalize.backend.kidnap import KidnapConfig, KidnapDetector
from relocalize.errors import ConfigError
from relocalize.geometry import between, compose

STEP = np.array([1.0, 0.0, 0.05])  # 1 m forward, a gentle left turn, per frame
ODO_COV = np.diag([0.02**2, 0.01**2, 0.002**2])
MEAS_COV = np.diag([1.0, 1.0, 0.05**2])
BIG_NIS = 1e4  # far beyond any quantile: every measurement disagrees with the prediction


def truth_chain(n: int) -> np.ndarray:
    poses = np.zeros((n, 3))
    for k in range(1, n):
        poses[k] = compose(poses[k - 1], STEP)
    return poses


def feed(detector: KidnapDetector, measurements: np.ndarray, nis: float = BIG_NIS, dim: int = 3) -> list[int]:
    """Feed every frame (exact odometry); the frames at which a kidnap is declared."""
    out = []
    for k, m in enumerate(measurements):
        d = None if k == 0 else STEP
        c = None if k == 0 else ODO_COV
        cov = MEAS_COV.copy()
        if not np.isfinite(m[2]):
            cov[2, :] = cov[:, 2] = np.nan
        found = detector.observe(k, d, c, m, cov, nis, dim)
        if found is not None:
            out.append(found.frame)
    return out


def test_consistent_offset_is_a_kidnap() -> None:
    rng = np.random.default_rng(1)
    truth = truth_chain(12)
    carried = compose(np.array([60.0, -40.0, 1.2]), truth)  # the same motion, somewhere else
    meas = carried + rng.normal(0.0, [0.5, 0.5, 0.02], carried.shape)
    detector = KidnapDetector(KidnapConfig(window=5))
    found = []
    for k in range(len(meas)):
        d = detector.observe(
            k, None if k == 0 else STEP, None if k == 0 else ODO_COV, meas[k], MEAS_COV, BIG_NIS, 3
        )
        if d is not None:
            found.append(d)
    # Declared at the 5th; the same hypothesis again (frames 5-9, still rejected) explains measurements
    # the track rejected before, the look-alike signature: refused, not declared twice.
    assert [d.frame for d in found] == [4]
    assert detector.look_alike_refusals == 1
    first = found[0]
    assert first.run_frames == (0, 1, 2, 3, 4)
    assert first.dof == 5 * 3 - 3
    err = between(carried[4], first.pose)
    assert np.hypot(err[0], err[1]) < 1.5 and abs(err[2]) < 0.05
    # The stated covariance covers the error (NEES well inside a generous χ²₃ bound).
    e = first.pose - carried[4]
    assert e @ np.linalg.solve(first.covariance, e) < chi2.ppf(0.999, 3)


def test_burst_of_unrelated_outliers_is_not_a_kidnap() -> None:
    rng = np.random.default_rng(2)
    truth = truth_chain(40)
    r = 35.0 * np.sqrt(rng.random(40))
    a = rng.uniform(-np.pi, np.pi, 40)
    meas = truth + np.column_stack([r * np.cos(a), r * np.sin(a), rng.uniform(-1.5, 1.5, 40)])
    assert feed(KidnapDetector(KidnapConfig(window=5)), meas) == []


def test_agreeing_measurement_ends_the_run() -> None:
    truth = truth_chain(12)
    carried = compose(np.array([60.0, -40.0, 1.2]), truth)
    detector = KidnapDetector(KidnapConfig(window=5))
    declared = []
    for k in range(12):
        # Every fourth measurement agrees with the prediction: no run ever reaches 5.
        nis = 1.0 if k % 4 == 3 else BIG_NIS
        d = detector.observe(
            k, None if k == 0 else STEP, None if k == 0 else ODO_COV, carried[k], MEAS_COV, nis, 3
        )
        declared.append(d)
    assert all(d is None for d in declared)


def test_position_only_uses_two_degrees_of_freedom() -> None:
    # A NIS between the χ²₂ and χ²₃ quantiles disagrees as a 2-D measurement, not as a 3-D one.
    p = KidnapConfig().disagree_probability
    nis = 0.5 * (chi2.ppf(p, 2) + chi2.ppf(p, 3))
    truth = truth_chain(12)
    carried = compose(np.array([60.0, -40.0, 1.2]), truth)
    full = feed(KidnapDetector(KidnapConfig(window=5)), carried, nis=nis, dim=3)
    assert full == []
    position_only = carried.copy()
    position_only[:, 2] = np.nan
    detector = KidnapDetector(KidnapConfig(window=5, min_travel_m=5.0))
    found = []
    for k in range(12):
        cov = MEAS_COV.copy()
        cov[2, :] = cov[:, 2] = np.nan
        d = detector.observe(
            k, None if k == 0 else STEP, None if k == 0 else ODO_COV, position_only[k], cov, nis, 2
        )
        if d is not None:
            found.append(d)
    # The heading of a position-only run needs motion: declared at the first frame 5 m (straight line)
    # from the run's start; the fit's dof is 2 per measurement − 3.
    travelled = np.linalg.norm(truth[:, :2] - truth[0, :2], axis=1)
    assert found and found[0].frame == int(np.flatnonzero(travelled >= 5.0)[0])
    assert found[0].dof == 2 * len(found[0].run_frames) - 3
    assert abs(float(np.angle(np.exp(1j * (found[0].pose[2] - carried[5, 2]))))) < 0.05


def test_config_is_checked() -> None:
    with pytest.raises(ConfigError, match="window"):
        KidnapDetector(KidnapConfig(window=1))
    with pytest.raises(ConfigError, match="consistency_probability"):
        KidnapDetector(KidnapConfig(consistency_probability=1.0))


def test_look_alike_burst_is_declared_then_retracted_and_the_track_restored() -> None:
    """A 7-frame burst of measurements of a rigidly shifted twin place (a look-alike) is declared after 5
    frames, then retracted when the true place's measurements return: no kidnap remains, the abandoned
    track is restored with its odometry link, and the whole-session smoothing follows the truth."""
    from relocalize.backend.smoother import Backend, InitialPrior
    from relocalize.backend.strategies import BackendConfig, resolve_backend

    rng = np.random.default_rng(5)
    n = 60
    truth = truth_chain(n)
    meas = truth + rng.normal(0.0, [0.5, 0.5, 0.02], truth.shape)
    burst = range(20, 27)
    for k in burst:
        meas[k] = compose(np.array([80.0, 0.0, 0.0]), truth[k]) + rng.normal(0.0, [0.5, 0.5, 0.02])
    backend = Backend(
        resolve_backend("detect", BackendConfig()), InitialPrior(truth[0], np.diag([1.0, 1.0, 0.01]))
    )
    for k in range(n):
        backend.add_frame(
            1_000_000 * (k + 1), None if k == 0 else STEP, None if k == 0 else ODO_COV, meas[k], MEAS_COV
        )
    result = backend.result(backend.smooth())
    assert result.counts["kidnaps_retracted"] == 1
    assert result.counts["kidnaps_declared"] == 0
    assert "kidnap" not in result.status
    assert result.status[24] == "rejected"  # the retracted declaration's frame
    # During the burst the online estimate followed the twin (it was causal); after, the true track.
    assert np.linalg.norm(result.online_pose[25, :2] - truth[25, :2]) > 40.0
    assert np.max(np.linalg.norm(result.online_pose[30:, :2] - truth[30:, :2], axis=1)) < 2.0
    assert np.max(np.linalg.norm(result.smoothed_pose[:, :2] - truth[:, :2], axis=1)) < 2.0


def test_a_restore_that_gtsam_cannot_solve_reverts_by_a_new_declaration(
    monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    """When the restored track's system is ill-posed (GTSAM raises), the replay goes on: the back end
    returns to the abandoned track by a second declaration instead of a retraction, and says so."""
    from relocalize.backend.recovery import AbandonedTrack
    from relocalize.backend.smoother import Backend, InitialPrior
    from relocalize.backend.strategies import BackendConfig, resolve_backend

    def fail(*_args: object, **_kwargs: object) -> None:
        raise RuntimeError("Indeterminate linear system detected while working near variable x1")

    monkeypatch.setattr(AbandonedTrack, "restore", fail)
    rng = np.random.default_rng(5)
    n = 60
    truth = truth_chain(n)
    meas = truth + rng.normal(0.0, [0.5, 0.5, 0.02], truth.shape)
    for k in range(20, 27):
        meas[k] = compose(np.array([80.0, 0.0, 0.0]), truth[k]) + rng.normal(0.0, [0.5, 0.5, 0.02])
    backend = Backend(
        resolve_backend("detect", BackendConfig()), InitialPrior(truth[0], np.diag([1.0, 1.0, 0.01]))
    )
    with caplog.at_level("WARNING", logger="relocalize.backend.smoother"):
        for k in range(n):
            backend.add_frame(
                1_000_000 * (k + 1), None if k == 0 else STEP, None if k == 0 else ODO_COV, meas[k], MEAS_COV
            )
    result = backend.result(backend.smooth())
    assert result.counts["kidnaps_retracted"] == 0
    assert result.counts["kidnaps_declared"] == 2  # the burst, then the way back
    assert any("reverting to it by a new declaration" in r.message for r in caplog.records)
    assert np.max(np.linalg.norm(result.online_pose[40:, :2] - truth[40:, :2], axis=1)) < 3.0


def test_probation_is_checked() -> None:
    with pytest.raises(ConfigError, match="probation"):
        KidnapDetector(KidnapConfig(probation=0))


def test_ambiguous_window_is_checked() -> None:
    with pytest.raises(ConfigError, match="ambiguous_window"):
        KidnapDetector(KidnapConfig(ambiguous_window=3))
