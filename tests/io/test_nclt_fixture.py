"""The real NCLT rows in ../shared/fixtures/nclt_2012-01-08 (fixtures/README.md), read as NCLT is laid out."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from relocalize.io.csvfiles import read_predictions_csv
from relocalize.io.nclt import read_session
from relocalize.types import interpolate_poses

DATE = "2012-01-08"


@pytest.fixture
def nclt_root(shared_fixtures: Path) -> Path:
    root = shared_fixtures / f"nclt_{DATE}"
    if not root.is_dir():
        pytest.skip(f"{root} is absent")
    return root


def test_relative_odometry_matches_the_readme(nclt_root: Path) -> None:
    """formats.md §1.4 odometry_mu.csv: relative per image event, ~5 Hz; 28,127 rows over ~5,633 s."""
    s = read_session(nclt_root)
    assert s.name == DATE and s.world_frame == "NED"
    odo = s.odometry["odometry_rel"]
    assert odo.kind == "relative" and len(odo) == 28_127
    span_s = (odo.utime[-1] - odo.utime[0]) / 1e6
    assert span_s == pytest.approx(5_633, abs=1.0)
    assert (len(odo) - 1) / span_s == pytest.approx(5.0, abs=0.05)
    # Its covariance file is not part of the fixture: reported, not invented.
    assert odo.step_covariance is None and odo.covariance_source == "missing"
    assert any("odometry_cov.csv missing" in n for n in s.notes)
    # Per-event increments, not integrated poses: about 0.27 m per 0.2 s (a Segway at ~1.4 m/s).
    assert 0.2 < np.median(np.hypot(odo.pose[:, 0], odo.pose[:, 1])) < 0.35


def test_groundtruth_matches_the_readme(nclt_root: Path) -> None:
    """formats.md §1.4 groundtruth: 7 columns NED; the fixture: 1,500 rows over ~566 s and ~677 m."""
    gt = read_session(nclt_root).groundtruth
    assert gt is not None and len(gt) == 1_500
    assert (gt.utime[-1] - gt.utime[0]) / 1e6 == pytest.approx(566, abs=1.0)
    length = np.sum(np.hypot(*np.diff(gt.pose[:, :2], axis=0).T))
    assert length == pytest.approx(677, abs=1.0)
    assert np.all(np.abs(gt.pose[:, 2]) <= np.pi)


def test_dsacstar_predictions_are_position_only_measurements(nclt_root: Path) -> None:
    """fixtures/README.md: utime,x,y predictions for those 1,500 images, 12.32 m mean, 8.08 m median off."""
    m = read_predictions_csv(nclt_root / f"dsacstar_predictions_{DATE}.csv", position_sigma_m=10.0)
    assert len(m) == 1_500 and not np.any(m.has_heading)
    np.testing.assert_array_equal(m.covariance[:, :2, :2], np.broadcast_to(np.eye(2) * 100.0, (1_500, 2, 2)))
    assert np.all(np.isnan(m.covariance[:, 2, :]))
    gt = read_session(nclt_root).groundtruth
    assert gt is not None
    truth = interpolate_poses(gt, m.utime)
    err = np.hypot(*(m.pose[:, :2] - truth[:, :2]).T)
    assert err.mean() == pytest.approx(12.32, abs=0.01)
    assert np.median(err) == pytest.approx(8.08, abs=0.01)
