"""``relocalize compare``: data/sample replayed with two strategies, compared; the table's numbers are each
run's metrics.json, the figures are drawn, and what is missing or wrong is said."""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from matplotlib.image import imread

from relocalize import compare
from relocalize.cli import main
from relocalize.errors import ConfigError, InputFormatError, MissingInputError

SAMPLE = Path(__file__).resolve().parents[1] / "data" / "sample"
# What the comparison reads; the MCAP and the report are not needed (and cost most of a replay's time).
OUTPUTS = "tum,estimates,metrics"


@pytest.fixture(scope="module")
def compared(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, Path]]:
    """data/sample replayed with the gate and detect strategies, and compare run on the two folders."""
    root = tmp_path_factory.mktemp("compare")
    runs = {"A": root / "A", "B": root / "B"}
    for (_, out), strategy in zip(runs.items(), ("gate", "detect"), strict=True):
        argv = ["-q", "replay", str(SAMPLE), "--strategy", strategy, "--outputs", OUTPUTS, "--out", str(out)]
        assert main([*argv, "--no-progress"]) == 0
    assert (
        main(["-q", "compare", str(runs["A"]), str(runs["B"]), "--out", str(root / "C"), "--dpi", "80"]) == 0
    )
    return root / "C", runs


def _metrics(run: Path) -> dict[str, Any]:
    return json.loads((run / "metrics.json").read_text(encoding="utf-8"))


def _row(text: str, first_cell: str) -> list[str]:
    for line in text.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if cells[0] == first_cell:
            return cells
    raise AssertionError(f"no table row {first_cell!r}")


def test_table_numbers_are_each_runs_metrics(compared: tuple[Path, dict[str, Path]]) -> None:
    out, runs = compared
    rows = compare.read_comparison_csv(out / "compare.csv")
    assert [r["label"] for r in rows] == ["A", "B"]  # the folders' names
    md = (out / "compare.md").read_text(encoding="utf-8")
    assert _row(md, "metric")[1:] == ["A", "B"]
    for k, (label, run) in enumerate(runs.items()):
        m = _metrics(run)
        online, smoothed = m["trajectories"]["online"], m["trajectories"]["smoothed"]
        expected = {
            "ate_online_rmse_m": online["ate"]["translation_m"]["rmse"],
            "ate_smoothed_rmse_m": smoothed["ate"]["translation_m"]["rmse"],
            "ate_heading_online_rmse_rad": online["ate"]["heading_rad"]["rmse"],
            "rpe_online_rmse_m": online["rpe"]["translation_m"]["rmse"],
            "rpe_smoothed_rmse_m": smoothed["rpe"]["translation_m"]["rmse"],
            "rpe_heading_smoothed_rmse_rad": smoothed["rpe"]["heading_rad"]["rmse"],
            "anees_online": m["consistency"]["nees"]["mean"],
            "nees_online_inside_95": m["consistency"]["nees"]["fraction_inside_95"],
            **{key: m["counts"][key] for key in ("frames", "used", "down_weighted", "rejected", "missing")},
            "kidnap": m["counts"]["kidnaps_declared"],
        }
        for key, value in expected.items():
            assert rows[k][key] == value, (label, key)  # bit for bit
        assert rows[k] == {"label": label, "folder": str(run), **compare.run_values(m)}
        # The markdown shows the same numbers, rounded; headings in degrees.
        column = k + 1
        ate = float(_row(md, "ATE RMSE, online [m]")[column])
        assert ate == pytest.approx(expected["ate_online_rmse_m"], abs=5e-4)
        heading = float(_row(md, "RPE heading RMSE per frame, smoothed [deg]")[column])
        assert heading == pytest.approx(np.degrees(expected["rpe_heading_smoothed_rmse_rad"]), abs=5e-4)
        assert float(_row(md, "ANEES, online (mean NEES)")[column]) == pytest.approx(
            expected["anees_online"], rel=1e-3
        )
        for key, cell in (("used", "used"), ("rejected", "rejected"), ("down_weighted", "down-weighted")):
            assert _row(md, cell)[column] == str(expected[key])
        assert _row(md, "kidnap (declared)")[column] == str(expected["kidnap"])
    # The two strategies differ where they should: detection re-localizes after the sample's teleport.
    assert rows[1]["kidnap"] >= 1 and rows[0]["kidnap"] == 0  # type: ignore[operator]
    assert rows[1]["ate_online_rmse_m"] < rows[0]["ate_online_rmse_m"]  # type: ignore[operator]
    assert "| A | " in md and "| gate |" in md and "| detect |" in md


def test_figures_are_drawn_and_embedded(compared: tuple[Path, dict[str, Path]]) -> None:
    out, _ = compared
    md = (out / "compare.md").read_text(encoding="utf-8")
    for key, name in compare.FIGURE_NAMES.items():
        png = out / name
        data = png.read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n", name
        assert len(data) > 10_000, name  # a drawn figure, not an empty canvas
        pixels = imread(png)[..., :3]
        # Lines of several colours on white: far from a uniform image.
        assert float(np.std(pixels)) > 0.05 and len(np.unique(pixels.reshape(-1, 3), axis=0)) > 50, name
        assert f"![{key}]({name})" in md


def test_a_missing_metric_shows_a_dash(compared: tuple[Path, dict[str, Path]], tmp_path: Path) -> None:
    _, runs = compared
    partial = tmp_path / "partial"
    shutil.copytree(runs["A"], partial)
    m = _metrics(partial)
    del m["consistency"]["nees"]
    del m["trajectories"]["smoothed"]["rpe"]
    (partial / "metrics.json").write_text(json.dumps(m), encoding="utf-8")
    path = compare.write_comparison([partial, runs["B"]], tmp_path / "out", labels=["no NEES", "B"], dpi=40)
    md = path.read_text(encoding="utf-8")
    assert _row(md, "ANEES, online (mean NEES)")[1:3][0] == compare.MISSING
    assert _row(md, "RPE RMSE per frame, smoothed [m]")[1] == compare.MISSING
    assert _row(md, "RPE RMSE per frame, smoothed [m]")[2] != compare.MISSING
    assert _row(md, "ATE RMSE, smoothed [m]")[1] != compare.MISSING
    rows = compare.read_comparison_csv(tmp_path / "out" / "compare.csv")
    assert rows[0]["label"] == "no NEES" and rows[0]["anees_online"] is None and rows[0]["nees_dof"] is None
    assert rows[1]["anees_online"] == _metrics(runs["B"])["consistency"]["nees"]["mean"]


def test_a_folder_that_is_not_a_replay_output_is_named(
    compared: tuple[Path, dict[str, Path]], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    _, runs = compared
    stray = tmp_path / "notes"
    stray.mkdir()
    (stray / "readme.txt").write_text("not a run\n")
    rc = main(["compare", str(runs["A"]), str(stray), "--out", str(tmp_path / "out")])
    assert rc == 2
    err = capsys.readouterr().err.strip()
    assert err == f"relocalize compare: error: {stray}: not a replay's output folder (no metrics.json; " + (
        "relocalize replay --out writes one unless --outputs leaves metrics out)"
    )
    assert not (tmp_path / "out" / "compare.md").exists()
    with pytest.raises(MissingInputError, match="no such folder"):
        compare.write_comparison([tmp_path / "absent"], tmp_path / "out")
    (stray / "metrics.json").write_text(json.dumps({"schema": "relocalize.kidnap/1"}))
    with pytest.raises(InputFormatError, match="expected a replay's metrics") as info:
        compare.write_comparison([stray], tmp_path / "out")
    assert str(info.value).startswith(str(stray / "metrics.json"))


def test_labels_must_match_and_be_distinct(compared: tuple[Path, dict[str, Path]], tmp_path: Path) -> None:
    _, runs = compared
    with pytest.raises(ConfigError, match="1 labels for 2 run folders"):
        compare.write_comparison([runs["A"], runs["B"]], tmp_path, labels=["only"])
    with pytest.raises(ConfigError, match="two runs are labelled 'A'"):
        compare.write_comparison([runs["A"], runs["A"]], tmp_path)


def test_out_that_is_a_file_is_refused(compared: tuple[Path, dict[str, Path]], tmp_path: Path) -> None:
    _, runs = compared
    (tmp_path / "taken").write_text("x")
    with pytest.raises(ConfigError, match="a file, not a folder"):
        compare.write_comparison([runs["A"]], tmp_path / "taken")
