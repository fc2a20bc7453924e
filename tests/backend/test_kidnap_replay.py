"""End to end: a small synthetic session with one teleport, replayed with ``detect`` and ``robust``.

``detect`` must recover within the Fox, Burgard & Thrun criterion (5 m, 10°, held 10 s) and write the
declared kidnap into estimates.csv (status ``kidnap``), metrics.json and replay.mcap (/relocalize/events);
``robust`` (kernel + gate) must fail the way it fails — every measurement after the teleport is gated out
and the estimate follows odometry; ``--prior none`` must initialize from consistent measurements.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from relocalize.evaluation import recovery_after_events
from relocalize.io.csvfiles import read_estimates
from relocalize.io.mcap_read import read_mcap
from relocalize.replay import PriorConfig, ReplayConfig, replay, write_outputs
from relocalize.synth import KidnapConfig, SynthConfig, make_session, make_world, white_regressor
from relocalize.types import Session, interpolate_poses


@pytest.fixture(scope="module")
def session() -> Session:
    cfg = SynthConfig()
    cfg = dataclasses.replace(
        cfg,
        route=dataclasses.replace(cfg.route, duration_s=120.0),
        kidnap=KidnapConfig(count=1, featureless_fraction=0.0),
        regressor=dataclasses.replace(white_regressor(cfg.regressor), place_dependent=False),
    )
    world = make_world(cfg.world, seed=3)
    s = make_session(world, "2012-01-08", cfg, seed=3)
    assert s.events is not None and s.events.kind == ("teleport",)
    return s


def fast(strategy: str, **prior: str) -> ReplayConfig:
    config = ReplayConfig(strategy=strategy, outputs=("estimates", "metrics", "mcap"))
    backend = dataclasses.replace(config.backend, final_smoothing="none")
    return dataclasses.replace(config, backend=backend, prior=PriorConfig(**prior))


def test_detect_recovers_and_reports_the_kidnap(session: Session, tmp_path: Path) -> None:
    assert session.measurements is not None and session.events is not None and session.groundtruth
    result = replay(session, session.measurements, fast("detect"))
    event = int(session.events.utime[0])
    rec = recovery_after_events(result.online, session.groundtruth, session.events.utime)
    assert rec.events[0].recovered, rec.as_dict()
    # Re-localized within a handful of measurement frames of the teleport.
    frames_to_recover = int(
        np.sum((result.online.utime > event) & (result.online.utime <= rec.events[0].recovery_utime))
    )
    assert frames_to_recover <= 10
    assert result.counts["kidnaps_declared"] == 1
    write_outputs(result, tmp_path)
    est = read_estimates(tmp_path / "estimates.csv")
    kidnap_rows = [i for i, st in enumerate(est.status) if st == "kidnap"]
    assert len(kidnap_rows) == 1 and int(est.utime[kidnap_rows[0]]) > event
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    assert [k["utime"] for k in metrics["kidnaps_declared"]] == [int(est.utime[kidnap_rows[0]])]
    logged = read_mcap(tmp_path / "replay.mcap")
    assert logged.events is not None
    assert sorted(logged.events.kind) == ["kidnap-declared", "teleport"]
    declared = logged.events.utime[list(logged.events.kind).index("kidnap-declared")]
    assert int(declared) == int(est.utime[kidnap_rows[0]])


def test_robust_does_not_recover(session: Session) -> None:
    assert session.measurements is not None and session.events is not None and session.groundtruth
    result = replay(session, session.measurements, fast("robust"))
    rec = recovery_after_events(result.online, session.groundtruth, session.events.utime)
    assert not rec.events[0].recovered
    after = result.online.utime > session.events.utime[0]
    status = np.array(result.online.status)[after]
    # The failure: every later measurement is gated out, the estimate stays where odometry puts it.
    assert np.mean(status == "rejected") > 0.95
    truth = interpolate_poses(session.groundtruth, result.online.utime[after])
    err = np.linalg.norm(result.online.pose[after, :2] - truth[:, :2], axis=1)
    assert np.median(err) > 50.0
    assert result.counts["kidnaps_declared"] == 0


def test_prior_none_initializes_from_consistent_measurements(session: Session) -> None:
    assert session.measurements is not None and session.groundtruth is not None
    result = replay(session, session.measurements, fast("detect", mode="none"))
    first = result.counts["initialized_at_frame"]
    assert first is not None and first < 10
    before = session.events.utime[0] if session.events is not None else np.iinfo(np.int64).max
    rows = np.flatnonzero(result.online.valid & (result.online.utime < before))
    assert rows[0] == first
    truth = interpolate_poses(session.groundtruth, result.online.utime[rows])
    err = np.linalg.norm(result.online.pose[rows, :2] - truth[:, :2], axis=1)
    assert np.median(err) < 2.0


def test_detect_replaces_an_inconsistent_prior(session: Session) -> None:
    assert session.measurements is not None and session.groundtruth is not None
    config = fast("detect", mode="truth", offset=(80.0, -40.0, 0.0), sigmas=(1.0, 1.0, 0.1))
    result = replay(session, session.measurements, config)
    status = list(result.online.status)
    first = status.index("kidnap")
    assert first <= 6  # the first `window` measurements are gated out, then the pose restarts from them
    truth = interpolate_poses(session.groundtruth, result.online.utime[first : first + 50])
    err = np.linalg.norm(result.online.pose[first : first + 50, :2] - truth[:, :2], axis=1)
    assert np.median(err) < 3.0


def test_a_refuted_prior_leaves_the_smoothed_trajectory(session: Session) -> None:
    """A tight prior 1 km off and 180° wrong is refuted by the first consistent measurements; the smoothed
    trajectory of the frames before that declaration follows the measurements, not the refuted prior:
    it matches the perfect prior's smoothed trajectory."""
    assert session.measurements is not None and session.groundtruth is not None

    def smoothed_errors(config: ReplayConfig) -> tuple[np.ndarray, int]:
        config = dataclasses.replace(
            config, backend=dataclasses.replace(config.backend, final_smoothing="batch")
        )
        result = replay(session, session.measurements, config)  # type: ignore[arg-type]
        truth = interpolate_poses(session.groundtruth, result.smoothed.utime)  # type: ignore[arg-type]
        return np.linalg.norm(result.smoothed.pose[:, :2] - truth[:, :2], axis=1), result.metrics["counts"][
            "priors_refuted"
        ]

    wrong, refuted = smoothed_errors(
        fast("detect", mode="truth", offset=(707.0, 707.0, np.pi), sigmas=(1.0, 1.0, 0.1))
    )
    perfect, _ = smoothed_errors(fast("detect", mode="truth"))
    assert refuted == 1
    before_teleport = slice(0, 10)  # the frames the refuted prior alone held before the declaration
    assert np.max(wrong[before_teleport]) < 10.0  # was ≈ 1,000 m before the prior was dropped
    assert abs(np.sqrt(np.mean(wrong**2)) - np.sqrt(np.mean(perfect**2))) < 0.5
