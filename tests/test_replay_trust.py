"""Measurement trust in the replay (relocalize.replay.trust): scales, the do-no-harm guard, causality,
and what it writes (metrics.json's ``trust``, estimates.csv's trust columns)."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from relocalize.config import from_dict
from relocalize.errors import ConfigError, InputFormatError
from relocalize.geometry import compose, expmap, wrap_angle
from relocalize.io.csvfiles import read_estimates, write_estimates
from relocalize.odometry import accumulate
from relocalize.replay import ReplayConfig, replay
from relocalize.replay.trust import measurement_trust
from relocalize.types import Measurements, Odometry, PoseSeries, Session

ODO_HZ, MEAS_HZ = 10, 2


def _session(duration_s: float, seed: int) -> tuple[Session, np.ndarray, np.ndarray]:
    """A drive at 1.5 m/s with gentle turns; honest 10 Hz relative odometry; truth at the odometry rows.
    Returns the session, the measurement times and the truth at them."""
    rng = np.random.default_rng(seed)
    n = int(duration_s * ODO_HZ) + 1
    t = np.arange(n) / ODO_HZ
    omega = 0.06 * np.sin(2 * np.pi * t / 70.0) + 0.03 * np.sin(2 * np.pi * t / 23.0 + 1.0)
    inc_true = np.column_stack([np.full(n, 0.15), np.zeros(n), omega / ODO_HZ])
    inc_true[0] = 0.0
    truth = np.zeros((n, 3))
    for k in range(1, n):
        truth[k] = compose(truth[k - 1], inc_true[k])
    q = np.diag([0.003, 0.0015, 0.0001]) ** 2
    inc = compose(inc_true, expmap(rng.multivariate_normal(np.zeros(3), q, size=n)))
    utime = (1_326_031_000_000_000 + np.arange(n) * 100_000).astype(np.int64)
    odometry = Odometry(utime, inc, "relative", np.broadcast_to(q, (n, 3, 3)).copy(), "per-step", "odo")
    session = Session("2012-01-08", "ENU", {"odo": odometry}, groundtruth=PoseSeries(utime, truth))
    idx = np.arange(0, n - 1, ODO_HZ // MEAS_HZ)
    return session, utime[idx], truth[idx]


def _ar1(n: int, rho: float, sigma: float, rng: np.random.Generator) -> np.ndarray:
    out = np.empty((n, 3))
    out[0] = rng.normal(size=3) * sigma
    shocks = rng.normal(size=(n, 3)) * sigma * np.sqrt(1 - rho**2)
    for k in range(1, n):
        out[k] = rho * out[k - 1] + shocks[k]
    return out


def _measurements(utime: np.ndarray, pose: np.ndarray, sigma: float, heading_sigma: float) -> Measurements:
    cov = np.repeat(np.diag([sigma**2, sigma**2, heading_sigma**2])[None], len(utime), axis=0)
    pose = pose.copy()
    pose[:, 2] = wrap_angle(pose[:, 2])
    return Measurements(utime, pose, cov)


def _config(**trust: object) -> ReplayConfig:
    keys = {"min_window_s": 120.0, "update_every_s": 120.0, **trust}
    return from_dict(
        ReplayConfig,
        {"strategy": "gate", "prior": {"mode": "truth"}, "outputs": ["metrics"], "trust": keys},
    )


def _ate(result: object, name: str) -> float:
    return float(result.metrics["trajectories"][name]["ate"]["translation_m"]["rmse"])  # type: ignore[attr-defined]


def test_trust_off_changes_nothing() -> None:
    session, utime, truth = _session(300.0, 0)
    rng = np.random.default_rng(1)
    meas = _measurements(utime, truth + rng.normal(size=truth.shape) * [2.0, 2.0, 0.05], 2.0, 0.05)
    plain = replay(session, meas, from_dict(ReplayConfig, {"strategy": "gate", "outputs": ["metrics"]}))
    off = replay(
        session, meas, dataclasses.replace(plain.config, trust=dataclasses.replace(plain.config.trust))
    )
    np.testing.assert_array_equal(plain.online.pose, off.online.pose)
    assert plain.online.trust is None and plain.metrics["trust"] is None


def test_scale_recovers_a_stated_sigma_half_the_true_one() -> None:
    """White errors σ = 2 m, 0.1 rad stated as 1 m, 0.05 rad: the position and heading factors ≈ 4, and
    the online NEES, far above 3 with the stated covariance, comes near it."""
    session, utime, truth = _session(900.0, 2)
    rng = np.random.default_rng(3)
    meas = _measurements(utime, truth + rng.normal(size=truth.shape) * [2.0, 2.0, 0.1], 1.0, 0.05)
    off = replay(session, meas, _config())
    on = replay(session, meas, _config(mode="scale"))
    assert on.trust is not None and on.online.trust is not None
    valid = on.trust.valid
    assert valid.mean() > 0.8 and not valid[: int(100 * MEAS_HZ)].any()  # causal: none before 120 s
    assert np.median(on.trust.position_factor[valid]) == pytest.approx(4.0, rel=0.15)
    assert np.median(on.trust.heading_factor[valid]) == pytest.approx(4.0, rel=0.2)
    nees_off = off.metrics["consistency"]["nees"]["mean"]
    nees_on = on.metrics["consistency"]["nees"]["mean"]
    assert nees_off > 6.0 and nees_on < 0.5 * nees_off  # the first 120 s keep the stated covariance
    summary = on.metrics["trust"]
    assert summary["mode"] == "scale" and summary["frames_estimated"] == int(valid.sum())
    assert summary["last_window"]["position"]["covariance_scale"] == pytest.approx(4.0, rel=0.2)


def _useless(seed: int) -> tuple[Session, Measurements]:
    """A useless regressor: positions regressed towards the route's centre plus an AR(1) error of 20 m
    correlated over a minute; σ "calibrated" so that the median NEES is χ²₃'s median."""
    session, utime, truth = _session(1200.0, seed)
    rng = np.random.default_rng(seed + 10)
    centre = truth[:, :2].mean(axis=0)
    pose = truth.copy()
    pose[:, :2] = centre + 0.6 * (truth[:, :2] - centre)
    pose += _ar1(len(utime), np.exp(-1 / (MEAS_HZ * 60.0)), 20.0, rng) * [1.0, 1.0, 0.01]
    err = pose - truth
    err[:, 2] = wrap_angle(err[:, 2])
    sigma2 = np.median(np.sum(err[:, :2] ** 2, axis=1)) / 2.366 / 2.0
    heading2 = np.median(err[:, 2] ** 2) / 0.455
    cov = np.repeat(np.diag([sigma2, sigma2, heading2])[None], len(utime), axis=0)
    pose[:, 2] = wrap_angle(pose[:, 2])
    return session, Measurements(utime, pose, cov)


def test_guard_follows_odometry_when_the_measurements_are_useless() -> None:
    session, meas = _useless(4)
    off = replay(session, meas, _config())
    guarded = replay(session, meas, _config(mode="inflate", guard=True, warmup_factor=100.0))
    odometry = _ate(off, "odometry")
    assert _ate(off, "online") > 2.5 * odometry  # without the guard the measurements drag it away
    assert _ate(guarded, "online") <= 1.2 * odometry
    assert guarded.trust is not None and guarded.trust.guarded[guarded.trust.valid].mean() > 0.9
    assert guarded.metrics["trust"]["frames_guarded"] == int(guarded.trust.guarded.sum())


def test_guard_leaves_good_measurements_alone() -> None:
    """Honest white measurements of σ 1 m against odometry that drifts metres: no frame is guarded and
    the online error stays that of the plain replay."""
    session, utime, truth = _session(900.0, 5)
    rng = np.random.default_rng(6)
    meas = _measurements(utime, truth + rng.normal(size=truth.shape) * [1.0, 1.0, 0.03], 1.0, 0.03)
    plain = replay(session, meas, _config())
    guarded = replay(session, meas, _config(guard=True))
    assert guarded.trust is not None and not guarded.trust.guarded.any()
    assert _ate(guarded, "online") == pytest.approx(_ate(plain, "online"), rel=1e-9)


def test_factors_are_causal() -> None:
    """Frame k's factors come from measurements before k: changing the later ones leaves them alone."""
    session, utime, truth = _session(600.0, 7)
    rng = np.random.default_rng(8)
    meas = _measurements(utime, truth + rng.normal(size=truth.shape) * [2.0, 2.0, 0.05], 1.0, 0.05)
    settings = _config(mode="inflate", guard=True).trust
    relative = accumulate(session.primary_odometry(), meas.utime)
    before = measurement_trust(meas, relative, settings)
    k = 700
    pose = meas.pose.copy()
    pose[k:, :2] += rng.normal(size=(len(pose) - k, 2)) * 30.0
    after = measurement_trust(Measurements(meas.utime, pose, meas.covariance), relative, settings)
    np.testing.assert_array_equal(before.position_factor[: k + 1], after.position_factor[: k + 1])
    assert not np.array_equal(before.position_factor[k + 1 :], after.position_factor[k + 1 :])


def test_estimates_csv_keeps_the_trust_factors(tmp_path: Path) -> None:
    session, utime, truth = _session(300.0, 9)
    rng = np.random.default_rng(9)
    meas = _measurements(utime, truth + rng.normal(size=truth.shape) * [2.0, 2.0, 0.05], 1.0, 0.05)
    result = replay(session, meas, _config(mode="scale", min_window_s=60.0, update_every_s=60.0))
    path = tmp_path / "estimates.csv"
    write_estimates(path, result.online)
    back = read_estimates(path)
    assert back.trust is not None and result.online.trust is not None
    np.testing.assert_array_equal(back.trust, result.online.trust)
    assert path.read_text().splitlines()[0].endswith(",mode,trust_position,trust_heading")
    lines = path.read_text().splitlines()
    lines[3] = ",".join([*lines[3].split(",")[:-1], "-1"])
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(InputFormatError, match=r"estimates.csv.*line 4.*trust_position, trust_heading"):
        read_estimates(path)


@pytest.mark.parametrize(
    ("key", "value", "message"),
    [
        ("mode", "always", "trust.mode: expected one of"),
        ("window_s", 0.0, "trust.window_s must be"),
        ("min_window_s", 900.0, "trust.min_window_s .* must be at most trust.window_s"),
        ("guard_window_s", -1.0, "trust.guard_window_s must be"),
    ],
)
def test_bad_trust_settings_are_refused(key: str, value: object, message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        _config(**{key: value}).resolved()


def test_metrics_and_report_say_what_the_trust_did(tmp_path: Path) -> None:
    from relocalize.replay import write_outputs
    from relocalize.report import write_report

    session, meas = _useless(11)
    result = replay(session, meas, _config(mode="inflate", guard=True, warmup_factor=100.0))
    write_outputs(result, tmp_path, ("metrics", "estimates"))
    text = write_report(tmp_path).read_text(encoding="utf-8")
    section = text.split("## Measurement trust", 1)[1].split("\n## ", 1)[0]
    guarded = int(result.trust.guarded.sum()) if result.trust is not None else -1
    assert "mode `inflate`, with the do-no-harm guard" in section
    assert f"do-no-harm guard: {guarded} frames" in section and guarded > 0
    assert "a bias constant over the window cannot be seen" in section
    assert read_estimates(tmp_path / "estimates.csv").trust is not None
