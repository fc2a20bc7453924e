"""The online estimates are journaled frame by frame: an interrupted replay keeps what it computed."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from relocalize.backend import Backend
from relocalize.io.csvfiles import read_estimates
from relocalize.replay import ReplayConfig, replay
from relocalize.synth import SynthConfig, make_session, make_world
from relocalize.types import Session


@pytest.fixture(scope="module")
def session() -> Session:
    cfg = SynthConfig()
    cfg = dataclasses.replace(cfg, route=dataclasses.replace(cfg.route, duration_s=90.0))
    return make_session(make_world(cfg.world, seed=5), "2012-01-08", cfg, seed=5)


def test_journal_equals_the_online_estimates(session: Session, tmp_path: Path) -> None:
    assert session.measurements is not None
    journal = tmp_path / "estimates.partial.csv"
    result = replay(session, session.measurements, ReplayConfig(progress=False), journal=journal)
    back = read_estimates(journal)
    np.testing.assert_array_equal(back.utime, result.online.utime)
    np.testing.assert_array_equal(back.pose, result.online.pose)
    # the file holds the upper triangle; GTSAM's marginals are symmetric to ~1e-15 relative
    np.testing.assert_allclose(back.covariance, result.online.covariance, rtol=1e-12, atol=0.0)
    assert back.status == result.online.status


def test_an_interrupted_replay_keeps_its_flushed_rows(
    session: Session, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    assert session.measurements is not None
    add_frame = Backend.add_frame
    calls = {"n": 0}

    def interrupted(self: Backend, *args: object, **kwargs: object) -> int:
        if calls["n"] == 250:
            raise KeyboardInterrupt
        calls["n"] += 1
        return add_frame(self, *args, **kwargs)  # type: ignore[arg-type]

    monkeypatch.setattr(Backend, "add_frame", interrupted)
    journal = tmp_path / "estimates.partial.csv"
    with pytest.raises(KeyboardInterrupt):
        replay(session, session.measurements, ReplayConfig(progress=False), journal=journal)
    monkeypatch.setattr(Backend, "add_frame", add_frame)
    kept = read_estimates(journal)
    assert len(kept) == 250  # every frame before the interruption (a hard kill loses those since the flush)
    full = replay(session, session.measurements, ReplayConfig(progress=False))
    np.testing.assert_array_equal(kept.pose, full.online.pose[:250])
