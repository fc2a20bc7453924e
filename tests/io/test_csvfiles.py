"""The project's CSV files (docs/architecture.md; docs/formats.md): exact round trips, clear errors."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from relocalize.errors import ConfigError, DataError, InputFormatError, MissingInputError
from relocalize.io.csvfiles import (
    ESTIMATES_HEADER,
    MEASUREMENTS_HEADER,
    read_estimates,
    read_events,
    read_measurements,
    read_predictions_csv,
    write_estimates,
    write_events,
    write_measurements,
)
from relocalize.types import Estimates, Events, Measurements

T0 = 1_326_031_107_675_146
HEADER = ",".join(MEASUREMENTS_HEADER) + "\n"


def _spd(rng: np.random.Generator, n: int) -> np.ndarray:
    a = rng.normal(size=(n, 3, 3))
    return np.einsum("nij,nkj->nik", a, a) + 0.1 * np.eye(3)


def _measurements(n: int = 30, seed: int = 0) -> Measurements:
    rng = np.random.default_rng(seed)
    utime = T0 + np.cumsum(rng.integers(1, 10**6, n)).astype(np.int64)
    pose = np.column_stack([rng.normal(0, 100, n), rng.normal(0, 100, n), rng.uniform(-np.pi, np.pi, n)])
    cov = _spd(rng, n)
    pose[::3, 2] = np.nan
    cov[::3, 2, :] = np.nan
    cov[::3, :, 2] = np.nan
    return Measurements(utime, pose, cov)


def test_measurements_round_trip_exact(tmp_path: Path) -> None:
    m = _measurements()
    write_measurements(tmp_path / "m.csv", m)
    r = read_measurements(tmp_path / "m.csv")
    np.testing.assert_array_equal(r.measurements.utime, m.utime)
    np.testing.assert_array_equal(r.measurements.pose, m.pose)
    np.testing.assert_array_equal(r.measurements.covariance, m.covariance)
    assert r.fallback_rows == 0 and r.position_only_rows == 10
    lines = (tmp_path / "m.csv").read_text().splitlines()
    assert lines[0] == "utime,x,y,theta,cxx,cxy,cxt,cyy,cyt,ctt"
    f = lines[1].split(",")
    assert f[3] == f[6] == f[8] == f[9] == ""  # position-only: theta, cxt, cyt, ctt empty


def test_empty_covariance_takes_the_fallback_and_is_counted(tmp_path: Path) -> None:
    (tmp_path / "m.csv").write_text(
        HEADER + f"{T0},1,2,0.5,,,,,,\n{T0 + 1},3,4,,,,,,,\n{T0 + 2},1,2,,1,0,,1,,\n"
    )
    fallback = np.diag([4.0, 9.0, 0.01])
    r = read_measurements(tmp_path / "m.csv", fallback_covariance=fallback)
    assert r.fallback_rows == 2
    np.testing.assert_array_equal(r.measurements.covariance[0], fallback)
    np.testing.assert_array_equal(r.measurements.covariance[1, :2, :2], fallback[:2, :2])
    assert np.isnan(r.measurements.covariance[1, 2]).all()
    np.testing.assert_array_equal(r.measurements.covariance[2, :2, :2], np.eye(2))
    assert any("2 rows had an empty covariance" in n for n in r.notes)
    with pytest.raises(InputFormatError, match="line 2: empty covariance fields and no fallback"):
        read_measurements(tmp_path / "m.csv")


@pytest.mark.parametrize(
    ("row", "message"),
    [
        (f"{T0},1,2,0.5,1,0,0,1,0\n", r"line 2: expected 10 comma-separated fields"),
        (f"{T0},1,2,0.5,1,0,0,1,0,x\n", r"line 2: column ctt: expected a number, found 'x'"),
        (f"{T0},1,inf,0.5,1,0,0,1,0,1\n", r"line 2: column y: expected a finite number"),
        (f"{T0},1,,0.5,1,0,0,1,0,1\n", r"line 2: x and y must be given"),
        (f"{T0},1,2,0.5,1,,0,1,0,1\n", r"line 2: covariance: fields cxx,cxy,cyy must be all given"),
        (f"{T0},1,2,0.5,1,0,0,1,0,\n", r"line 2: covariance of a full-pose row"),
        (
            f"{T0},1,2,,1,0,0,1,0,1\n",
            r"line 2: position-only row \(theta empty\) must leave cxt,cyt,ctt empty",
        ),
        (f"{T0},1,2,0.5,1,2,0,1,0,1\n", r"line 2: covariance is not symmetric positive semi-definite"),
        (f"{T0},1,2,,1,2,,1,,\n", r"line 2: position covariance is not symmetric positive semi-definite"),
        (f"{T0},1,2,0.5,1,0,0,1,0,1\n{T0},1,2,0.5,1,0,0,1,0,1\n", r"line 3: duplicate utime"),
        (f"{T0},1,2,0.5,1,0,0,1,0,1\n{T0 - 5},1,2,0.5,1,0,0,1,0,1\n", r"line 3: utime goes back in time"),
        (f"{T0}.0,1,2,0.5,1,0,0,1,0,1\n", r"line 2: column utime: expected an integer"),
    ],
)
def test_bad_measurement_rows(tmp_path: Path, row: str, message: str) -> None:
    (tmp_path / "m.csv").write_text(HEADER + row)
    with pytest.raises(InputFormatError, match=r"m\.csv, " + message):
        read_measurements(tmp_path / "m.csv", fallback_covariance=np.eye(3))


def test_header_empty_and_missing_files(tmp_path: Path) -> None:
    (tmp_path / "m.csv").write_text("utime,x,y\n")
    with pytest.raises(InputFormatError, match="line 1: expected the header 'utime,x,y,theta,"):
        read_measurements(tmp_path / "m.csv")
    (tmp_path / "m.csv").write_text("")
    with pytest.raises(InputFormatError, match="line 1: empty file; expected the header"):
        read_measurements(tmp_path / "m.csv")
    with pytest.raises(MissingInputError, match="measurements file not found"):
        read_measurements(tmp_path / "none.csv")
    (tmp_path / "m.csv").write_text(HEADER)
    assert len(read_measurements(tmp_path / "m.csv").measurements) == 0


def test_estimates_round_trip_exact_with_missing_rows(tmp_path: Path) -> None:
    rng = np.random.default_rng(1)
    n = 12
    utime = T0 + np.arange(n, dtype=np.int64) * 200_000
    pose = rng.normal(size=(n, 3))
    cov = _spd(rng, n)
    pose[:3] = np.nan
    cov[:3] = np.nan
    status = ("missing", "rejected", "kidnap", *(["used"] * 7), "down-weighted", "used")
    e = Estimates(utime, pose, cov, status)
    write_estimates(tmp_path / "e.csv", e)
    r = read_estimates(tmp_path / "e.csv")
    np.testing.assert_array_equal(r.utime, e.utime)
    np.testing.assert_array_equal(r.pose, e.pose)
    np.testing.assert_array_equal(r.covariance, e.covariance)
    assert r.status == status
    assert (tmp_path / "e.csv").read_text().splitlines()[1] == f"{T0},,,,,,,,,,missing"


@pytest.mark.parametrize(
    ("row", "message"),
    [
        (f"{T0},1,2,3,1,0,0,1,0,1,fine\n", r"line 2: column status: expected one of used,"),
        (f"{T0},1,,3,1,0,0,1,0,1,used\n", r"line 2: pose: fields x,y,theta must be all given"),
        (f"{T0},,,,1,0,0,1,0,1,missing\n", r"line 2: a covariance is given on a row without an estimate"),
        (f"{T0},1,2,3,-1,0,0,1,0,1,used\n", r"line 2: covariance is not symmetric positive semi-definite"),
    ],
)
def test_bad_estimate_rows(tmp_path: Path, row: str, message: str) -> None:
    (tmp_path / "e.csv").write_text(",".join(ESTIMATES_HEADER) + "\n" + row)
    with pytest.raises(InputFormatError, match=message):
        read_estimates(tmp_path / "e.csv")


def test_events_round_trip_exact(tmp_path: Path) -> None:
    rng = np.random.default_rng(2)
    ev = Events(
        np.array([T0, T0, T0 + 5], np.int64),
        ("teleport", "teleport-featureless", "teleport"),
        rng.normal(size=(3, 3)),
        rng.normal(size=(3, 3)),
    )
    write_events(tmp_path / "ev.csv", ev)
    r = read_events(tmp_path / "ev.csv")
    np.testing.assert_array_equal(r.utime, ev.utime)
    assert r.kind == ev.kind
    np.testing.assert_array_equal(r.pose_from, ev.pose_from)
    np.testing.assert_array_equal(r.pose_to, ev.pose_to)
    header = "utime,kind,x_from,y_from,theta_from,x_to,y_to,theta_to\n"
    (tmp_path / "ev.csv").write_text(header + f"{T0},teleport,1,2,3,4,5,6\n{T0 - 1},teleport,1,2,3,4,5,6\n")
    with pytest.raises(InputFormatError, match="line 3: utime goes back in time"):
        read_events(tmp_path / "ev.csv")
    (tmp_path / "ev.csv").write_text(header + f"{T0}, ,1,2,3,4,5,6\n")
    with pytest.raises(InputFormatError, match="line 2: column kind"):
        read_events(tmp_path / "ev.csv")


def test_predictions_csv(tmp_path: Path) -> None:
    (tmp_path / "p.csv").write_text(f"utime,x,y\n{T0},1.5,-2.5\n{T0 + 1},3,4\n")
    m = read_predictions_csv(tmp_path / "p.csv", position_sigma_m=2.0)
    assert not m.has_heading.any()
    np.testing.assert_array_equal(m.pose[:, :2], [[1.5, -2.5], [3.0, 4.0]])
    np.testing.assert_array_equal(m.covariance[0, :2, :2], np.diag([4.0, 4.0]))
    (tmp_path / "q.csv").write_text(f"{T0},1.5,-2.5,0.25\n")
    with pytest.raises(ConfigError, match="give heading_sigma_rad"):
        read_predictions_csv(tmp_path / "q.csv", position_sigma_m=2.0)
    m = read_predictions_csv(tmp_path / "q.csv", position_sigma_m=2.0, heading_sigma_rad=0.1)
    assert m.pose[0, 2] == 0.25 and m.covariance[0, 2, 2] == pytest.approx(0.01)
    (tmp_path / "p.csv").write_text(f"utime,x,y\n{T0},1.5\n")
    with pytest.raises(InputFormatError, match=r"p\.csv, line 2: expected 3 fields"):
        read_predictions_csv(tmp_path / "p.csv", position_sigma_m=2.0)
    with pytest.raises(ConfigError, match="position_sigma_m must be positive"):
        read_predictions_csv(tmp_path / "p.csv", position_sigma_m=0.0)


@pytest.mark.parametrize(
    ("row", "message"),
    [
        (f"{T0},1e300,2,0.5,1,0,0,1,0,1\n", r"line 2: column x: 1e\+300 m is beyond ±1e\+08 m"),
        (f"{T0},1,-2e8,,1,0,,1,,\n", r"line 2: column y: -2e\+08 m is beyond ±1e\+08 m"),
    ],
)
def test_a_coordinate_beyond_the_plausible_bound_is_refused(tmp_path: Path, row: str, message: str) -> None:
    # 1e300 once survived reading and dropped its frame from the error statistics (its square overflows).
    ok = f"{T0 - 10},1,2,0.5,1,0,0,1,0,1\n"
    (tmp_path / "m.csv").write_text(HEADER + ok + row)
    with pytest.raises(InputFormatError, match=r"m\.csv, " + message.replace("line 2", "line 3")):
        read_measurements(tmp_path / "m.csv")
    # 9.9e7 m (beyond any UTM northing) is still a position.
    (tmp_path / "m.csv").write_text(HEADER + f"{T0},9.9e7,-9.9e7,0.5,1,0,0,1,0,1\n")
    assert read_measurements(tmp_path / "m.csv").measurements.pose[0, 0] == 9.9e7


def test_measurements_type_refuses_a_coordinate_beyond_the_bound() -> None:
    cov = np.eye(3)[None]
    with pytest.raises(DataError, match=r"position of row 0 \(1e\+300, 2\) is beyond ±1e\+08 m"):
        Measurements(np.array([T0]), np.array([[1e300, 2.0, 0.0]]), cov)


@pytest.mark.parametrize("variance", ["0", "-0.0", "1e-300"])
@pytest.mark.parametrize("position_only", [False, True])
def test_a_zero_or_vanishing_covariance_is_refused_naming_line_and_value(
    tmp_path: Path, variance: str, position_only: bool
) -> None:
    # Such a row was read as it is; the back end then floored it to σ = 1 µm without a word.
    v = variance
    bad = f"{T0},1,2,,{v},0,,{v},,\n" if position_only else f"{T0},1,2,0.5,{v},0,0,{v},0,{v}\n"
    (tmp_path / "m.csv").write_text(HEADER + f"{T0 - 10},1,2,0.5,1,0,0,1,0,1\n" + bad)
    shown = {"0": "0", "-0.0": "-0", "1e-300": "1e-300"}[v]
    diagonal = ",".join([shown] * (2 if position_only else 3))
    with pytest.raises(
        InputFormatError,
        match=rf"m\.csv, line 3: covariance is not positive definite: smallest eigenvalue {shown} is "
        rf"below 1e-12 .*= {diagonal}\); give the row its real covariance, or leave its covariance "
        "fields empty",
    ):
        read_measurements(tmp_path / "m.csv")


def test_a_zero_heading_variance_alone_is_refused(tmp_path: Path) -> None:
    (tmp_path / "m.csv").write_text(HEADER + f"{T0},1,2,0.5,4,0,0,4,0,0\n")
    with pytest.raises(InputFormatError, match=r"line 2: covariance is not positive definite.*4,4,0"):
        read_measurements(tmp_path / "m.csv")
    (tmp_path / "m.csv").write_text(HEADER + f"{T0},1,2,0.5,4,0,0,4,0,1e-12\n")  # σθ = 1 µrad: accepted
    assert read_measurements(tmp_path / "m.csv").measurements.covariance[0, 2, 2] == 1e-12


def test_a_zero_fallback_covariance_is_refused(tmp_path: Path) -> None:
    (tmp_path / "m.csv").write_text(HEADER + f"{T0},1,2,,,,,,,\n")
    with pytest.raises(ConfigError, match="fallback covariance: its 3×3 is not positive definite"):
        read_measurements(tmp_path / "m.csv", fallback_covariance=np.diag([1.0, 1.0, 0.0]))
    with pytest.raises(ConfigError, match="fallback covariance: its position block is not positive"):
        read_measurements(tmp_path / "m.csv", fallback_covariance=np.diag([0.0, 0.0, 0.0]))


@pytest.mark.parametrize(("sigma", "shown"), [(1e-300, "1e-300"), (1e200, r"1e\+200"), (0.0, r"0\.0")])
def test_prediction_sigmas_out_of_range_are_refused(tmp_path: Path, sigma: float, shown: str) -> None:
    # 1e-300 squared to a zero covariance; 1e200 raised OverflowError.
    (tmp_path / "p.csv").write_text(f"utime,x,y,theta\n{T0},1,2,0.5\n")
    with pytest.raises(ConfigError, match=rf"position_sigma_m must be positive.*got {shown}"):
        read_predictions_csv(tmp_path / "p.csv", position_sigma_m=sigma, heading_sigma_rad=0.1)
    with pytest.raises(ConfigError, match=rf"heading_sigma_rad must be positive.*rad, got {shown}"):
        read_predictions_csv(tmp_path / "p.csv", position_sigma_m=1.0, heading_sigma_rad=sigma)


def test_prediction_coordinate_beyond_the_bound_is_refused(tmp_path: Path) -> None:
    (tmp_path / "p.csv").write_text(f"{T0},1,2\n{T0 + 5},3,1e300\n")
    with pytest.raises(InputFormatError, match=r"p\.csv, line 2: column y: 1e\+300 m is beyond"):
        read_predictions_csv(tmp_path / "p.csv", position_sigma_m=1.0)
