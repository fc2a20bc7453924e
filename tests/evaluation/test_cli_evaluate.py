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


# --------------------------------------------------------------------------------------------------------
# KITTI files: the numbers are evo's (`evo_ape kitti REF EST --project_to_plane xz [-a]`), computed here
# with evo's Python API on the fixture KITTI_00_gt.txt and a perturbed copy written in KITTI form.


def _kitti_pair(fixtures: Path, tmp_path: Path) -> tuple[Path, Path]:
    from relocalize.io.kitti import read_kitti, write_kitti

    times = fixtures / "KITTI_00_gt_times.txt"
    gt = read_kitti(fixtures / "KITTI_00_gt.txt", times=times)
    rng = np.random.default_rng(18)
    drift = np.cumsum(rng.normal(0.0, 0.02, (len(gt), 3)), axis=0) * [1.0, 1.0, 0.01]
    write_kitti(tmp_path / "est.txt", PoseSeries(gt.utime, gt.pose + drift, name="est"))
    write_kitti(tmp_path / "gt_planar.txt", gt)
    return tmp_path / "est.txt", times


def _evo_ape(
    ref_path: Path, est_path: Path, times: Path, *, align: bool, project_first: bool, angle: bool
) -> dict[str, float]:
    from evo.core import metrics
    from evo.core.trajectory import Plane, PoseTrajectory3D
    from evo.tools import file_interface

    stamps = np.loadtxt(times)
    ref, est = (
        PoseTrajectory3D(poses_se3=file_interface.read_kitti_poses_file(str(p)).poses_se3, timestamps=stamps)
        for p in (ref_path, est_path)
    )
    if project_first:
        ref.project(Plane.XZ)
        est.project(Plane.XZ)
    if align:
        est.align(ref)
    relation = metrics.PoseRelation.rotation_angle_deg if angle else metrics.PoseRelation.translation_part
    if not project_first and not angle:
        ref.project(Plane.XZ)  # evo_ape's order: align in 3-D, then project
        est.project(Plane.XZ)
    ape = metrics.APE(relation)
    ape.process_data((ref, est))
    return ape.get_all_statistics()


def _ours(tmp_path: Path, est: Path, ref: Path, times: Path, align: str) -> dict[str, dict[str, float]]:
    out = tmp_path / f"ours_{ref.stem}_{align}.json"
    assert (
        main(
            [
                "evaluate",
                str(est),
                str(ref),
                "--times",
                str(times),
                "--align",
                align,
                "--rpe-delta",
                "1f",
                "--json",
                str(out),
            ]
        )
        == 0
    )
    return json.loads(out.read_text())


@pytest.mark.parametrize("align", [False, True])
def test_evaluate_kitti_equals_evo_on_the_fixture(shared_fixtures: Path, tmp_path: Path, align: bool) -> None:
    est, times = _kitti_pair(shared_fixtures, tmp_path)
    ref = shared_fixtures / "KITTI_00_gt.txt"
    ours = _ours(tmp_path, est, ref, times, "se2" if align else "none")
    assert ours["n_associated"] == 4541
    # The ground truth is not level (height and tilt): the planar pose is its x-z projection, as evo's
    # --project_to_plane xz. Unaligned, the ATE is evo's; aligned, it is evo's with the projection done
    # before the alignment (evo_ape aligns in 3-D first, so it fits the height too: see docs/formats.md).
    want = _evo_ape(ref, est, times, align=align, project_first=True, angle=False)
    for key in ("rmse", "mean", "median", "std", "min", "max"):
        assert ours["ape_translation_m"][key] == pytest.approx(want[key], rel=1e-9, abs=1e-9), key
    if not align:
        assert want == _evo_ape(ref, est, times, align=False, project_first=False, angle=False)


@pytest.mark.parametrize("align", [False, True])
def test_evaluate_kitti_equals_evo_ape_on_a_level_reference(
    shared_fixtures: Path, tmp_path: Path, align: bool
) -> None:
    est, times = _kitti_pair(shared_fixtures, tmp_path)
    ref = tmp_path / "gt_planar.txt"
    ours = _ours(tmp_path, est, ref, times, "se2" if align else "none")
    # Level files: evo_ape kitti REF EST --project_to_plane xz [-a], in its own order, gives our ATE ...
    want = _evo_ape(ref, est, times, align=align, project_first=False, angle=False)
    for key in ("rmse", "mean", "median", "max"):
        assert ours["ape_translation_m"][key] == pytest.approx(want[key], rel=1e-9, abs=1e-9), key
    # ... and its rotation angle (unprojected: both trajectories rotate about y only) our heading error.
    angle = _evo_ape(ref, est, times, align=align, project_first=False, angle=True)
    for key in ("rmse", "mean", "max"):
        assert ours["ape_heading_deg"][key] == pytest.approx(angle[key], rel=1e-9, abs=1e-9), key


def test_evaluate_kitti_input_errors(
    shared_fixtures: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    est, times = _kitti_pair(shared_fixtures, tmp_path)
    assert main(["evaluate", str(est), str(shared_fixtures / "KITTI_00_gt.txt")]) == 2
    assert "a KITTI pose file has no times; give its times file (--times FILE" in capsys.readouterr().err
    # The estimate in TUM form against the KITTI reference: each file read in its own format.
    from relocalize.io.kitti import read_kitti

    write_tum(tmp_path / "est.tum", read_kitti(est, times=times))
    assert (
        main(
            [
                "evaluate",
                str(tmp_path / "est.tum"),
                str(shared_fixtures / "KITTI_00_gt.txt"),
                "--times",
                str(times),
            ]
        )
        == 0
    )
    capsys.readouterr()
    tum_est, tum_ref = _write_spec_vector(tmp_path)
    assert main(["evaluate", str(tum_est), str(tum_ref), "--times", str(times)]) == 2
    assert "--times and --period apply to KITTI files" in capsys.readouterr().err
    assert main(["evaluate", str(est), str(tum_ref), "--format", "kitti", "--period", "0.1"]) == 2
    assert "expected 12 numbers" in capsys.readouterr().err
