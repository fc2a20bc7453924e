"""The max-mixture measurement factor (Olson & Agarwal, RSS 2012): its Jacobians, its choice of mode
(log-det term, null component at the gate), the right mode winning from either side, a 40 s wrong-mode
run online and smoothed, and single-mode measurements left exactly as they were."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import gtsam
import numpy as np
import pytest
from gtsam.symbol_shorthand import X

from relocalize.backend import Backend, BackendConfig, InitialPrior, resolve_backend
from relocalize.backend.factors import MaxMixture, between_factor, max_mixture_factor
from relocalize.backend.kidnap import FrameModes
from relocalize.errors import DataError, InputFormatError
from relocalize.geometry import compose
from relocalize.io.csvfiles import ESTIMATES_HEADER, read_estimates, write_estimates
from relocalize.stats import chi2_quantile
from relocalize.types import Estimates
from tests.backend.chains import make_chain

MODE_POSES = np.array([[1.0, 2.0, 0.3], [6.0, -3.0, 1.2], [-4.0, 5.0, -2.5]])


def random_covariance(rng: np.random.Generator) -> np.ndarray:
    a = rng.normal(size=(3, 3))
    return a @ a.T * 0.2 + np.diag([0.3, 0.3, 0.01])


def residual_at(factor: gtsam.CustomFactor, pose: gtsam.Pose2) -> np.ndarray:
    values = gtsam.Values()
    values.insert(X(0), pose)
    return np.asarray(factor.whitenedError(values))


@pytest.mark.parametrize("position_only", [False, True])
def test_jacobian_is_the_finite_difference_of_the_whitened_residual(position_only: bool) -> None:
    """Every component active in turn (each mode, then the null far away): the linearized Jacobian
    equals central differences of the whitened residual under x ∘ Exp(ξ), and b = −residual."""
    rng = np.random.default_rng(4)
    poses = MODE_POSES.copy()
    if position_only:
        poses[:, 2] = np.nan
    cov = np.array([random_covariance(rng) for _ in poses])
    mixture = MaxMixture(
        poses, cov, np.array([0.5, 0.3, 0.2]), 0.5 * chi2_quantile(0.9999, 2 + 1 - position_only)
    )
    factor = max_mixture_factor(X(0), mixture, None)
    seen = []
    for start in [*MODE_POSES, np.array([60.0, 60.0, 0.0])]:
        x = gtsam.Pose2(*(start + np.array([0.2, -0.1, 0.05])))
        seen.append(mixture.active(x)[0])
        values = gtsam.Values()
        values.insert(X(0), x)
        a, b = factor.linearize(values).jacobian()
        numeric = np.zeros_like(a)
        for j in range(3):
            step = np.zeros(3)
            step[j] = 1e-6
            numeric[:, j] = (
                residual_at(factor, x.retract(step)) - residual_at(factor, x.retract(-step))
            ) / 2e-6
        np.testing.assert_allclose(a, numeric, atol=1e-7)
        np.testing.assert_allclose(-b, residual_at(factor, x), atol=1e-12)
        assert a.shape == (mixture.dim + 1, 3)
    assert seen == [0, 1, 2, -1]


def test_residual_norm_is_the_active_negative_log_likelihood_above_the_best_constant() -> None:
    """½‖residual‖² = −log wᵢ + ½ log det Σᵢ + ½ dᵢ² − minⱼ cⱼ for the active mode."""
    cov = np.array([np.diag([1.0, 1.0, 0.01]), np.diag([4.0, 4.0, 0.04])])
    weight = np.array([0.7, 0.3])
    mixture = MaxMixture(MODE_POSES[:2], cov, weight, None)
    x = gtsam.Pose2(6.5, -3.0, 1.2)  # near mode 1
    assert mixture.active(x)[0] == 1
    c = -np.log(weight) + 0.5 * np.log(np.linalg.det(cov))
    d2 = 0.5**2 / 4.0
    r = residual_at(max_mixture_factor(X(0), mixture, None), x)
    assert 0.5 * r @ r == pytest.approx(c[1] + 0.5 * d2 - c.min(), rel=1e-9)


@pytest.mark.parametrize("dim", [3, 2])
def test_null_component_wins_exactly_beyond_the_gate(dim: int) -> None:
    """With the null's constant at ½ χ²_d(p) above the best mode's, the best mode is active up to the χ²
    quantile of its squared Mahalanobis distance and the null (residual zero, Jacobian zero) beyond."""
    gate = chi2_quantile(0.9999, dim)
    pose = np.array([[0.0, 0.0, 0.0 if dim == 3 else np.nan]])
    mixture = MaxMixture(pose, np.array([np.diag([4.0, 4.0, 0.01])]), np.array([0.8]), 0.5 * gate)
    factor = max_mixture_factor(X(0), mixture, None)
    for scale, expected in ((0.999, 0), (1.001, -1)):
        x = gtsam.Pose2(2.0 * math.sqrt(gate * scale), 0.0, 0.0)
        assert mixture.active(x)[0] == expected
    values = gtsam.Values()
    values.insert(X(0), gtsam.Pose2(100.0, 0.0, 0.0))
    a, b = factor.linearize(values).jacobian()
    assert not a.any() and not b[:dim].any() and b[dim] ** 2 == pytest.approx(gate)


def test_a_wide_mode_does_not_beat_a_tight_one_of_equal_weight() -> None:
    """At the same residual (1 m) a 10× wider mode of equal weight has the smaller Mahalanobis distance
    but the larger log det: the tight one is chosen (without ½ log det Σ the wide one would be)."""
    poses = np.array([[0.0, 0.0, np.nan], [0.0, 0.0, np.nan]])
    tight, wide = np.diag([1.0, 1.0, np.nan]), np.diag([100.0, 100.0, np.nan])
    mixture = MaxMixture(poses, np.array([wide, tight]), np.array([0.5, 0.5]), None)
    assert mixture.active(gtsam.Pose2(1.0, 0.0, 0.0))[0] == 1
    # Far out the wide mode explains the residual better, log det included.
    assert mixture.active(gtsam.Pose2(10.0, 0.0, 0.0))[0] == 0


@pytest.mark.parametrize("start", ["right", "wrong"])
def test_right_mode_wins_from_either_side(start: str) -> None:
    """Two poses 5 m apart by odometry; the second's measurement has a right mode (5, 0) and an equally
    weighted wrong one (8, 0). Started near either, Levenberg–Marquardt ends at the right one."""
    graph = gtsam.NonlinearFactorGraph()
    graph.add(
        gtsam.PriorFactorPose2(X(0), gtsam.Pose2(), gtsam.noiseModel.Diagonal.Sigmas([0.01, 0.01, 0.001]))
    )
    graph.add(between_factor(X(0), X(1), np.array([5.0, 0.0, 0.0]), np.diag([0.25, 0.25, 0.0025])))
    modes = np.array([[8.0, 0.0, 0.0], [5.0, 0.0, 0.0]])
    cov = np.array([np.diag([1.0, 1.0, 0.01])] * 2)
    mixture = MaxMixture(modes, cov, np.array([0.5, 0.5]), 0.5 * chi2_quantile(0.9999, 3))
    graph.add(max_mixture_factor(X(1), mixture, None))
    initial = gtsam.Values()
    initial.insert(X(0), gtsam.Pose2())
    initial.insert(X(1), gtsam.Pose2(5.1 if start == "right" else 7.9, 0.0, 0.0))
    result = gtsam.LevenbergMarquardtOptimizer(graph, initial).optimize()
    x1 = result.atPose2(X(1))
    assert mixture.active(x1)[0] == 1
    assert x1.x() == pytest.approx(5.0, abs=1e-6)


def wrong_mode_run(robust: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """A 40 s look-alike run (5 Hz, 200 frames; lag 50 frames) at the start of an 80 s drive: mode 0 a
    place 60 m off moving with the robot (w = 0.7, σ 2 m), mode 1 the true place (w = 0.3); then 40 s of
    single-mode measurements of the true place. The prior is at the look-alike place. Returns the
    truth, the online and smoothed poses, and the modes the online estimate used."""
    chain = make_chain(400, 7, odometry_sigmas=(0.05, 0.02, 0.005))
    rng = np.random.default_rng(8)
    offset = np.array([60.0, 0.0, 0.0])
    cov = np.diag([4.0, 4.0, 0.05**2])
    strategy = "gate" if robust else "none"
    backend = Backend(
        resolve_backend(strategy, BackendConfig(lag_frames=50)),
        InitialPrior(compose(offset, chain.truth[0]), np.diag([100.0**2, 100.0**2, 0.01])),
    )
    for k in range(len(chain.truth)):
        truth_meas = chain.truth[k] + rng.normal(0.0, [2.0, 2.0, 0.05])
        modes = None
        if k < 200:
            wrong = compose(offset, chain.truth[k]) + rng.normal(0.0, [2.0, 2.0, 0.05])
            modes = FrameModes(np.array([wrong, truth_meas]), np.array([cov, cov]), np.array([0.7, 0.3]))
        backend.add_frame(
            int(chain.utime[k]),
            chain.delta[k] if k else None,
            chain.delta_covariance[k] if k else None,
            truth_meas if modes is None else modes.pose[0],
            cov,
            modes,
        )
    result = backend.result(backend.smooth())
    assert result.mode is not None
    return chain.truth, result.online_pose, result.smoothed_pose, result.mode


def test_wrong_mode_run_online_follows_it_and_comes_back() -> None:
    """Online (Gaussian factors after the run, no gate) the estimate follows the look-alike mode for the
    run's 40 s — its choice is marginalized after 50 frames — and comes back once single-mode
    measurements of the true place arrive."""
    truth, online, _, mode = wrong_mode_run(robust=False)
    online_err = np.linalg.norm(online[:, :2] - truth[:, :2], axis=1)
    assert np.median(online_err[:150]) > 50.0 and np.all(mode[:150] == 0)
    assert np.median(online_err[-50:]) < 3.0


@pytest.mark.xfail(
    strict=True,
    reason="known limit: Levenberg–Marquardt started from the causal online estimates stays in the "
    "look-alike basin for a run the online estimate followed throughout (smoothed error 46–59 m there)",
)
def test_wrong_mode_run_smoothing_re_chooses_the_run() -> None:
    """The whole-session smoothing would re-choose every run frame's mode and end on the true place."""
    truth, _, smoothed, _ = wrong_mode_run(robust=False)
    assert np.max(np.linalg.norm(smoothed[:, :2] - truth[:, :2], axis=1)) < 3.0


def test_with_the_gate_the_null_component_keeps_the_track_where_it_is() -> None:
    """With gating on, the run's estimate sits on the look-alike place and after it the true place's
    single-mode measurements are 60 m off: each is rejected (status and mode −1), not dragged in."""
    truth, online, _, mode = wrong_mode_run(robust=True)
    online_err = np.linalg.norm(online[:, :2] - truth[:, :2], axis=1)
    assert np.all(mode[:200] >= 0) and np.all(mode[250:] == -1)
    assert np.all(online_err[250:] > 50.0)


def test_modes_must_match_the_measurement_kind() -> None:
    """A position-only mode on a full-pose measurement is refused with the frame, utime and mode."""
    backend = Backend(resolve_backend("robust", BackendConfig()), InitialPrior(np.zeros(3), np.eye(3)))
    modes = FrameModes(np.array([[0.0, 0.0, np.nan]]), np.array([np.eye(3)]), np.array([1.0]))
    with pytest.raises(DataError, match=r"mode 0 of the measurement at frame 0, utime 5 is not a full pose"):
        backend.add_frame(5, None, None, np.zeros(3), np.eye(3), modes)


def test_single_mode_measurements_give_the_factor_they_always_had(tmp_path: Path) -> None:
    """A session whose measurements carry no modes: every frame's mode is 0 or −1, and the online and
    smoothed estimates equal those of the same frames fed without the modes argument at all."""
    chain = make_chain(120, 2)
    runs = []
    for with_argument in (False, True):
        backend = Backend(resolve_backend("robust", BackendConfig()), None)
        for k in range(len(chain.truth)):
            args = (
                int(chain.utime[k]),
                chain.delta[k] if k else None,
                chain.delta_covariance[k] if k else None,
                chain.measurement[k],
                chain.measurement_covariance[k],
            )
            backend.add_frame(*args, None) if with_argument else backend.add_frame(*args)
        runs.append(backend.result(backend.smooth()))
    a, b = runs
    np.testing.assert_array_equal(a.online_pose, b.online_pose)
    np.testing.assert_array_equal(a.smoothed_pose, b.smoothed_pose)
    assert a.mode is not None and set(a.mode.tolist()) <= {0, -1}
    used = np.isin(np.array(a.status), ["used", "down-weighted"])
    assert np.all((a.mode == 0) == used)


def test_estimates_mode_column_round_trips_and_old_files_still_read(tmp_path: Path) -> None:
    est = Estimates(
        np.array([1, 2, 3]),
        np.array([[0.0, 1.0, 0.1], [np.nan] * 3, [1.0, 2.0, 0.2]]),
        np.array([np.eye(3), np.full((3, 3), np.nan), np.eye(3)]),
        ("used", "missing", "rejected"),
        mode=np.array([2, -1, -1]),
    )
    write_estimates(tmp_path / "e.csv", est)
    assert (tmp_path / "e.csv").read_text().splitlines()[0].endswith(",status,mode")
    back = read_estimates(tmp_path / "e.csv")
    assert back.mode is not None and back.mode.tolist() == [2, -1, -1]
    old = dataclasses.replace(est, mode=None)
    write_estimates(tmp_path / "old.csv", old)
    assert (tmp_path / "old.csv").read_text().splitlines()[0] == ",".join(ESTIMATES_HEADER)
    assert read_estimates(tmp_path / "old.csv").mode is None
    text = (tmp_path / "e.csv").read_text().replace(",2\n", ",x\n")
    (tmp_path / "bad.csv").write_text(text)
    with pytest.raises(InputFormatError, match=r"line 2.*column mode: expected an integer ≥ -1, found 'x'"):
        read_estimates(tmp_path / "bad.csv")
