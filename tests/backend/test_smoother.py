"""The back end against independent references: batch LM, NEES against truth, gating, failure handling."""

from __future__ import annotations

import dataclasses

import gtsam
import numpy as np
import pytest
from gtsam.symbol_shorthand import X

import relocalize.backend.measurement as measurement_module
import relocalize.backend.smoother as smoother_module
from relocalize.backend import Backend, BackendConfig, InitialPrior, resolve_backend
from relocalize.backend.online import OnlineSmoother
from relocalize.errors import DataError
from relocalize.geometry import wrap_angle
from tests.backend.chains import Chain, make_chain, nees, pose_errors

PLAIN = resolve_backend("none", BackendConfig())


def run(chain: Chain, config: BackendConfig, prior: InitialPrior | None, n: int | None = None) -> Backend:
    backend = Backend(config, prior)
    for k in range(n if n is not None else len(chain.utime)):
        backend.add_frame(
            int(chain.utime[k]),
            chain.delta[k] if k else None,
            chain.delta_covariance[k] if k else None,
            chain.measurement[k],
            chain.measurement_covariance[k],
        )
    return backend


def truth_prior(chain: Chain, sigmas: tuple[float, float, float] = (0.5, 0.5, 0.05)) -> InitialPrior:
    return InitialPrior(chain.truth[0].copy(), np.diag(np.square(sigmas)))


def body_covariance(cov_world: np.ndarray, theta: float) -> np.ndarray:
    """Written out independently of relocalize.geometry: A Σ Aᵀ, A = diag(Rᵀ, 1)."""
    c, s = np.cos(theta), np.sin(theta)
    a = np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])
    return a @ cov_world @ a.T


def independent_lm(chain: Chain, prior: InitialPrior) -> np.ndarray:
    """The same problem built directly with gtsam and solved by batch Levenberg–Marquardt."""
    g = gtsam.NonlinearFactorGraph()
    v = gtsam.Values()
    p = prior.pose
    g.add(
        gtsam.PriorFactorPose2(
            X(0),
            gtsam.Pose2(*p),
            gtsam.noiseModel.Gaussian.Covariance(body_covariance(prior.covariance, p[2])),
        )
    )
    pose = gtsam.Pose2(*p)
    for k in range(len(chain.utime)):
        if k:
            d = gtsam.Pose2(*chain.delta[k])
            g.add(
                gtsam.BetweenFactorPose2(
                    X(k - 1), X(k), d, gtsam.noiseModel.Gaussian.Covariance(chain.delta_covariance[k])
                )
            )
            pose = pose.compose(d)
        m = chain.measurement[k]
        if np.isfinite(m[2]):
            noise = gtsam.noiseModel.Gaussian.Covariance(
                body_covariance(chain.measurement_covariance[k], m[2])
            )
            g.add(gtsam.PriorFactorPose2(X(k), gtsam.Pose2(*m), noise))
        else:
            noise = gtsam.noiseModel.Gaussian.Covariance(chain.measurement_covariance[k, :2, :2])
            g.add(gtsam.PoseTranslationPrior2D(X(k), m[:2].copy(), noise))
        v.insert(X(k), pose)
    params = gtsam.LevenbergMarquardtParams()
    params.setRelativeErrorTol(1e-14)
    params.setAbsoluteErrorTol(1e-14)
    params.setMaxIterations(200)
    out = gtsam.LevenbergMarquardtOptimizer(g, v, params).optimize()
    return np.array(
        [
            [out.atPose2(X(k)).x(), out.atPose2(X(k)).y(), out.atPose2(X(k)).theta()]
            for k in range(len(chain.utime))
        ]
    )


@pytest.mark.parametrize("position_only", [False, True])
def test_smoothed_equals_independent_batch_lm(position_only: bool) -> None:
    # Solver settings: no kernel, no gating; both LM runs to a relative error decrease of 1e-14 / 1e-10.
    chain = make_chain(150, seed=1, position_only=position_only)
    prior = truth_prior(chain)
    config = dataclasses.replace(PLAIN, final_relative_error_tol=1e-14)
    backend = run(chain, config, prior)
    smoothed = backend.smooth()
    reference = independent_lm(chain, prior)
    diff = smoothed - reference
    diff[:, 2] = wrap_angle(diff[:, 2])
    assert np.max(np.abs(diff)) < 1e-6


def _online_anees(chain_seeds: range, config: BackendConfig, position_only: bool = False) -> float:
    values = []
    for seed in chain_seeds:
        chain = make_chain(120, seed=seed, position_only=position_only)
        res = run(chain, config, truth_prior(chain)).result()
        dims = 2 if position_only else 3
        values.append(nees(chain.truth, res.online_pose, res.online_covariance, dims)[10:])
    return float(np.mean(np.concatenate(values)))


# 40 runs × 110 frames of a 3-dof NEES; frames are correlated, so the bounds are the 99 % χ² interval of the
# mean of 40 independent runs' NEES (dof 3·40) widened to cover the within-run correlation: [2.4, 3.6].
NEES_BOUNDS_3 = (2.4, 3.6)
NEES_BOUNDS_2 = (1.6, 2.4)


def test_online_nees_within_chi2_bounds_with_anisotropic_correlated_covariances() -> None:
    anees = _online_anees(range(40), PLAIN)
    assert NEES_BOUNDS_3[0] < anees < NEES_BOUNDS_3[1], anees


def test_unrotated_measurement_covariance_fails_the_nees_check(monkeypatch: pytest.MonkeyPatch) -> None:
    """The power of the NEES test: world-axes covariances used as body-axes noise are caught."""

    def unrotated(key: int, pose: np.ndarray, covariance_world: np.ndarray, kernel: object) -> object:
        noise = gtsam.noiseModel.Gaussian.Covariance(np.ascontiguousarray(covariance_world))
        return gtsam.PriorFactorPose2(key, gtsam.Pose2(*pose), noise)

    monkeypatch.setattr(smoother_module, "pose_prior_factor", unrotated)
    monkeypatch.setattr(measurement_module, "pose_prior_factor", unrotated)
    anees = _online_anees(range(10), PLAIN)
    assert not NEES_BOUNDS_3[0] < anees < NEES_BOUNDS_3[1], anees


def test_position_only_uses_translation_prior_and_is_consistent() -> None:
    chain = make_chain(60, seed=3, position_only=True)
    backend = run(chain, PLAIN, truth_prior(chain))
    graph, _ = backend.graph()
    kinds = {type(graph.at(i)).__name__ for i in range(graph.size())}
    assert "PoseTranslationPrior2D" in kinds
    n_translation = sum(type(graph.at(i)).__name__ == "PoseTranslationPrior2D" for i in range(graph.size()))
    assert n_translation == 60
    anees = _online_anees(range(40), PLAIN, position_only=True)
    assert NEES_BOUNDS_2[0] < anees < NEES_BOUNDS_2[1], anees


def test_uninformative_heading_prior_settles_from_motion() -> None:
    chain = make_chain(80, seed=4, position_only=True)
    cov = np.diag([16.0, 16.0, np.pi**2])
    start = chain.measurement[0].copy()
    start[2] = wrap_angle(chain.truth[0, 2] + 2.5)  # heading guess 2.5 rad off
    prior = InitialPrior(start, cov, heading_known=False, consumes_first_measurement=True)
    backend = run(chain, PLAIN, prior)
    res = backend.result(backend.smooth())
    err = pose_errors(chain.truth, res.online_pose)
    assert np.all(np.abs(err[40:, 2]) < 0.15)
    assert np.mean(np.linalg.norm(pose_errors(chain.truth, res.smoothed_pose)[:, :2], axis=1)) < 1.5


def test_gating_rejects_a_gross_outlier_and_counts_it() -> None:
    chain = make_chain(60, seed=5)
    meas = chain.measurement.copy()
    cov = chain.measurement_covariance.copy()
    meas[30, :2] += np.array([24.0, -18.0])  # 30 m off, with a confident (0.1 m) covariance
    cov[30] = np.diag([0.01, 0.01, 0.05**2])
    bad = dataclasses.replace(chain, measurement=meas, measurement_covariance=cov)
    for strategy in ("gate", "robust"):
        backend = run(bad, resolve_backend(strategy, BackendConfig()), truth_prior(chain))
        res = backend.result(backend.smooth())
        assert res.status[30] == "rejected"
        assert res.counts["rejected"] == 1
        assert res.nis[30] > 100
        assert np.linalg.norm(res.online_pose[30, :2] - chain.truth[30, :2]) < 1.0
    plain = run(bad, PLAIN, truth_prior(chain)).result()
    assert plain.counts["rejected"] == 0
    assert np.linalg.norm(plain.online_pose[30, :2] - chain.truth[30, :2]) > 5.0


def test_kernel_down_weights_an_outlier_it_keeps() -> None:
    chain = make_chain(60, seed=6)
    meas = chain.measurement.copy()
    meas[30, :2] += np.array([40.0, 30.0])
    backend = run(
        dataclasses.replace(chain, measurement=meas), resolve_backend("kernel", BackendConfig()), None
    )
    res = backend.result()
    assert res.status[30] == "down-weighted"
    assert res.counts["down_weighted"] >= 1


def test_cauchy_kernel_with_wrong_tight_prior_does_not_crash() -> None:
    chain = make_chain(200, seed=7)
    wrong = InitialPrior(chain.truth[0] + np.array([500.0, -300.0, 2.5]), np.diag([1e-6, 1e-6, 1e-8]))
    config = resolve_backend("none", BackendConfig(kernel="cauchy", kernel_threshold=0.01))
    backend = run(chain, config, wrong)
    res = backend.result(backend.smooth())
    assert np.all(np.isfinite(res.online_pose))
    assert np.all(np.isfinite(res.smoothed_pose))


def test_failed_update_is_recovered_by_reanchoring(monkeypatch: pytest.MonkeyPatch) -> None:
    chain = make_chain(40, seed=8)
    original = OnlineSmoother.update
    calls = {"n": 0}

    def flaky(self: object, graph: object, values: object, frames: list[int]) -> None:
        calls["n"] += 1
        if calls["n"] == 20:
            raise RuntimeError("Indeterminant linear system detected while working near variable x19")
        original(self, graph, values, frames)  # type: ignore[arg-type]

    monkeypatch.setattr(OnlineSmoother, "update", flaky)
    backend = run(chain, PLAIN, truth_prior(chain))
    res = backend.result(backend.smooth())
    assert res.counts["recoveries"] == 1
    assert np.mean(np.linalg.norm(pose_errors(chain.truth, res.online_pose)[:, :2], axis=1)) < 2.0


def test_nan_and_non_psd_inputs_are_rejected_with_the_frame() -> None:
    chain = make_chain(5, seed=9)
    backend = Backend(PLAIN, truth_prior(chain))
    backend.add_frame(int(chain.utime[0]), None, None, chain.measurement[0], chain.measurement_covariance[0])
    with pytest.raises(DataError, match="frame 1"):
        backend.add_frame(int(chain.utime[1]), np.array([np.nan, 0, 0]), np.eye(3), None, None)
    with pytest.raises(DataError, match="positive semi-definite"):
        backend.add_frame(int(chain.utime[1]), chain.delta[1], -np.eye(3), None, None)
    with pytest.raises(DataError, match="not finite"):
        cov = chain.measurement_covariance[1].copy()
        cov[0, 0] = np.nan
        backend.add_frame(int(chain.utime[1]), chain.delta[1], np.eye(3) * 1e-3, chain.measurement[1], cov)


def test_global_initialization_without_prior() -> None:
    chain = make_chain(60, seed=10, position_only=True)
    meas = chain.measurement.copy()
    meas[0, :2] += 200.0  # the first measurement is inconsistent
    backend = run(
        dataclasses.replace(chain, measurement=meas), resolve_backend("robust", BackendConfig()), None
    )
    res = backend.result(backend.smooth())
    first = res.counts["initialized_at_frame"]
    assert first is not None and 3 <= first < 20
    assert np.all(np.isnan(res.online_pose[:first]))
    assert res.status[0] == "rejected"
    assert np.all(np.isfinite(res.smoothed_pose))
    err = np.linalg.norm(pose_errors(chain.truth, res.online_pose)[first + 10 :, :2], axis=1)
    assert np.mean(err) < 2.0


def test_isam2_and_fixed_lag_agree_on_a_short_chain() -> None:
    chain = make_chain(40, seed=11)
    a = run(chain, PLAIN, truth_prior(chain)).result()
    b = run(chain, dataclasses.replace(PLAIN, smoother="isam2"), truth_prior(chain)).result()
    assert np.max(np.abs(a.online_pose - b.online_pose)) < 1e-6
    assert np.max(np.abs(a.online_covariance - b.online_covariance)) < 1e-6
