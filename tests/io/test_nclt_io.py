"""NCLT reader and writer (docs/formats.md §1; docs/architecture.md)."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from relocalize import geometry as g
from relocalize.errors import DataError, InputFormatError, MissingInputError
from relocalize.io import nclt, nclt_layout, nclt_planar
from relocalize.io.nclt import NcltReadConfig, read_session, write_session
from relocalize.types import Events, ImageStream, Measurements, Odometry, PoseSeries, Session

DATE = "2012-01-08"
T0 = 1_326_030_975_726_043


def _trajectory(n: int, seed: int, dt_us: int = 10_000) -> tuple[np.ndarray, np.ndarray]:
    """A curvy planar path: (n,) utime and (n, 3) poses with large turns."""
    rng = np.random.default_rng(seed)
    utime = T0 + np.cumsum(rng.integers(dt_us // 2, 2 * dt_us, n)).astype(np.int64)
    steps = np.stack([rng.uniform(0.0, 0.02, n), rng.normal(0, 0.002, n), rng.normal(0.01, 0.02, n)], 1)
    pose = np.zeros((n, 3))
    pose[0] = (76.0, 108.0, 2.9)
    for k in range(1, n):
        pose[k] = g.compose(pose[k - 1], steps[k])
    return utime, pose


def _random_spd(rng: np.random.Generator, n: int, scale: np.ndarray) -> np.ndarray:
    a = rng.normal(size=(n, 3, 3)) * scale[None, :, None]
    return np.einsum("nij,nkj->nik", a, a) + np.diag(scale**2 * 0.1)[None]


def _frames(n: int, h: int = 6, w: int = 8) -> list[np.ndarray]:
    rng = np.random.default_rng(7)
    return [rng.integers(0, 256, (h, w, 3), dtype=np.uint8) for _ in range(n)]


def make_session(seed: int = 0, *, images: bool = True) -> Session:
    """A session holding every stream the layout can carry."""
    rng = np.random.default_rng(seed)
    utime, pose = _trajectory(200, seed)
    step = _random_spd(rng, 200, np.array([1e-3, 1e-3, 1e-4]))
    step[0] = 0.0
    odo = Odometry(utime, pose, "absolute", step, "per-step", name="odometry_100hz")
    ru = utime[::20]
    rel = g.between(pose[::20][:-1], pose[::20][1:])
    rel = np.vstack([pose[:1] * 0 + (0.01, 0.0, 0.001), rel])
    rel_odo = Odometry(
        ru,
        rel,
        "relative",
        _random_spd(rng, ru.size, np.array([1e-2, 1e-2, 1e-3])),
        "per-step",
        name="odometry_rel",
    )
    gt = PoseSeries(utime[::2], pose[::2] + rng.normal(0, 0.01, (100, 3)) * (1, 1, 0), name="groundtruth")
    nodes = utime[::50]
    node_cov = _random_spd(rng, nodes.size, np.array([0.05, 0.05, 0.01]))
    mu = utime[5::20]
    mpose = pose[5::20] + rng.normal(0, 1.0, (mu.size, 3))
    mcov = _random_spd(rng, mu.size, np.array([1.0, 2.0, 0.1]))
    mpose[1::2, 2] = np.nan
    mcov[1::2, 2, :] = np.nan
    mcov[1::2, :, 2] = np.nan
    meas = Measurements(mu, mpose, mcov)
    events = Events(
        utime[[60, 60, 150]],
        ("teleport", "teleport-featureless", "teleport"),
        pose[[59, 59, 149]],
        pose[[61, 10, 20]],
    )
    streams: dict[int, ImageStream] = {}
    if images:
        frames = _frames(ru.size)
        streams[5] = ImageStream(ru, 5, lambda i: frames[i])
        streams[1] = ImageStream(ru[:3], 1, lambda i: frames[i][::-1].copy())
    return Session(
        DATE,
        "NED",
        {"odometry_100hz": odo, "odometry_rel": rel_odo},
        gt,
        nodes,
        node_cov,
        meas,
        events,
        streams,
    )


def test_upper_triangle_index_map_is_the_spec_table() -> None:
    """formats.md §1.4: column k (1-based after utime) of the 21 holds entry (i, j) of the 6×6."""
    table = [
        [1, 2, 3, 4, 5, 6],
        [2, 7, 8, 9, 10, 11],
        [3, 8, 12, 13, 14, 15],
        [4, 9, 13, 16, 17, 18],
        [5, 10, 14, 17, 19, 20],
        [6, 11, 15, 18, 20, 21],
    ]
    m = nclt_planar.six_by_six(np.arange(1, 22, dtype=float)[None])[0]
    np.testing.assert_array_equal(m, np.array(table, dtype=float))
    assert nclt_layout.COV_COLUMNS[18] == "crh"  # the (roll, yaw) entry one third-party parser gets wrong


def test_round_trip_is_exact(tmp_path: Path) -> None:
    """docs/architecture.md: what write_session writes, read_session reads back exactly."""
    s = make_session()
    write_session(tmp_path, s)
    assert (tmp_path / f"groundtruth_{DATE}.csv").is_file()
    assert (tmp_path / "sensor_data" / DATE / "odometry_cov_100hz.csv").is_file()
    assert (tmp_path / "images" / DATE / "lb3" / "Cam5").is_dir()
    r = read_session(tmp_path, config=NcltReadConfig(cameras=()))
    assert r.name == DATE and r.world_frame == "NED"
    for name in ("odometry_100hz", "odometry_rel"):
        a, b = s.odometry[name], r.odometry[name]
        assert b.kind == a.kind and b.covariance_source == "per-step"
        np.testing.assert_array_equal(b.utime, a.utime)
        np.testing.assert_array_equal(b.pose, a.pose)
        assert a.step_covariance is not None and b.step_covariance is not None
        np.testing.assert_array_equal(b.step_covariance, a.step_covariance)
    assert r.groundtruth is not None and s.groundtruth is not None
    np.testing.assert_array_equal(r.groundtruth.pose, s.groundtruth.pose)
    np.testing.assert_array_equal(r.groundtruth_node_covariance, s.groundtruth_node_covariance)
    assert r.measurements is not None and s.measurements is not None
    np.testing.assert_array_equal(r.measurements.pose, s.measurements.pose)
    np.testing.assert_array_equal(r.measurements.covariance, s.measurements.covariance)
    assert r.events is not None and r.events.kind == s.events.kind  # type: ignore[union-attr]
    assert sorted(r.images) == [1, 5]
    for k in (1, 5):
        assert len(r.images[k]) == len(s.images[k])
        for i in range(len(s.images[k])):
            np.testing.assert_array_equal(r.images[k].load(i), s.images[k].load(i))


def test_images_are_stored_rotated_as_nclt_stores_them(tmp_path: Path) -> None:
    """formats.md §1.4 Images: upright = stored rotated 90° clockwise; the stored file is BGR TIFF."""
    s = make_session()
    write_session(tmp_path, s)
    u = int(s.images[5].utime[0])
    stored = cv2.imread(str(tmp_path / "images" / DATE / "lb3" / "Cam5" / f"{u}.tiff"), cv2.IMREAD_COLOR)
    upright = s.images[5].load(0)
    assert stored.shape == (upright.shape[1], upright.shape[0], 3)
    np.testing.assert_array_equal(np.rot90(stored, -1)[..., ::-1], upright)


def test_default_camera_is_5_and_others_are_reported(tmp_path: Path) -> None:
    write_session(tmp_path, make_session())
    r = read_session(tmp_path)
    assert sorted(r.images) == [5]
    assert any("Cam1 present, not loaded" in n for n in r.notes)


def _write(path: Path, text: str) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
    return path


def _gt_text(rows: int = 4, t0: int = T0) -> str:
    return "".join(f"{t0 + 10_000 * i},{i * 0.5},{-i * 0.25},-3.3,0.01,0.02,{0.1 * i}\n" for i in range(rows))


@pytest.mark.parametrize(
    "layout",
    [
        {"gt": "groundtruth_{d}.csv", "odo": "sensor_data/{d}/odometry_mu_100hz.csv"},  # the project's
        {
            "gt": "raw_data/{d}/ground_truth/groundtruth_{d}.csv",
            "odo": "raw_data/{d}/sensor_data/{d}/odometry_mu_100hz.csv",
        },  # bierschi
        {
            "gt": "ground_truth/groundtruth_{d}.csv",
            "odo": "sensor_data/{d}_sen/odometry_mu_100hz.csv",
        },  # PRBonn
        {"gt": "flat/groundtruth_{d}.csv", "odo": "flat/odometry_mu_100hz.csv"},  # flattened
    ],
)
def test_files_are_found_by_name_in_each_layout(tmp_path: Path, layout: dict[str, str]) -> None:
    """formats.md §1.2: downloaders lay files out differently; the reader finds them by name."""
    _write(tmp_path / layout["gt"].format(d=DATE), _gt_text())
    _write(tmp_path / layout["odo"].format(d=DATE), _gt_text(6))
    s = read_session(tmp_path)
    assert s.name == DATE
    assert len(s.odometry["odometry_100hz"]) == 6
    assert s.groundtruth is not None and len(s.groundtruth) == 4
    np.testing.assert_array_equal(s.groundtruth.pose[:, 2], 0.1 * np.arange(4))


def test_several_sessions_need_a_date(tmp_path: Path) -> None:
    for d in (DATE, "2012-01-15"):
        _write(tmp_path / f"sensor_data/{d}/odometry_mu.csv", _gt_text())
    with pytest.raises(MissingInputError, match=r"several sessions found \(2012-01-08, 2012-01-15\)"):
        read_session(tmp_path)
    assert read_session(tmp_path, "2012-01-15").name == "2012-01-15"
    with pytest.raises(MissingInputError, match="no files of session 2013-01-10"):
        read_session(tmp_path, "2013-01-10")


def test_no_odometry_is_an_error(tmp_path: Path) -> None:
    _write(tmp_path / f"groundtruth_{DATE}.csv", _gt_text())
    with pytest.raises(MissingInputError, match="has no odometry"):
        read_session(tmp_path)


def test_groundtruth_nan_rows_are_dropped_and_counted(tmp_path: Path) -> None:
    """formats.md §1.4 groundtruth: NaN rows exist and are dropped (counted in the notes); inf is an error."""
    text = f"{T0 - 2},nan,nan,nan,nan,nan,nan\n{T0 - 1},1.0,nan,0,0,0,0\n" + _gt_text()
    _write(tmp_path / f"groundtruth_{DATE}.csv", text)
    _write(tmp_path / f"sensor_data/{DATE}/odometry_mu_100hz.csv", _gt_text())
    s = read_session(tmp_path)
    assert s.groundtruth is not None and len(s.groundtruth) == 4
    assert "groundtruth: 4 rows, 2 NaN rows dropped" in s.notes
    _write(tmp_path / f"groundtruth_{DATE}.csv", _gt_text() + f"{T0 + 10**6},1.0,inf,0,0,0,0\n")
    with pytest.raises(InputFormatError, match=r"line 5: column y: expected a finite number or NaN"):
        read_session(tmp_path)


def test_planar_heading_of_tilted_rows_is_the_azimuth_of_body_x() -> None:
    """formats.md §1.3: R = Rz·Ry·Rx; θ = azimuth of the body x axis (yaw for |pitch| < π/2)."""
    rpy = np.array([[0.3, -0.2, 3.1], [0.0, 0.0, -np.pi], [0.1, 2.0, 0.5]])
    theta = nclt_planar.planar_heading(rpy[:, 0], rpy[:, 1], rpy[:, 2])
    r = Rotation.from_euler("xyz", rpy).as_matrix()
    np.testing.assert_allclose(theta, np.arctan2(r[:, 1, 0], r[:, 0, 0]), atol=1e-12)
    assert theta[0] == 3.1


def test_relative_odometry_is_composed_in_se3_never_summed(tmp_path: Path) -> None:
    """formats.md §1.4 odometry_mu.csv: compose rows as SE(3) body increments; summing is wrong."""
    rng = np.random.default_rng(3)
    n = 50
    rows = np.column_stack(
        [
            rng.uniform(0.5, 1.0, n),
            rng.normal(0, 0.05, n),
            rng.normal(0, 0.02, n),
            rng.normal(0, 0.05, n),
            rng.normal(0, 0.1, n),
            rng.normal(0, 0.3, n),
        ]
    )
    text = "".join(
        f"{T0 + 200_000 * i}," + ",".join(repr(float(v)) for v in r) + "\n" for i, r in enumerate(rows)
    )
    path = _write(tmp_path / "odometry_mu.csv", text)
    odo, notes = nclt.read_odometry_relative(path, None)
    # Independent composition with scipy: T_k = T_{k-1} ΔT_k.
    t = np.eye(4)
    planar = []
    for r in rows:
        d = np.eye(4)
        d[:3, :3] = Rotation.from_euler("xyz", r[3:]).as_matrix()
        d[:3, 3] = r[:3]
        t = t @ d
        planar.append([t[0, 3], t[1, 3], np.arctan2(t[1, 0], t[0, 0])])
    planar_arr = np.array(planar)
    composed = np.array(planar_arr[:1])
    for k in range(1, n):
        composed = np.vstack([composed, g.compose(composed[-1], odo.pose[k])])
    np.testing.assert_allclose(composed[:, :2], planar_arr[:, :2], atol=1e-9)
    np.testing.assert_allclose(g.wrap_angle(composed[:, 2] - planar_arr[:, 2]), 0, atol=1e-9)
    summed = np.cumsum(rows[:, [0, 1, 5]], axis=0)
    assert np.max(np.abs(summed[:, :2] - planar_arr[:, :2])) > 1.0
    assert odo.kind == "relative" and odo.covariance_source == "missing"
    assert any("composed in SE(3)" in note for note in notes)


def _cumulative_fixture(n: int = 300) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Poses, per-step noise on end axes, and the cumulative covariance on odometry-frame axes."""
    utime, pose = _trajectory(n, 11)
    rng = np.random.default_rng(12)
    q_end = _random_spd(rng, n, np.array([2e-3, 1e-3, 5e-4]))
    q_end[0] = 0.0
    cum = np.zeros((n, 3, 3))
    cum[0] = np.diag([1e-6, 1e-6, 1e-8])
    f = nclt_planar.propagation_jacobian(pose)
    q_world = g.covariance_body_to_world(q_end, pose[:, 2])
    for k in range(1, n):
        cum[k] = f[k - 1] @ cum[k - 1] @ f[k - 1].T + q_world[k]
    return utime, pose, q_end, cum


def test_rank_correlation_is_spearmans() -> None:
    from scipy.stats import spearmanr

    rng = np.random.default_rng(5)
    for x in (rng.normal(size=40), np.round(rng.normal(size=60), 1) + 0.01 * np.arange(60)):
        expected = spearmanr(np.arange(x.size), x).statistic
        assert nclt_planar.rank_correlation_with_index(x) == pytest.approx(expected, abs=1e-12)


def test_propagation_jacobian_is_numerically_right() -> None:
    """The Fₖ the differencing assumes: ∂(pose k in odom axes)/∂(pose k−1 in odom axes), step fixed."""
    a, b = np.array([1.0, 2.0, 0.7]), np.array([1.5, 2.6, 1.1])
    step = g.between(a, b)
    f = nclt_planar.propagation_jacobian(np.stack([a, b]))[0]
    num = np.zeros((3, 3))
    for j in range(3):
        e = np.zeros(3)
        e[j] = 1e-7
        num[:, j] = (g.compose(a + e, step) - g.compose(a - e, step)) / 2e-7
    np.testing.assert_allclose(f, num, atol=1e-6)


def _write_odometry(folder: Path, utime: np.ndarray, pose: np.ndarray, planar_cov: np.ndarray) -> None:
    s = Session(DATE, "NED", {"o": Odometry(utime, pose, "absolute", planar_cov, "per-step")})
    write_session(folder, s)


def test_cumulative_covariance_is_detected_and_differenced(tmp_path: Path) -> None:
    """formats.md §1.4 odometry_cov_100hz: presumably cumulative; never used raw as step noise."""
    utime, pose, q_end, cum = _cumulative_fixture()
    _write_odometry(tmp_path, utime, pose, cum)
    s = read_session(tmp_path)
    odo = s.odometry["odometry_100hz"]
    assert odo.covariance_source == "cumulative"
    assert any("detected cumulative" in n for n in s.notes)
    assert odo.step_covariance is not None
    np.testing.assert_array_equal(odo.step_covariance[0], 0.0)
    np.testing.assert_allclose(odo.step_covariance[1:], q_end[1:], rtol=1e-6, atol=1e-12)
    forced = read_session(tmp_path, config=NcltReadConfig(odometry_covariance="per-step"))
    assert forced.odometry["odometry_100hz"].covariance_source == "per-step"
    assert any("configured per-step" in n for n in forced.notes)


def test_per_step_covariance_is_detected_even_when_constant(tmp_path: Path) -> None:
    utime, pose, q_end, _ = _cumulative_fixture()
    const = np.broadcast_to(np.diag([1e-4, 1e-4, 1e-6]), q_end.shape).copy()
    for cov in (q_end, const):
        _write_odometry(tmp_path, utime, pose, cov)
        odo = read_session(tmp_path).odometry["odometry_100hz"]
        assert odo.covariance_source == "per-step"
        assert odo.step_covariance is not None
        np.testing.assert_array_equal(odo.step_covariance[1:], cov[1:])


def test_differenced_noise_that_is_not_psd_is_projected_and_floored(tmp_path: Path) -> None:
    utime, pose, _, cum = _cumulative_fixture()
    cum[150] = 0.99 * cum[149]  # a shrink: PSD itself, but its difference is not
    _write_odometry(tmp_path, utime, pose, cum)
    cfg = NcltReadConfig(odometry_covariance="cumulative")
    s = read_session(tmp_path, config=cfg)
    step = s.odometry["odometry_100hz"].step_covariance
    assert step is not None
    w = np.linalg.eigvalsh(step[1:])
    assert np.all(w > 0)
    assert any("projected to the nearest PSD" in n for n in s.notes)


def test_zero_and_missing_covariance(tmp_path: Path) -> None:
    utime, pose = _trajectory(20, 1)
    s = Session(DATE, "NED", {"o": Odometry(utime, pose, "absolute", None, "zero")})
    write_session(tmp_path / "a", s)
    odo = read_session(tmp_path / "a").odometry["odometry_100hz"]
    assert odo.step_covariance is None and odo.covariance_source == "zero"
    s = Session(DATE, "NED", {"o": Odometry(utime, pose, "absolute", None, "missing")})
    write_session(tmp_path / "b", s)
    r = read_session(tmp_path / "b")
    assert r.odometry["odometry_100hz"].covariance_source == "missing"
    assert any("odometry_cov_100hz.csv missing" in n for n in r.notes)


def test_missing_or_unreadable_image_is_an_error_naming_the_file(tmp_path: Path) -> None:
    write_session(tmp_path, make_session())
    s = read_session(tmp_path)
    cam = tmp_path / "images" / DATE / "lb3" / "Cam5"
    first = cam / f"{int(s.images[5].utime[0])}.tiff"
    first.unlink()
    with pytest.raises(InputFormatError, match=rf"{first.name}: cannot load the image \(missing"):
        s.images[5].load(0)
    second = cam / f"{int(s.images[5].utime[1])}.tiff"
    second.write_bytes(b"not a tiff")
    with pytest.raises(InputFormatError, match=rf"{second.name}: cannot load the image \(unreadable"):
        s.images[5].load(1)
    (cam / "notes.txt").write_text("x")
    assert any("1 files in" in n and "skipped" in n for n in read_session(tmp_path).notes)


# Bad input: each a test, each naming the file, the line and what was expected.


def _odo_dir(tmp_path: Path, mu: str, cov: str | None = None) -> Path:
    _write(tmp_path / f"sensor_data/{DATE}/odometry_mu_100hz.csv", mu)
    if cov is not None:
        _write(tmp_path / f"sensor_data/{DATE}/odometry_cov_100hz.csv", cov)
    return tmp_path


@pytest.mark.parametrize(
    ("text", "message"),
    [
        (
            f"{T0},1,2,3,4,5\n",
            r"line 1: expected 7 comma-separated fields \(utime,x,y,z,roll,pitch,yaw\), found 6",
        ),
        (_gt_text(2) + f"{T0 + 99_999},1,2,abc,4,5,6\n", r"line 3: column z: expected a number, found 'abc'"),
        (_gt_text(2) + f"{T0 + 99_999},1,nan,0,0,0,0\n", r"line 3: column y: expected a finite number"),
        (_gt_text(3) + f"{T0 + 10_000},1,2,0,0,0,0\n", r"line 4: utime goes back in time"),
        (_gt_text(3) + f"{T0 + 20_000},1,2,0,0,0,0\n", r"line 4: duplicate utime"),
        (f"{T0}.5,1,2,0,0,0,0\n", r"line 1: utime must be an integer"),
        (_gt_text(2) + "\n" + _gt_text(1, T0 + 10**6), r"line 3: empty line"),
        ("", r"empty file; expected rows of 7"),
    ],
)
def test_bad_odometry_rows(tmp_path: Path, text: str, message: str) -> None:
    _odo_dir(tmp_path, text)
    with pytest.raises(
        InputFormatError, match=r"odometry_mu_100hz\.csv, " + message if "line" in message else message
    ):
        read_session(tmp_path)


def test_binary_file_is_not_text(tmp_path: Path) -> None:
    path = tmp_path / f"sensor_data/{DATE}/odometry_mu_100hz.csv"
    path.parent.mkdir(parents=True)
    path.write_bytes(_gt_text(2).encode() + b"\xff\xfe\x00")
    with pytest.raises(
        InputFormatError, match=r"odometry_mu_100hz\.csv, line 3: not UTF-8 text \(byte 0xff\)"
    ):
        read_session(tmp_path)


def _cov_row(t: int, diag: tuple[float, float, float] = (1e-4, 1e-4, 1e-6), xy: float = 0.0) -> str:
    full = np.diag([diag[0], diag[1], 1e-12, 1e-12, 1e-12, diag[2]])
    full[0, 1] = full[1, 0] = xy
    return (
        f"{t},"
        + ",".join(repr(float(v)) for v in full[nclt_layout.TRIU6_ROWS, nclt_layout.TRIU6_COLS])
        + "\n"
    )


def test_covariance_that_is_not_psd_is_an_error(tmp_path: Path) -> None:
    cov = _cov_row(T0) + _cov_row(T0 + 10_000, xy=5e-4) + _cov_row(T0 + 20_000)
    _odo_dir(tmp_path, _gt_text(3), cov)
    with pytest.raises(
        InputFormatError, match=r"odometry_cov_100hz\.csv, line 2: planar .* not symmetric positive"
    ):
        read_session(tmp_path)
    cov = _cov_row(T0) + _cov_row(T0 + 10_000, diag=(-1e-4, 1e-4, 1e-6)) + _cov_row(T0 + 20_000)
    _odo_dir(tmp_path, _gt_text(3), cov)
    with pytest.raises(InputFormatError, match=r"line 2: planar .* not symmetric positive"):
        read_session(tmp_path)


def test_covariance_rows_must_match_the_poses(tmp_path: Path) -> None:
    _odo_dir(tmp_path, _gt_text(3), _cov_row(T0) + _cov_row(T0 + 10_000))
    with pytest.raises(InputFormatError, match=r"2 rows, but odometry_mu_100hz\.csv has 3"):
        read_session(tmp_path)
    _odo_dir(tmp_path, _gt_text(3), _cov_row(T0) + _cov_row(T0 + 10_001) + _cov_row(T0 + 20_000))
    with pytest.raises(InputFormatError, match=r"line 2: utime 1326030975736044 differs"):
        read_session(tmp_path)


def test_covariance_file_with_wrong_column_count(tmp_path: Path) -> None:
    _odo_dir(tmp_path, _gt_text(1), f"{T0}," + ",".join(["0.1"] * 20) + "\n")
    with pytest.raises(
        InputFormatError, match=r"odometry_cov_100hz\.csv, line 1: expected 22 comma-separated"
    ):
        read_session(tmp_path)


def test_missing_file_is_a_missing_input_error(tmp_path: Path) -> None:
    with pytest.raises(MissingInputError, match="ground-truth file not found"):
        nclt.read_groundtruth(tmp_path / "groundtruth_x.csv")
    with pytest.raises(MissingInputError, match="not a folder"):
        read_session(tmp_path / "nothing")
    with pytest.raises(MissingInputError, match="no NCLT session found"):
        read_session(tmp_path)


def test_writer_refuses_what_the_layout_cannot_hold(tmp_path: Path) -> None:
    utime, pose = _trajectory(5, 0)
    a = Odometry(utime, pose, "absolute")
    with pytest.raises(DataError, match="both absolute"):
        write_session(tmp_path, Session(DATE, "NED", {"a": a, "b": a}))
    with pytest.raises(DataError, match="no odometry"):
        write_session(tmp_path, Session(DATE, "NED", {}))
    with pytest.raises(DataError, match="cannot be a file name"):
        write_session(tmp_path, Session("../x", "NED", {"a": a}))
    cov = np.zeros((5, 3, 3))
    cov[2, 0, 0] = np.nan
    with pytest.raises(DataError, match="covariance of row 2 is not finite"):
        write_session(
            tmp_path, Session(DATE, "NED", {"a": Odometry(utime, pose, "absolute", cov, "per-step")})
        )
    bad = ImageStream(utime[:1], 5, lambda i: np.zeros((4, 4), np.uint8))
    with pytest.raises(DataError, match=r"must be an \(H, W, 3\) uint8"):
        write_session(tmp_path, Session(DATE, "NED", {"a": a}, images={5: bad}))


def test_any_safe_session_name_round_trips(tmp_path: Path) -> None:
    """The project's layout names folders after the session, date-shaped or not."""
    utime, pose = _trajectory(10, 4)
    write_session(tmp_path, Session("campus-a", "NED", {"o": Odometry(utime, pose, "relative")}))
    r = read_session(tmp_path)
    assert r.name == "campus-a"
    np.testing.assert_array_equal(r.odometry["odometry_rel"].pose, pose)


def test_open_source_dispatches_on_the_kind_of_path(tmp_path: Path) -> None:
    from relocalize.errors import ConfigError
    from relocalize.io.source import open_source

    write_session(tmp_path / "log", make_session(images=False))
    assert open_source(tmp_path / "log").name == DATE
    with pytest.raises(ConfigError, match="apply to MCAP files"):
        open_source(tmp_path / "log", odometry_topic="/odom")
    (tmp_path / "x.bag").write_bytes(b"")
    with pytest.raises(InputFormatError, match=r"expected an NCLT root folder or a \.mcap file"):
        open_source(tmp_path / "x.bag")
    with pytest.raises(MissingInputError, match="no such file or folder"):
        open_source(tmp_path / "none.mcap")
    (tmp_path / "x.mcap").write_bytes(b"not an mcap file")
    with pytest.raises(ConfigError, match="a session date applies to NCLT folders"):
        open_source(tmp_path / "x.mcap", DATE)
    with pytest.raises(InputFormatError):
        open_source(tmp_path / "x.mcap")


def test_differencing_model_matches_monte_carlo() -> None:
    """The model behind step_noise_from_cumulative: simulate poses_k = pose_{k−1} ∘ δ_k ∘ Exp(ε_k) with
    ε_k ~ N(0, Q_k) on the end axes; the sample covariance of the integrated pose on the odometry frame's
    axes follows Σ_k = F_k Σ_{k−1} F_kᵀ + A(θ_k)ᵀ Q_k A(θ_k), and differencing it returns Q_k."""
    rng = np.random.default_rng(21)
    n, samples = 12, 20_000
    steps = np.column_stack([np.full(n, 1.0), np.full(n, 0.1), np.linspace(0.3, -0.4, n)])
    q = _random_spd(rng, n, np.array([0.03, 0.02, 0.01]))
    q[0] = 0.0
    nominal = np.zeros((n, 3))
    for k in range(1, n):
        nominal[k] = g.compose(nominal[k - 1], steps[k])
    poses = np.zeros((samples, 3))
    sample_cov = np.zeros((n, 3, 3))
    for k in range(1, n):
        eps = rng.multivariate_normal(np.zeros(3), q[k], samples)
        poses = g.compose(g.compose(poses, steps[k]), g.expmap(eps))
        d = poses - nominal[k]
        d[:, 2] = g.wrap_angle(d[:, 2])
        sample_cov[k] = d.T @ d / samples
    cum = np.zeros((n, 3, 3))
    f = nclt_planar.propagation_jacobian(nominal)
    q_world = g.covariance_body_to_world(q, nominal[:, 2])
    for k in range(1, n):
        cum[k] = f[k - 1] @ cum[k - 1] @ f[k - 1].T + q_world[k]
    scale = np.sqrt(np.einsum("kii->ki", cum))
    np.testing.assert_allclose(
        sample_cov[1:] / scale[1:, :, None] / scale[1:, None, :],
        cum[1:] / scale[1:, :, None] / scale[1:, None, :],
        atol=0.06,
    )
    np.testing.assert_allclose(nclt_planar.step_noise_from_cumulative(nominal, cum)[1:], q[1:], atol=1e-12)


def test_a_file_found_twice_is_an_error(tmp_path: Path) -> None:
    _write(tmp_path / f"a/groundtruth_{DATE}.csv", _gt_text())
    _write(tmp_path / f"b/groundtruth_{DATE}.csv", _gt_text())
    _write(tmp_path / f"sensor_data/{DATE}/odometry_mu.csv", _gt_text())
    with pytest.raises(InputFormatError, match=r"groundtruth_2012-01-08\.csv found more than once"):
        read_session(tmp_path)


def test_measurements_beside_the_log_use_the_configured_fallback(tmp_path: Path) -> None:
    _write(tmp_path / f"sensor_data/{DATE}/odometry_mu.csv", _gt_text())
    header = "utime,x,y,theta,cxx,cxy,cxt,cyy,cyt,ctt\n"
    _write(tmp_path / f"measurements_{DATE}.csv", header + f"{T0},1,2,,,,,,,\n{T0 + 5},1,2,0.1,1,0,0,1,0,1\n")
    with pytest.raises(InputFormatError, match="no fallback covariance configured"):
        read_session(tmp_path)
    s = read_session(tmp_path, config=NcltReadConfig(measurement_fallback_sigmas=(3.0, 4.0, 0.5)))
    assert s.measurements is not None
    np.testing.assert_array_equal(s.measurements.covariance[0, :2, :2], np.diag([9.0, 16.0]))
    assert any("1 rows had an empty covariance and took the fallback" in n for n in s.notes)
