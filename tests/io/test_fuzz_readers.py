"""Whatever bytes a file holds, the readers raise nothing but the project's errors (or read it)."""

from __future__ import annotations

import contextlib
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from relocalize.errors import RelocalizeError
from relocalize.io import csvfiles, nclt, tum

FUZZ = settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])

# Text built from the characters these files are made of, so that many examples get past the first check.
CSV_TEXT = st.text(alphabet="0123456789.,-+eEnaif \n#", max_size=300)
HEADERS = (
    ",".join(csvfiles.MEASUREMENTS_HEADER) + "\n",
    ",".join(csvfiles.ESTIMATES_HEADER) + "\n",
    ",".join(csvfiles.EVENTS_HEADER) + "\n",
    "utime,x,y\n",
    "",
)
ROW = st.lists(
    st.one_of(
        st.sampled_from(["", "nan", "inf", "1e308", "-0", "used", "teleport"]),
        st.floats().map(repr),
        st.integers(-(2**62), 2**62).map(str),
    ),
    min_size=1,
    max_size=12,
).map(",".join)
ROWS = st.lists(ROW, max_size=6).map(lambda rows: "".join(r + "\n" for r in rows))
CONTENT = st.one_of(
    st.binary(max_size=300),
    CSV_TEXT.map(str.encode),
    st.tuples(st.sampled_from(HEADERS), ROWS).map(lambda t: (t[0] + t[1]).encode()),
)


def _readers() -> dict[str, Callable[[Path], Any]]:
    def odo100(p: Path) -> Any:
        return nclt.read_odometry_100hz(p, p)

    def odorel(p: Path) -> Any:
        return nclt.read_odometry_relative(p, p)

    def measurements(p: Path) -> Any:
        return csvfiles.read_measurements(p, fallback_covariance=np.eye(3))

    def predictions(p: Path) -> Any:
        return csvfiles.read_predictions_csv(p, position_sigma_m=1.0, heading_sigma_rad=0.1)

    return {
        "groundtruth": nclt.read_groundtruth,
        "groundtruth_cov": nclt.read_groundtruth_covariance,
        "odometry_100hz": odo100,
        "odometry_rel": odorel,
        "tum": tum.read_tum,
        "measurements": measurements,
        "estimates": csvfiles.read_estimates,
        "events": csvfiles.read_events,
        "predictions": predictions,
    }


def _only_project_errors(reader: Callable[[Path], Any], data: bytes) -> None:
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "f.csv"
        path.write_bytes(data)
        with contextlib.suppress(RelocalizeError):
            reader(path)


@pytest.mark.parametrize("name", sorted(_readers()))
@FUZZ
@given(data=CONTENT)
def test_readers_raise_only_project_errors(name: str, data: bytes) -> None:
    _only_project_errors(_readers()[name], data)


@FUZZ
@given(
    data=CONTENT,
    filename=st.sampled_from(
        [
            "groundtruth_2012-01-08.csv",
            "cov_2012-01-08.csv",
            "measurements_2012-01-08.csv",
            "events_2012-01-08.csv",
        ]
    ),
)
def test_session_reader_raises_only_project_errors(data: bytes, filename: str) -> None:
    with tempfile.TemporaryDirectory() as d:
        root = Path(d)
        odo = root / "sensor_data" / "2012-01-08" / "odometry_mu.csv"
        odo.parent.mkdir(parents=True)
        odo.write_text("1326030975726043,0.1,0,0,0,0,0.01\n1326030975926025,0.1,0,0,0,0,0.02\n")
        (root / filename).write_bytes(data)
        with contextlib.suppress(RelocalizeError):
            nclt.read_session(root)


@FUZZ
@given(data=CONTENT)
def test_odometry_with_valid_poses_and_fuzzed_covariance(data: bytes) -> None:
    with tempfile.TemporaryDirectory() as d:
        mu = Path(d) / "mu.csv"
        mu.write_text("".join(f"{10 + i},{0.1 * i},0,0,0,0,{0.01 * i}\n" for i in range(4)))
        cov = Path(d) / "cov.csv"
        cov.write_bytes(data)
        with contextlib.suppress(RelocalizeError):
            nclt.read_odometry_100hz(mu, cov)
