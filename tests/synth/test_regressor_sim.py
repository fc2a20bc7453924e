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
