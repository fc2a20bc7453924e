"""Max-mixture measurements as switched compiled factors (relocalize.backend.mixtures): the vectorized
choice against the scalar max-mixture, the null component's zero-information factor, a wrong choice
swapped online and re-chosen in the final smoothing, and the switched back end against the Python
max-mixture factor on a look-alike run."""

from __future__ import annotations

import gtsam
import numpy as np
import pytest
from gtsam.symbol_shorthand import X

from relocalize.backend import Backend, BackendConfig, InitialPrior, resolve_backend
from relocalize.backend.factors import MaxMixture, between_factor
from relocalize.backend.kidnap import FrameModes
from relocalize.backend.mixtures import MixtureTerm, TermGraph, TermStack, choose
from relocalize.backend.online import OnlineSmoother
from relocalize.backend.session import SessionGraph
from relocalize.geometry import compose
from relocalize.stats import chi2_quantile
from tests.backend.chains import make_chain

NULL3 = 0.5 * chi2_quantile(0.9999, 3)


def random_term(rng: np.random.Generator, frame: int, k: int, full: bool, null: bool) -> MixtureTerm:
    pose = np.column_stack([rng.uniform(-20, 20, (k, 2)), rng.uniform(-np.pi, np.pi, k)])
    if not full:
        pose[:, 2] = np.nan
    cov = np.empty((k, 3, 3))
    for i in range(k):
        a = rng.normal(size=(3, 3))
        cov[i] = a @ a.T * 2.0 + np.diag([1.0, 1.0, 0.02])
    weight = rng.dirichlet(np.ones(k)) * 0.9 + 0.05
    half_chi2 = (NULL3 if full else 0.5 * chi2_quantile(0.9999, 2)) if null else None
    return MixtureTerm(frame, MaxMixture(pose, cov, weight, half_chi2), None, pose, cov)


def test_vectorized_choice_is_the_scalar_max_mixture_choice() -> None:
    """Over 400 random terms (1–5 modes, full pose and position-only, with and without the null
    component, mixed in one call) and poses near and far from the modes, the vectorized choice equals
    MaxMixture.active (the scalar evaluation the Python factor uses) term by term."""
    rng = np.random.default_rng(3)
    terms = [
        random_term(rng, i, int(rng.integers(1, 6)), bool(rng.random() < 0.6), bool(rng.random() < 0.7))
        for i in range(400)
    ]
    poses = np.column_stack([rng.uniform(-25, 25, (400, 2)), rng.uniform(-np.pi, np.pi, 400)])
    chosen = choose(terms, poses)
    expected = [t.mixture.active(gtsam.Pose2(*p))[0] for t, p in zip(terms, poses, strict=True)]
    assert chosen.tolist() == expected
    # every kind of outcome is exercised: the null, the first and a later mode
    assert {-1, 0} <= set(expected) and max(expected) >= 2
    # the single-term choice (scalar formulas on arrays) agrees too, whitened residual included
    for t, p in zip(terms, poses, strict=True):
        i, w = t.mixture.active(gtsam.Pose2(*p))
        assert t.choose(p) == i
        i_at, w_at = t.mixture.active_at(p)
        assert i_at == i and np.allclose(w_at, w, rtol=1e-9, atol=1e-9)


def test_term_stack_appended_dropped_and_filtered_keeps_its_rows_aligned() -> None:
    rng = np.random.default_rng(4)
    terms = [random_term(rng, i, int(rng.integers(1, 4)), True, True) for i in range(150)]
    stack = TermStack()
    for t in terms[:100]:
        stack.append(t)
    stack.drop_front(30)
    for t in terms[100:]:  # grows the padding and the capacity after a drop
        stack.append(t)
    live = terms[30:]
    mask = rng.random(len(live)) < 0.5
    stack.keep(mask)
    kept = [t for t, m in zip(live, mask, strict=True) if m]
    assert len(stack) == len(kept)
    poses = np.column_stack([rng.uniform(-25, 25, (len(kept), 2)), rng.uniform(-np.pi, np.pi, len(kept))])
    assert stack.choose(poses).tolist() == choose(kept, poses).tolist()


def two_mode_term() -> MixtureTerm:
    """On X(1): a wrong mode at (8, 0) and the right one at (5, 0), equal weights, σ 1 m."""
    modes = np.array([[8.0, 0.0, 0.0], [5.0, 0.0, 0.0]])
    cov = np.array([np.diag([1.0, 1.0, 0.01])] * 2)
    return MixtureTerm(1, MaxMixture(modes, cov, np.array([0.5, 0.5]), NULL3), None, modes, cov)


def anchored_chain() -> tuple[gtsam.NonlinearFactorGraph, gtsam.Values]:
    graph = gtsam.NonlinearFactorGraph()
    graph.add(
        gtsam.PriorFactorPose2(X(0), gtsam.Pose2(), gtsam.noiseModel.Diagonal.Sigmas([0.01, 0.01, 0.001]))
    )
    graph.add(between_factor(X(0), X(1), np.array([5.0, 0.0, 0.0]), np.diag([0.04, 0.04, 0.0004])))
    values = gtsam.Values()
    values.insert(X(0), gtsam.Pose2())
    values.insert(X(1), gtsam.Pose2(7.9, 0.0, 0.0))
    return graph, values


def test_a_wrong_choice_is_swapped_online_after_the_update() -> None:
    """The term enters with the wrong mode's factor (as if chosen at a prediction near it); odometry
    pulls X(1) to 5 m, where the right mode is active: the smoother swaps the factor at once and the
    estimate ends on the right mode."""
    graph, values = anchored_chain()
    new = TermGraph(graph)
    new.add_term(two_mode_term(), 0)
    online = OnlineSmoother(resolve_backend("gate", BackendConfig()))
    online.update(new, values, [0, 1])
    assert online.swaps == 1 and online.mixtures.placed[0].mode == 1
    pose, _ = online.estimate(1)
    assert pose[0] == pytest.approx(5.0, abs=0.05)


def test_the_final_smoothing_re_chooses_until_no_choice_changes() -> None:
    graph, values = anchored_chain()
    new = TermGraph(graph)
    new.add_term(two_mode_term(), 0)
    session = SessionGraph()
    session.push_back(new)
    session.values.insert(values)
    out = session.smooth([np.zeros(3), np.array([7.9, 0.0, 0.0])], resolve_backend("gate", BackendConfig()))
    assert session.rounds == 2
    assert out[1, 0] == pytest.approx(5.0, abs=1e-3)


def test_the_null_components_factor_carries_no_information() -> None:
    """A term whose null component is active adds nothing: the solution and its marginal are those of the
    graph without it."""
    graph, values = anchored_chain()
    with_null = TermGraph(gtsam.NonlinearFactorGraph(graph))
    with_null.add_term(two_mode_term(), -1)
    a = gtsam.Marginals(graph, gtsam.LevenbergMarquardtOptimizer(graph, values).optimize())
    result = gtsam.LevenbergMarquardtOptimizer(with_null.graph, values).optimize()
    b = gtsam.Marginals(with_null.graph, result)
    np.testing.assert_allclose(b.marginalCovariance(X(1)), a.marginalCovariance(X(1)), rtol=1e-9)
    assert result.atPose2(X(1)).x() == pytest.approx(5.0, abs=1e-6)
    assert with_null.graph.error(result) == pytest.approx(graph.error(result), abs=1e-12)


def look_alike_replay(mixture_factor: str) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """A 300-frame drive whose frames 100–199 carry a look-alike mode 60 m off (w 0.7) beside the true
    place (w 0.3); the rest the true place alone; prior on the truth, gated, no kernel."""
    chain = make_chain(300, 11, odometry_sigmas=(0.05, 0.02, 0.005))
    rng = np.random.default_rng(12)
    cov = np.diag([4.0, 4.0, 0.05**2])
    backend = Backend(
        resolve_backend("gate", BackendConfig(lag_frames=50, mixture_factor=mixture_factor)),  # type: ignore[arg-type]
        InitialPrior(chain.truth[0], np.diag([1.0, 1.0, 0.01])),
    )
    for k in range(len(chain.truth)):
        truth_meas = chain.truth[k] + rng.normal(0.0, [2.0, 2.0, 0.05])
        modes = None
        if 100 <= k < 200:
            wrong = compose(np.array([60.0, 0.0, 0.0]), chain.truth[k]) + rng.normal(0.0, [2.0, 2.0, 0.05])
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


def test_switched_factors_give_the_python_max_mixtures_estimates() -> None:
    """Tracking the truth through a look-alike run, both implementations choose the true place's mode on
    every run frame, and their online and smoothed estimates agree to a millimetre."""
    truth, online_s, smoothed_s, mode_s = look_alike_replay("switched")
    _, online_c, smoothed_c, mode_c = look_alike_replay("custom")
    assert np.all(mode_s[100:200] == 1) and np.array_equal(mode_s, mode_c)
    np.testing.assert_allclose(online_s[:, :2], online_c[:, :2], atol=1e-3)
    np.testing.assert_allclose(smoothed_s[:, :2], smoothed_c[:, :2], atol=1e-3)
    assert np.max(np.linalg.norm(smoothed_s[:, :2] - truth[:, :2], axis=1)) < 3.0
