"""The regressor simulator: white errors match the stated covariance; realistic errors do not, where
real regressors do not (look-alike blocks, featureless field)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from scipy.stats import chi2

from relocalize.geometry import wrap_angle
from relocalize.synth.config import RegressorSimConfig, white_regressor
from relocalize.synth.regressor_sim import simulate_measurements
from relocalize.synth.session import make_session
from relocalize.synth.world import ALIASED, FEATURELESS, ORDINARY, World
from relocalize.types import Session, interpolate_poses
from tests.synth.conftest import small_config

SEEDS = 30


@pytest.fixture(scope="module")
def session(small_world: World) -> Session:
    # this date and seed drive through the field and past the look-alike blocks
    return make_session(small_world, "2012-02-02", small_config(duration_s=360.0), seed=2, measurements=False)


def _nees(session: Session, m_pose: np.ndarray, cov: np.ndarray) -> np.ndarray:
    assert session.groundtruth is not None
    truth = interpolate_poses(session.groundtruth, session.images[5].utime)
    e = m_pose - truth
    e[:, 2] = wrap_angle(e[:, 2])
    return np.einsum("ni,ni->n", e, np.linalg.solve(cov, e[..., None])[..., 0])


def test_white_errors_match_their_stated_covariance_over_30_seeds(
    small_world: World, session: Session
) -> None:
    cfg = white_regressor(RegressorSimConfig())
    nees = []
    for seed in range(SEEDS):
        m = simulate_measurements(small_world, session, cfg, seed)
        nees.append(_nees(session, m.pose, m.covariance))
    all_nees = np.concatenate(nees)
    n = all_nees.size
    lo, hi = chi2.ppf([0.025, 0.975], 3 * n) / n
    assert lo <= all_nees.mean() <= hi, (all_nees.mean(), lo, hi)
    # the covariances are anisotropic and correlated in world axes, and the headings go all round
    c = m.covariance
    assert np.all(np.abs(c[:, 0, 1]) + np.abs(c[:, 0, 2]) > 0)
    assert np.ptp(m.pose[:, 2]) > 5.0
    # leaving out the body→world rotation fails the same check
    from relocalize.geometry import covariance_world_to_body

    wrong = np.concatenate(
        [
            _nees(
                session,
                simulate_measurements(small_world, session, cfg, s).pose,
                covariance_world_to_body(
                    simulate_measurements(small_world, session, cfg, s).covariance,
                    2.0 * interpolate_poses(session.groundtruth, session.images[5].utime)[:, 2],
                ),
            )
            for s in range(3)
        ]
    )
    assert not lo <= wrong.mean() <= hi


def test_realistic_errors_are_gross_in_look_alike_and_featureless_areas(
    small_world: World, session: Session
) -> None:
    assert session.groundtruth is not None
    truth = interpolate_poses(session.groundtruth, session.images[5].utime)
    labels = small_world.region_labels(truth[:, :2])
    assert np.sum(labels == ALIASED) > 20 and np.sum(labels == FEATURELESS) > 20
    nees, jumped = [], []
    offset = small_world.alias_offset(truth[:, :2])
    for seed in range(10):
        m = simulate_measurements(small_world, session, RegressorSimConfig(), seed)
        nees.append(_nees(session, m.pose, m.covariance))
        err = m.pose[:, :2] - truth[:, :2]
        jumped.append(np.linalg.norm(err - offset, axis=1) < np.linalg.norm(err, axis=1) / 4)
    nees_a = np.stack(nees)
    j = np.stack(jumped)
    assert j[:, labels == ALIASED].mean() > 0.3  # confused with the twin place
    assert j[:, labels == ORDINARY].mean() == 0.0
    assert np.median(nees_a[:, labels == ALIASED]) > 20 and np.median(nees_a[:, labels == FEATURELESS]) > 5
    ordinary = nees_a[:, labels == ORDINARY]
    assert 2.4 < ordinary.mean() < 3.6  # honest on ordinary frames on average (heavy tails normalised)
    assert np.mean(ordinary > chi2.ppf(0.99, 3)) > 0.015  # ... but with heavier tails than a Gaussian


def test_correlated_errors_and_position_only(small_world: World, session: Session) -> None:
    assert session.groundtruth is not None
    truth = interpolate_poses(session.groundtruth, session.images[5].utime)
    only = replace(white_regressor(RegressorSimConfig()), correlated=True, correlated_fraction=0.9)
    e_corr = simulate_measurements(small_world, session, only, 0).pose[:, 0] - truth[:, 0]
    e_white = simulate_measurements(small_world, session, white_regressor(RegressorSimConfig()), 0).pose[:, 0]
    e_white = e_white - truth[:, 0]
    assert np.corrcoef(e_corr[:-1], e_corr[1:])[0, 1] > 0.6
    assert abs(np.corrcoef(e_white[:-1], e_white[1:])[0, 1]) < 0.15
    m = simulate_measurements(small_world, session, RegressorSimConfig(position_only=True), 0)
    assert np.all(np.isnan(m.pose[:, 2])) and not np.any(m.has_heading)
    assert np.all(np.isnan(m.covariance[:, 2])) and np.all(np.isfinite(m.covariance[:, :2, :2]))


def _look_alike(**keys: object) -> RegressorSimConfig:
    """The default simulator with look-alike runs on, frequent enough for a 360 s session."""
    return replace(RegressorSimConfig(), look_alike_runs=True, look_alike_run_gap_s=30.0, **keys)  # type: ignore[arg-type]


def test_look_alike_runs_are_off_by_default_and_leave_other_frames_unchanged(
    small_world: World, session: Session
) -> None:
    assert not RegressorSimConfig().look_alike_runs
    assert not white_regressor(_look_alike()).look_alike_runs
    plain = simulate_measurements(small_world, session, RegressorSimConfig(), 4)
    assert plain.modes is None
    runs = simulate_measurements(small_world, session, _look_alike(), 4)
    again = simulate_measurements(small_world, session, _look_alike(), 4)
    assert runs.modes is not None and again.modes is not None
    np.testing.assert_array_equal(runs.pose, again.pose)  # deterministic by seed
    np.testing.assert_array_equal(runs.modes.weight, again.modes.weight)
    in_run = np.zeros(len(runs), dtype=bool)
    in_run[runs.modes.row] = True
    assert 0 < in_run.sum() < len(runs)
    # Outside the runs, and as the secondary mode inside them: exactly the measurements without runs.
    np.testing.assert_array_equal(runs.pose[~in_run], plain.pose[~in_run])
    np.testing.assert_array_equal(runs.covariance[~in_run], plain.covariance[~in_run])
    second = runs.modes.mode == 1
    np.testing.assert_array_equal(runs.modes.pose[second], plain.pose[runs.modes.row[second]])
    np.testing.assert_array_equal(runs.modes.covariance[second], plain.covariance[runs.modes.row[second]])


def test_look_alike_runs_have_the_configured_lengths_offsets_sigma_and_weights(
    small_world: World, session: Session
) -> None:
    from relocalize.geometry import compose
    from relocalize.synth.regressor_sim import look_alike_runs

    assert session.groundtruth is not None
    cfg = _look_alike()
    utime = session.images[5].utime
    truth = interpolate_poses(session.groundtruth, utime)
    found = look_alike_runs(np.random.default_rng([4, 20120202, 9]), utime, truth, np.zeros(0, np.int64), cfg)
    assert len(found) >= 3
    m = simulate_measurements(small_world, session, cfg, 4)
    assert m.modes is not None
    for run in found:
        length_s = (utime[run.last] - utime[run.first]) / 1e6
        assert 15.0 - 0.5 <= length_s <= 40.0
        k = np.arange(run.first, run.last + 1)
        reported = compose(run.world_T_world, truth[k])
        d = np.linalg.norm(reported[:, :2] - truth[k, :2], axis=1)
        assert np.all((d >= 40.0) & (d <= 120.0))
        # Every frame of the run: two modes, the look-alike place first (σ 2 m as stated), the true
        # place second, weights w₀ + w₁ = 1 − null with w₁ < w₀.
        rows = np.flatnonzero(np.isin(m.modes.row, k))
        assert rows.size == 2 * k.size
        first = rows[m.modes.mode[rows] == 0]
        err = m.modes.pose[first, :2] - reported[:, :2]
        assert np.all(np.abs(err) < 5 * 2.0) and 1.0 < np.std(err) < 3.0
        np.testing.assert_allclose(m.modes.covariance[first, 0, 0], 4.0)
        w = m.modes.weight[rows].reshape(-1, 2)
        np.testing.assert_allclose(w.sum(axis=1), 0.95)
        assert np.all(w[:, 1] < w[:, 0])
    w1 = m.modes.weight[m.modes.mode == 1]
    assert abs(float(np.mean(w1)) - 2.0 / 7.0) < 0.05  # Beta(2, 5)
    # The single Gaussian is the two modes' moment match: between them, wide along their separation.
    k = found[0].first
    sl = m.modes.of(k)
    w = m.modes.weight[sl] / m.modes.weight[sl].sum()
    mean = w @ m.modes.pose[sl, :2]
    np.testing.assert_allclose(m.pose[k, :2], mean)
    d = m.modes.pose[sl, :2] - mean
    spread = sum(w[i] * (m.modes.covariance[sl][i, :2, :2] + np.outer(d[i], d[i])) for i in range(2))
    np.testing.assert_allclose(m.covariance[k, :2, :2], spread)


def test_single_mode_look_alike_runs_and_runs_keep_away_from_teleports(
    small_world: World, session: Session
) -> None:
    from relocalize.synth.regressor_sim import look_alike_runs

    cfg = _look_alike(look_alike_run_modes=False, position_only=True)
    m = simulate_measurements(small_world, session, cfg, 4)
    assert m.modes is None
    plain = simulate_measurements(small_world, session, RegressorSimConfig(position_only=True), 4)
    wrong = np.linalg.norm(m.pose[:, :2] - plain.pose[:, :2], axis=1) > 0
    assert wrong.sum() > 3 * 15 * 5 * 0.9  # at least three runs of ≥ 15 s at 5 Hz
    np.testing.assert_allclose(
        m.covariance[wrong, :2, :2], np.broadcast_to(4.0 * np.eye(2), (wrong.sum(), 2, 2))
    )
    assert np.all(np.isnan(m.pose[:, 2]))
    utime = (np.arange(5000) * 200_000).astype(np.int64)
    truth = np.column_stack([1.2 * 0.2 * np.arange(5000), np.zeros(5000), np.zeros(5000)])
    events = np.array([100_000_000, 400_000_000, 700_000_000], dtype=np.int64)
    runs = look_alike_runs(np.random.default_rng(0), utime, truth, events, cfg)
    assert runs
    for run in runs:
        lo, hi = utime[run.first] - 5_000_000, utime[run.last] + 5_000_000
        assert not np.any((events >= lo) & (events <= hi))
