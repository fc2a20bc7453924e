"""``relocalize evaluate`` on TUM files written by the project's own writer."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from relocalize.cli import main
from relocalize.io.tum import write_tum
from relocalize.types import PoseSeries


def _write_spec_vector(tmp_path: Path) -> tuple[Path, Path]:
    i = np.arange(10, dtype=np.float64)
    utime = 1_326_000_000_000_000 + np.arange(10, dtype=np.int64) * 1_000_000
    ref = PoseSeries(utime, np.c_[i, 0.05 * i**2, np.zeros(10)], name="ref")
    est = PoseSeries(utime, np.c_[i, 0.05 * i**2 + 0.1 * i, np.radians(2.0 * i)], name="est")
    write_tum(tmp_path / "est.tum", est)
    write_tum(tmp_path / "ref.tum", ref)
    return tmp_path / "est.tum", tmp_path / "ref.tum"


def test_evaluate_cli_prints_and_writes_json(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    est, ref = _write_spec_vector(tmp_path)
    out = tmp_path / "metrics.json"
    rc = main(
        [
            "evaluate",
            str(est),
            str(ref),
            "--align",
            "se2",
            "--rpe-delta",
            "1f",
            "--rpe-delta",
            "3m",
            "--json",
            str(out),
        ]
    )
    assert rc == 0
    text = capsys.readouterr().out
    assert "ATE (APE translation)" in text and "RPE 3m translation" in text
    data = json.loads(out.read_text())
    assert data["ape_translation_m"]["rmse"] == pytest.approx(0.131557, abs=1e-6)
    assert data["rpe"]["3m"]["translation_m"]["rmse"] == pytest.approx(0.397793, abs=1e-6)
    assert data["alignment"]["method"] == "se2"


def test_evaluate_cli_reports_bad_input_in_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    est, ref = _write_spec_vector(tmp_path)
    assert main(["evaluate", str(est), str(ref), "--rpe-delta", "10x"]) == 2
    assert "10x" in capsys.readouterr().err
    assert main(["evaluate", str(tmp_path / "missing.tum"), str(ref)]) == 2
