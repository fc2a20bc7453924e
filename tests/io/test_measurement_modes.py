"""Multimodal measurements on disk: the modes file beside the measurements CSV (docs/formats.md §3.1)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from relocalize.errors import InputFormatError
from relocalize.io.csvfiles import read_measurements, write_measurements
from relocalize.io.measurement_modes import MEASUREMENT_MODES_HEADER, measurement_modes_path
from relocalize.io.nclt import NcltReadConfig, read_session, write_session
from relocalize.types import MeasurementModes, Measurements, Odometry, Session

SAMPLE = Path(__file__).resolve().parents[2] / "data" / "sample" / "measurements_2012-01-08.csv"
HEADER = ",".join(MEASUREMENT_MODES_HEADER)


def _spd(rng: np.random.Generator, n: int) -> np.ndarray:
    a = rng.normal(size=(n, 3, 3))
    return np.einsum("nij,nkj->nik", a, a) + 0.1 * np.eye(3)


def multimodal(seed: int = 0) -> Measurements:
    """Five measurements (the second position-only): three modes on the first, none on the second,
    a position-only mode and a full one on the fourth, weights summing below 1."""
    rng = np.random.default_rng(seed)
    utime = np.array([100, 250, 400, 550, 700], dtype=np.int64)
    pose = rng.normal(0, 50, (5, 3))
    cov = _spd(rng, 5)
    pose[1, 2] = np.nan
    cov[1, 2, :] = cov[1, :, 2] = np.nan
    row = np.array([0, 0, 0, 2, 3, 3, 4])
    mpose = rng.normal(0, 50, (7, 3)) + 1.0 / 3.0
    mcov = _spd(rng, 7)
    mpose[4, 2] = np.nan
    mcov[4, 2, :] = mcov[4, :, 2] = np.nan
    modes = MeasurementModes(
        row, np.array([0, 1, 2, 0, 0, 1, 0]), np.array([0.6, 0.25, 0.1, 1.0, 0.7, 0.2, 0.9]), mpose, mcov
    )
    return Measurements(utime, pose, cov, modes=modes)


def test_the_modes_file_is_named_after_the_measurements_file() -> None:
    assert measurement_modes_path("a/measurements_2012-01-08.csv") == Path(
        "a/measurement_modes_2012-01-08.csv"
    )
    assert measurement_modes_path("run/measurements.csv") == Path("run/measurements.modes.csv")
    assert measurement_modes_path("x/dsac.csv") == Path("x/dsac.modes.csv")


def test_todays_single_gaussian_file_reads_as_before_and_writes_back_byte_for_byte(tmp_path: Path) -> None:
    found = read_measurements(SAMPLE)
    assert found.measurements.modes is None and found.modes_path is None
    out = tmp_path / SAMPLE.name
    write_measurements(out, found.measurements)
    assert out.read_bytes() == SAMPLE.read_bytes()
    assert sorted(p.name for p in tmp_path.iterdir()) == [SAMPLE.name]  # no modes file


def test_modes_round_trip_exactly(tmp_path: Path) -> None:
    meas = multimodal()
    path = tmp_path / "measurements_2012-01-08.csv"
    write_measurements(path, meas)
    modes_file = tmp_path / "measurement_modes_2012-01-08.csv"
    lines = modes_file.read_text(encoding="utf-8").splitlines()
    assert lines[0] == HEADER and len(lines) == 8
    assert lines[5].split(",")[:3] == ["550", "0", "0.7"] and lines[5].split(",")[5] == ""
    found = read_measurements(path)
    assert found.modes_path == modes_file
    got, want = found.measurements.modes, meas.modes
    assert got is not None and want is not None
    for key in ("row", "mode", "weight", "pose", "covariance"):
        np.testing.assert_array_equal(getattr(got, key), getattr(want, key))
    np.testing.assert_array_equal(found.measurements.pose, meas.pose)
    np.testing.assert_array_equal(found.measurements.covariance, meas.covariance)
    assert got.count(5).tolist() == [3, 0, 1, 2, 1]
    assert any("7 modes" in note and "2 measurements with several" in note for note in found.notes)


def test_the_modes_file_can_be_ignored_and_a_modeless_write_removes_a_stale_one(tmp_path: Path) -> None:
    meas = multimodal()
    path = tmp_path / "m.csv"
    write_measurements(path, meas)
    assert (tmp_path / "m.modes.csv").is_file()
    ignored = read_measurements(path, read_modes=False)
    assert ignored.measurements.modes is None and ignored.modes_path is None
    assert any("m.modes.csv was not read" in note for note in ignored.notes)
    write_measurements(path, Measurements(meas.utime, meas.pose, meas.covariance))
    assert not (tmp_path / "m.modes.csv").exists()
    assert read_measurements(path).measurements.modes is None


def test_a_hand_written_modes_file_reads(tmp_path: Path) -> None:
    path = tmp_path / "m.csv"
    path.write_text("utime,x,y,theta,cxx,cxy,cxt,cyy,cyt,ctt\n10,0,0,0,4,0,0,4,0,0.1\n20,1,0,,4,0,,4,,\n")
    (tmp_path / "m.modes.csv").write_text(
        f"{HEADER}\n10,0,0.55,0,0,0,1,0,0,1,0,0.01\n10,1,0.4,80,5,3.1,1,0,0,1,0,0.01\n20,0,0.9,1,0,,2,0,,2,,\n"
    )
    modes = read_measurements(path).measurements.modes
    assert modes is not None
    assert modes.row.tolist() == [0, 0, 1] and modes.weight.tolist() == [0.55, 0.4, 0.9]
    assert np.isnan(modes.pose[2, 2]) and np.isnan(modes.covariance[2, 2, 2])
    np.testing.assert_array_equal(modes.covariance[1], np.diag([1.0, 1.0, 0.01]))


ROW = "10,0,0.5,0,0,0,1,0,0,1,0,0.01"


@pytest.mark.parametrize(
    ("body", "line", "message"),
    [
        (f"{ROW}\n15,0,0.5,0,0,0,1,0,0,1,0,0.01", 3, "utime 15 is the time of no measurement"),
        (f"{ROW}\n10,2,0.1,0,0,0,1,0,0,1,0,0.01", 3, "expected mode 1 of this utime, found 2"),
        ("10,1,0.5,0,0,0,1,0,0,1,0,0.01", 2, "expected mode 0 of this utime, found 1"),
        (f"{ROW}\n10,1,0.6,0,0,0,1,0,0,1,0,0.01", 3, "sum to 1.1; at most 1"),
        ("10,0,0,0,0,0,1,0,0,1,0,0.01", 2, "column weight: expected a number in (0, 1], found 0"),
        ("10,0,0.5,0,0,,1,0,0.1,1,0,", 2, "given without theta: cxt"),
        ("10,0,0.5,0,0,0,1,0,,1,,", 2, "empty: cxt,cyt,ctt"),
        ("10,0,0.5,0,0,0,0,0,0,1,0,0.01", 2, "not positive definite"),
        ("10,0,0.5,0,,0,1,0,0,1,0,0.01", 2, "x and y must be given"),
        ("20,0,0.5,0,0,0,1,0,0,1,0,0.01\n10,0,0.5,0,0,0,1,0,0,1,0,0.01", 3, "utime"),
        ("\n".join(f"20,{k},0.1,0,0,0,1,0,0,1,0,0.01" for k in range(9)), 10, "more than 8 modes"),
    ],
)
def test_a_malformed_modes_file_is_refused_naming_its_line(
    tmp_path: Path, body: str, line: int, message: str
) -> None:
    path = tmp_path / "m.csv"
    path.write_text(
        "utime,x,y,theta,cxx,cxy,cxt,cyy,cyt,ctt\n10,0,0,0,4,0,0,4,0,0.1\n20,1,0,0,4,0,0,4,0,0.1\n"
    )
    (tmp_path / "m.modes.csv").write_text(f"{HEADER}\n{body}\n")
    with pytest.raises(InputFormatError) as info:
        read_measurements(path)
    assert info.value.path.endswith("m.modes.csv") and info.value.line == line
    assert message in str(info.value)


def test_an_nclt_session_reads_the_modes_beside_its_measurements(tmp_path: Path) -> None:
    meas = multimodal()
    utime = np.arange(0, 1000, 50, dtype=np.int64)
    odo = Odometry(utime, np.zeros((utime.size, 3)), "absolute", name="odometry_100hz")
    write_session(tmp_path, Session("2012-01-08", "NED", {"odometry_100hz": odo}, measurements=meas))
    assert (tmp_path / "measurement_modes_2012-01-08.csv").is_file()
    back = read_session(tmp_path, config=NcltReadConfig(cameras=()))
    assert back.measurements is not None and back.measurements.modes is not None
    assert meas.modes is not None
    np.testing.assert_array_equal(back.measurements.modes.pose, meas.modes.pose)
    np.testing.assert_array_equal(back.measurements.modes.weight, meas.modes.weight)


def test_import_predictions_takes_another_relocalizers_modes(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from relocalize.cli import main

    pred, modes, out = tmp_path / "pred.csv", tmp_path / "pred_modes.csv", tmp_path / "meas.csv"
    pred.write_text("utime,x,y,theta\n10,1.0,2.0,0.5\n20,1.5,2.0,0.5\n30,2.0,2.0,0.5\n")
    modes.write_text(
        "utime,mode,weight,x,y,theta\n10,0,0.7,1.0,2.0,0.5\n10,1,0.2,61.0,2.0,0.5\n30,0,0.9,2,2,0.5\n"
    )
    args = ["import-predictions", str(pred), "--position-sigma", "2", "--heading-sigma", "0.1"]
    assert main([*args, "--modes", str(modes), "--out", str(out)]) == 0
    got = read_measurements(out).measurements.modes
    assert got is not None and got.row.tolist() == [0, 0, 2] and got.weight.tolist() == [0.7, 0.2, 0.9]
    np.testing.assert_allclose(got.covariance[1], np.diag([4.0, 4.0, 0.01]))
    # the project's own modes file passes through as it is
    again = tmp_path / "again.csv"
    assert main([*args, "--modes", str(tmp_path / "meas.modes.csv"), "--out", str(again)]) == 0
    assert (tmp_path / "again.modes.csv").read_bytes() == (tmp_path / "meas.modes.csv").read_bytes()
    # a mode at a time with no prediction is refused, naming the file and line
    modes.write_text("utime,mode,weight,x,y,theta\n15,0,0.7,1.0,2.0,0.5\n")
    assert main([*args, "--modes", str(modes), "--out", str(tmp_path / "bad.csv")]) == 2
    assert not (tmp_path / "bad.csv").exists()
    assert "pred_modes.csv, line 2" in capsys.readouterr().err


@pytest.mark.parametrize("encoding", ["protobuf", "json"])
def test_mcap_carries_the_modes_exactly_and_draws_each_one(tmp_path: Path, encoding: str) -> None:
    import jsonschema
    from mcap.reader import make_reader

    from relocalize.io import foxglove as fg
    from relocalize.io.mcap_format import PROJECT_SCHEMAS, SCHEMA_MEASUREMENT
    from relocalize.io.mcap_read import read_mcap
    from relocalize.io.mcap_write import write_mcap

    meas = multimodal()
    utime = np.arange(0, 1000, 50, dtype=np.int64)
    odo = Odometry(utime, np.zeros((utime.size, 3)), "absolute", name="odometry_100hz")
    session = Session("2012-01-08", "NED", {"odometry_100hz": odo}, measurements=meas)
    path = tmp_path / "s.mcap"
    write_mcap(path, session, foxglove_encoding=encoding)  # type: ignore[arg-type]
    back = read_mcap(path).measurements
    assert back is not None and back.modes is not None and meas.modes is not None
    for key in ("row", "mode", "weight", "pose", "covariance"):
        np.testing.assert_array_equal(getattr(back.modes, key), getattr(meas.modes, key))
    np.testing.assert_array_equal(back.covariance, meas.covariance)
    # measurements without modes stay without: no modes field, no modes channel
    plain = tmp_path / "plain.mcap"
    single = Measurements(meas.utime, meas.pose, meas.covariance)
    write_mcap(plain, Session("2012-01-08", "NED", {"odometry_100hz": odo}, measurements=single))
    assert read_mcap(plain).measurements.modes is None  # type: ignore[union-attr]
    with plain.open("rb") as f:
        assert "/foxglove/relocalize/measurement_modes" not in {
            c.topic
            for c in make_reader(f).get_summary().channels.values()  # type: ignore[union-attr]
        }
    if encoding != "json":
        return
    with path.open("rb") as f:
        messages = list(make_reader(f).iter_messages())
    own = [json.loads(m.data) for _, c, m in messages if c.topic == "/relocalize/measurements"]
    for row in own:
        jsonschema.validate(row, PROJECT_SCHEMAS[SCHEMA_MEASUREMENT])
    assert [len(r["modes"]) for r in own] == [3, 0, 1, 2, 1]
    drawn = [
        json.loads(m.data) for _, c, m in messages if c.topic == "/foxglove/relocalize/measurement_modes"
    ]
    assert len(drawn) == 5
    for update in drawn:
        jsonschema.validate(update, fg.SCHEMAS["foxglove.SceneUpdate"])
        assert update["deletions"][0]["type"] == 1  # the previous measurement's modes go
    assert [e["id"] for e in drawn[0]["entities"]] == ["mode_0", "mode_1", "mode_2"]
    alphas = [e["lines"][0]["color"]["a"] for e in drawn[0]["entities"]]
    assert alphas == [0.6, 0.25, fg.MODE_MIN_ALPHA]


def test_the_report_says_how_multimodal_the_measurements_were(tmp_path: Path) -> None:
    from relocalize.io.csvfiles import write_estimates
    from relocalize.report import read_replay_folder
    from relocalize.report.markdown import render_markdown
    from relocalize.types import Estimates

    meas = multimodal()
    write_measurements(tmp_path / "measurements.csv", meas)
    n = len(meas)
    track = Estimates(meas.utime, np.zeros((n, 3)), np.tile(np.eye(3), (n, 1, 1)), ("used",) * n)
    write_estimates(tmp_path / "estimates.csv", track)
    folder = read_replay_folder(tmp_path)
    assert folder.measurements is not None and folder.measurements.modes is not None
    assert not any("Several measurements files" in note for note in folder.notes)
    text = render_markdown(folder, {}, {}, None, "run")
    assert "## Measurement modes" in text
    assert "- 2 of 5 measurements (40.0 %) carried more than one mode (at most 3)" in text
    # top modes 0.6, (none: 1), 1.0, 0.7, 0.9; null components 0.05, 0, 0, 0.1, 0.1
    assert "mean weight of the top mode: 0.840" in text and "null component: 0.050" in text
    plain = tmp_path / "plain"
    write_measurements(plain / "measurements.csv", Measurements(meas.utime, meas.pose, meas.covariance))
    write_estimates(plain / "estimates.csv", track)
    assert "## Measurement modes" not in render_markdown(read_replay_folder(plain), {}, {}, None, "run")
