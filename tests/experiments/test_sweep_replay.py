"""Sweeps through the real replay: a small loop session written in the NCLT layout."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from relocalize.experiments.executors import SerialExecutor
from relocalize.experiments.runner import RESULTS_NAME, read_results, run_sweep
from relocalize.experiments.sweep import expand, parse_spec
from relocalize.geometry import compose, expmap, wrap_angle
from relocalize.io.nclt import write_session
from relocalize.types import Measurements, Odometry, PoseSeries, Session

DATE = "2012-01-08"


def loop_session(frames: int, *, seed: int = 0, rate_hz: float = 5.0, odom_hz: float = 100.0) -> Session:
    """A robot driving circles at 1.2 m/s: 100 Hz odometry with noise, ground truth, measurements.

    Measurements are truth + N(0, diag(2 m, 2 m, 0.05 rad)²), with that covariance; the odometry's
    per-step covariance is what its noise was drawn from.
    """
    rng = np.random.default_rng(seed)
    n = int(frames * odom_hz / rate_hz) + 1
    utime = (np.arange(n) * (1e6 / odom_hz)).astype(np.int64) + 1_000_000_000
    dt = 1.0 / odom_hz
    step = np.tile([1.2 * dt, 0.0, 0.05 * dt], (n, 1))
    step_sigma = np.array([0.002, 0.001, 0.0005])
    truth = np.zeros((n, 3))
    odom = np.zeros((n, 3))
    for k in range(1, n):
        truth[k] = compose(truth[k - 1], step[k])
        odom[k] = compose(odom[k - 1], compose(step[k], expmap(rng.normal(0.0, step_sigma))))
    step_cov = np.tile(np.diag(step_sigma**2), (n, 1, 1))
    step_cov[0] = 0.0
    every = int(odom_hz / rate_hz)
    mi = np.arange(every // 2, n, every)[:frames]
    m_sigma = np.array([2.0, 2.0, 0.05])
    mpose = truth[mi] + rng.normal(0.0, 1.0, (mi.size, 3)) * m_sigma
    mpose[:, 2] = wrap_angle(mpose[:, 2])
    meas = Measurements(utime[mi], mpose, np.tile(np.diag(m_sigma**2), (mi.size, 1, 1)))
    gt = PoseSeries(utime[::10], truth[::10], name="groundtruth")
    odometry = Odometry(utime, odom, "absolute", step_cov, "per-step", name="odometry_100hz")
    return Session(DATE, "NED", {"odometry_100hz": odometry}, gt, measurements=meas)


@pytest.fixture(scope="module")
def root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    r = tmp_path_factory.mktemp("loop")
    write_session(r, loop_session(150))
    return r


def test_sweep_through_the_replay_scores_every_run(root: Path, tmp_path: Path) -> None:
    doc = {
        "sweep": {"root": str(root), "convergence_threshold_m": 5.0},
        "base": {"prior": {"mode": "truth"}},
        "axes": {
            "prior_offset_m": [0.0, 200.0],
            "prior_heading_offset_deg": [0.0, 180.0],
            "prior_sigma_m": [1.0],
            "strategy": ["robust"],
        },
        "outputs": {"kinds": ["estimates"]},
    }
    spec = parse_spec(doc)
    perfect = next(
        t
        for t in expand(spec)
        if dict(t.varied)["prior_offset_m"] == 0.0 and dict(t.varied)["prior_heading_offset_deg"] == 0.0
    )
    doc["outputs"]["runs"] = [perfect.run_id]
    spec = parse_spec(doc)
    out = tmp_path / "out"
    s = run_sweep(spec, out, executor=SerialExecutor())
    assert (s.ran, s.failed) == (4, 0)
    rows = {(r["prior_offset_m"], r["prior_heading_offset_deg"]): r for r in read_results(out / RESULTS_NAME)}
    good = rows[(0.0, 0.0)]
    assert good["status"] == "ok" and good["frames"] == 150
    assert good["converged"] is True
    assert isinstance(good["convergence_time_s"], float) and good["convergence_time_s"] < 1.0
    # Measurements are 2 m σ per axis: fused with odometry, the smoothed error is well below that.
    assert isinstance(good["smoothed_ate_rmse_m"], float) and good["smoothed_ate_rmse_m"] < 2.0
    assert isinstance(good["online_ate_rmse_m"], float) and good["online_ate_rmse_m"] < 3.0
    for r in rows.values():
        assert r["status"] == "ok", r["failure"]
        assert isinstance(r["final_error_m"], float) and math.isfinite(r["final_error_m"])
    # Only the chosen run wrote files.
    assert sorted(p.name for p in (out / "runs").iterdir()) == [perfect.run_id]
    assert (out / "runs" / perfect.run_id / "estimates.csv").exists()
