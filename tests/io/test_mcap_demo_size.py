"""The demo's replay.mcap: at most a third of its former size, with the same topics, and the REP-105 tree
read back with the mcap library."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from _pipelines import load_pipeline
from test_mcap_foxglove import _angle_error, _compose, _enu, _messages, _transforms, _viewer_pose

from relocalize.io.mcap_read import read_mcap_results

#: replay.mcap of the demo's replay step (default config, seed 0, 480 s), written by the code before the
#: Foxglove channels became protobuf (JSON with base64 PNG frames, 256 KiB chunks): 55,212,641 bytes.
BEFORE_BYTES = 55_212_641

#: The topics that file held.
TOPICS = {
    "/camera/5",
    "/foxglove/covariance/relocalize/estimate",
    "/foxglove/covariance/relocalize/measurements",
    "/foxglove/path/relocalize/estimate",
    "/foxglove/path/relocalize/estimate_smoothed",
    "/foxglove/path/relocalize/ground_truth",
    "/foxglove/path/relocalize/odometry",
    "/foxglove/relocalize/estimate",
    "/foxglove/relocalize/estimate_smoothed",
    "/foxglove/relocalize/ground_truth",
    "/foxglove/relocalize/measurements",
    "/foxglove/relocalize/odometry",
    "/foxglove/tf",
    "/relocalize/estimate",
    "/relocalize/estimate_smoothed",
    "/relocalize/ground_truth",
    "/relocalize/ground_truth_nodes",
    "/relocalize/measurements",
    "/relocalize/odometry",
}


@pytest.mark.slow
def test_demo_replay_mcap_is_a_third_and_overlays(tmp_path: Path) -> None:
    demo = load_pipeline("demo")
    config = demo.DemoConfig(out=str(tmp_path), learned=False)
    session = demo.read(config, demo.synthesize(config))
    demo.fuse(config, session, demo.simulated(session))
    path = tmp_path / "replay.mcap"
    assert path.stat().st_size <= BEFORE_BYTES / 3
    messages = _messages(path)
    assert {c.topic for _, c, _ in messages} == TOPICS
    assert all(
        (s.encoding, c.message_encoding) == ("protobuf", "protobuf")
        for s, c, _ in messages
        if s.name.startswith("foxglove.")
    )
    tf = _transforms(path)
    parents: dict[str, set[str]] = {}
    for _, parent, child, *_ in tf:
        parents.setdefault(child, set()).add(parent)
    assert parents == {"odom": {"map"}, "base_link": {"odom"}, "world_ned": {"map"}}
    est, _ = read_mcap_results(path)
    assert est is not None
    for i in np.flatnonzero(est.valid)[::97].tolist():
        u = int(est.utime[i])
        map_T_base = _compose(_viewer_pose(tf, "odom", u), _viewer_pose(tf, "base_link", u))
        np.testing.assert_allclose(map_T_base[:2], _enu(est.pose[i])[:2], rtol=0, atol=1e-9)
        assert _angle_error(map_T_base[2], _enu(est.pose[i])[2]) < 1e-9
