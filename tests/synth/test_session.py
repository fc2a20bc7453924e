"""Sessions: byte-identical roots by seed, the NCLT reader accepts them, rates, teleports, utime."""

from __future__ import annotations

import datetime as dt
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pytest

from relocalize.cli import main
from relocalize.geometry import between
from relocalize.io.nclt import read_session
from relocalize.synth.config import KidnapConfig
from relocalize.synth.session import make_session, session_dates, write_synthetic_root
from relocalize.synth.world import World
from tests.synth.conftest import small_config

TINY = replace(small_config(duration_s=12.0), kidnap=KidnapConfig(count=1, stationary_s=1.0))


def _files(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def tiny_root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("synth_a")
    write_synthetic_root(root, TINY, ["2012-01-08"], seed=5)
    return root


def test_same_seed_writes_byte_identical_files(tiny_root: Path, tmp_path: Path) -> None:
    write_synthetic_root(tmp_path / "b", TINY, ["2012-01-08"], seed=5)
    a, b = _files(tiny_root), _files(tmp_path / "b")
    assert a.keys() == b.keys() and len(a) > 10
    assert all(a[k] == b[k] for k in a)
    write_synthetic_root(tmp_path / "c", TINY, ["2012-01-08"], seed=6)
    c = _files(tmp_path / "c")
    assert c["groundtruth_2012-01-08.csv"] != a["groundtruth_2012-01-08.csv"]


def test_root_reads_back_with_nclt_rates_and_events(tiny_root: Path) -> None:
    s = read_session(tiny_root, "2012-01-08")
    assert s.world_frame == "NED" and s.groundtruth is not None and s.measurements is not None
    odo = s.odometry["odometry_100hz"]
    assert odo.kind == "absolute" and odo.covariance_source == "per-step"
    assert np.allclose(odo.pose[0], 0.0)
    for t in (odo.utime, s.groundtruth.utime):
        assert abs(np.median(np.diff(t)) - 10_000) < 500
    frames = s.images[5].utime
    rate = (frames.size - 1) / ((frames[-1] - frames[0]) / 1e6)
    assert 4.5 < rate < 5.05
    assert np.array_equal(s.measurements.utime, frames)
    day = dt.datetime.fromtimestamp(int(s.groundtruth.utime[0]) // 1_000_000, tz=dt.UTC).date()
    assert day.isoformat() == "2012-01-08"
    # the teleport: ground truth jumps, odometry does not
    ev = s.events
    assert ev is not None and len(ev) == 1 and ev.kind[0].startswith("teleport")
    k = int(np.searchsorted(s.groundtruth.utime, ev.utime[0]))
    jump = np.linalg.norm(s.groundtruth.pose[k, :2] - s.groundtruth.pose[k - 1, :2])
    assert jump > TINY.kidnap.min_distance_m
    j = int(np.searchsorted(odo.utime, ev.utime[0]))
    step = between(odo.pose[j - 2 : j + 2], odo.pose[j - 1 : j + 3])
    assert np.all(np.linalg.norm(step[:, :2], axis=1) < 0.05)


def test_images_are_stored_rotated_and_load_upright(tiny_root: Path) -> None:
    s = read_session(tiny_root, "2012-01-08")
    upright = s.images[5].load(0)
    assert upright.shape == (16, 64, 3)
    stored = cv2.imread(str(next((tiny_root / "images/2012-01-08/lb3/Cam5").glob("*.tiff"))))
    assert stored.shape == (64, 16, 3)


def test_in_memory_session_matches_its_parts(small_world: World) -> None:
    cfg = small_config(duration_s=20.0)
    s = make_session(small_world, "2012-06-15", cfg, seed=2)
    assert s.groundtruth is not None and s.measurements is not None
    assert s.groundtruth_node_utimes is not None and len(s.groundtruth_node_utimes) >= 2
    speed = np.linalg.norm(np.diff(s.groundtruth.pose[:, :2], axis=0), axis=1) / 0.01
    assert speed.max() < cfg.route.speed_m_s[1] + 0.05
    assert any("summer" in n for n in s.notes)


def test_session_dates() -> None:
    from relocalize.synth.config import SynthConfig

    assert session_dates(SynthConfig(), 2) == ("2012-01-08", "2012-01-15")
    assert len(session_dates(SynthConfig(), 30)) == 30


def test_cli_writes_a_root(tmp_path: Path) -> None:
    rc = main(
        [
            "-q",
            "synth",
            str(tmp_path),
            "--sessions",
            "1",
            "--seed",
            "1",
            "--duration-s",
            "4",
            "--no-progress",
            "--set",
            "camera.width_px=64",
            "--set",
            "camera.height_px=16",
            "--set",
            "world.extent_x_m=112.5",
            "--set",
            "world.extent_y_m=112.5",
            "--set",
            "world.alias_pairs=0",
            "--set",
            "world.field_blocks=[0, 0]",
        ]
    )
    assert rc == 0
    assert (tmp_path / "groundtruth_2012-01-08.csv").is_file()
    assert (tmp_path / "measurements_2012-01-08.csv").is_file()
    assert (tmp_path / "synthetic.toml").is_file()


def test_mcap_copy_reads_back(tmp_path: Path) -> None:
    from relocalize.io.mcap_read import read_mcap

    cfg = small_config(duration_s=4.0)
    write_synthetic_root(tmp_path, cfg, ["2012-02-04"], seed=1, mcap=True)
    s = read_mcap(tmp_path / "2012-02-04.mcap")
    nclt = read_session(tmp_path, "2012-02-04")
    assert s.groundtruth is not None and nclt.groundtruth is not None
    assert np.array_equal(s.groundtruth.utime, nclt.groundtruth.utime)
    assert np.allclose(s.groundtruth.pose, nclt.groundtruth.pose)


def test_bad_config_values_are_refused(small_world: World) -> None:
    from relocalize.errors import ConfigError

    with pytest.raises(ConfigError, match=r"camera\.cameras"):
        make_session(small_world, "2012-01-08", replace(TINY, camera=replace(TINY.camera, cameras=(0,))))
    with pytest.raises(ConfigError, match=r"route\.duration_s"):
        make_session(small_world, "2012-01-08", small_config(duration_s=-1.0))
    with pytest.raises(ConfigError, match="not a date"):
        make_session(small_world, "yesterday", TINY)
