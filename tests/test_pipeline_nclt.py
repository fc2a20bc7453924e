"""pipelines/nclt.py: the PoseNet++ study, end to end on a tiny synthetic root written in the NCLT layout
under PoseNet++'s dates, and its parts (arguments, area, table formatting) on their own."""

from __future__ import annotations

import json
import math
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from _pipelines import load_pipeline

from relocalize.errors import ConfigError
from relocalize.io.csvfiles import read_measurements
from relocalize.io.nclt import read_session
from relocalize.types import interpolate_poses

DATES = ("2012-01-08", "2012-03-17", "2012-10-28", "2012-11-04", "2012-03-31")
TINY = [
    "image_short_side_px=16",
    "crop_px=[16, 64]",
    "regressor.model.width=8",
    "regressor.model.feature_dim=32",
    "regressor.model.mc_samples=8",
    "regressor.train.batch_size=64",
    'device="cpu"',
    "threads=1",
]


nclt = load_pipeline("nclt")


def _sets(values: list[str]) -> list[str]:
    return [a for v in values for a in ("--set", v)]


# ------------------------------------------------------------------------------------ fast, unmarked


def test_defaults_are_posenet_plus_plus() -> None:
    c = nclt.NcltStudyConfig()
    assert c.train_dates == ("2012-01-08", "2012-03-17", "2012-10-28", "2012-11-04")
    assert c.test_date == "2012-03-31"
    assert c.heads == ("fixed", "mc-dropout", "svgp", "heteroscedastic", "mixture")
    assert c.priors == ("bad", "medium", "good")
    assert math.hypot(*c.medium_prior_offset[:2]) == pytest.approx(100.0)
    assert math.hypot(*c.bad_prior_offset[:2]) == pytest.approx(1000.0)
    assert c.bad_prior_offset[2] == pytest.approx(math.pi)


def test_parse_args_flags_sets_and_nested_keys(tmp_path: Path) -> None:
    c = nclt.parse_args(
        [
            "--root",
            str(tmp_path),
            "--train",
            "2012-01-08,2012-03-17",
            "--test",
            "2012-10-28",
            "--heads",
            "fixed,svgp",
            "--strategies",
            "none,gate",
            "--area",
            "overlap",
            "--epochs",
            "2",
            "-q",
            *_sets(['regressor.model.backbone="resnet18"', "replay.backend.lag_frames=80", "epochs=9"]),
        ]
    )
    assert c.root == str(tmp_path) and c.test_date == "2012-10-28"
    assert c.train_dates == ("2012-01-08", "2012-03-17") and c.heads == ("fixed", "svgp")
    assert c.strategies == ("none", "gate") and c.area == "overlap"
    assert c.epochs == 2  # the flag wins over --set
    assert c.regressor.model.backbone == "resnet18" and c.replay.backend.lag_frames == 80
    r = replace(c, image_short_side_px=32, crop_px=(32, 96)).regressor_config("svgp")
    assert (r.input.resize_short, r.input.crop_height, r.input.crop_width) == (32, 32, 96)
    assert r.model.head == "svgp" and r.train.epochs == 2 and r.model.backbone == "resnet18"


def test_unknown_key_and_bad_settings_are_config_errors(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    with pytest.raises(ConfigError, match="unknown configuration key"):
        nclt.parse_args(["--root", str(tmp_path), "--set", "no_such_key=1", "-q"])
    base = nclt.NcltStudyConfig(root=str(tmp_path))
    for bad, match in (
        (replace(base, root=""), "root"),
        (replace(base, test_date="2012-01-08"), "also a training session"),
        (replace(base, heads=("fixed", "bogus")), "heads"),
        (replace(base, strategies=("none", "bogus")), "unknown strategy"),
        (replace(base, strategies=("robust",), reference_strategy="none"), "reference_strategy"),
        (replace(base, priors=("good",), extended_prior="bad"), "extended_prior"),
        (replace(base, area="1,2,3"), "xmin,xmax,ymin,ymax"),
        (replace(base, area="5,1,0,1"), "xmin < xmax"),
    ):
        with pytest.raises(ConfigError, match=match):
            bad.check()
    # main turns library errors into one line and exit status 2
    assert nclt.main(["--root", str(tmp_path / "absent"), "--epochs", "1", "-q"]) == 2
    assert capsys.readouterr().err.startswith("nclt: error: ")


def test_area_box_and_overlap() -> None:
    assert nclt.parse_area("") is None and nclt.parse_area("overlap") is None
    assert nclt.parse_area("-10,10,0,5.5") == (-10.0, 10.0, 0.0, 5.5)
    xy = np.array([[0.0, 0.0], [5.0, 2.0], [20.0, 0.0], [0.0, 9.0]])
    box = nclt.Area("-1,6,-1,3", box=(-1.0, 6.0, -1.0, 3.0))
    assert box.contains(xy).tolist() == [True, True, False, False]
    # two routes along the x axis: one from 0 to 30 m, one from 10 to 40 m; overlap = x in [10 - r, 30 + r]
    route_a = np.column_stack([np.arange(0.0, 30.5, 1.0), np.zeros(31)])
    route_b = np.column_stack([np.arange(10.0, 40.5, 1.0), np.zeros(31)])
    overlap = nclt.Area("overlap", routes=(route_a, route_b), radius_m=2.0)
    q = np.array([[5.0, 0.0], [8.5, 0.0], [20.0, 1.5], [20.0, 2.5], [31.5, 0.0], [35.0, 0.0]])
    assert overlap.contains(q).tolist() == [False, True, True, False, True, False]
    assert "overlap of the 2 training routes" in overlap.describe()
    assert nclt.Area("").contains(q).all() and nclt.Area("").describe() == "whole route"


def _block(mean: float, median: float, std: float, rmse: float) -> dict[str, float]:
    return {"mean": mean, "median": median, "std": std, "rmse": rmse}


def _metrics(scale: float) -> dict[str, Any]:
    ate = {
        "translation_m": _block(2.0 * scale, 1.5 * scale, 0.5 * scale, 2.5 * scale),
        "heading_rad": _block(0.1, 0.05, 0.02, 0.12),
    }
    return {
        "trajectories": {
            "online": {"ate": ate},
            "smoothed": {"ate": {**ate, "translation_m": _block(scale, scale, 0.25, scale)}},
            "measurements": {"ate": {**ate, "translation_m": _block(12.37, 10.0, 37.121, 20.0)}},
        },
        "consistency": {"nees": {"mean": 3.1, "mean_bounds_95": [2.7, 3.3], "fraction_inside_95": 0.94}},
        "counts": {"used": 90, "down_weighted": 6, "rejected": 4},
    }


def test_tables_markdown_forms() -> None:
    config = nclt.NcltStudyConfig(root="r", heads=("fixed", "svgp"), strategies=("none", "robust"))
    runs = {
        (h, s, p): _metrics({"bad": 3.0, "medium": 2.0, "good": 1.0}[p])
        for h in config.heads
        for s in config.strategies
        for p in config.priors
    }
    facts = nclt.StudyFacts("2012-03-31", config.train_dates, "whole route", 2622, 400, 605, (300.0, 150.0))
    text = nclt.tables_markdown(config, facts, runs)
    rows = {}
    for line in text.splitlines():
        if line.startswith("| ") and not line.startswith("| head") and not line.startswith("| Prior"):
            cells = [c.strip() for c in line.strip().strip("|").split("|")]
            rows.setdefault(cells[0], []).append(cells)
    # Table I: train/test frames, extent, regressor mean (m, °) as PoseNet++ printed them
    fixed_t1 = rows["fixed"][0]
    assert fixed_t1[1:4] == ["2622", "605", "300m x 150m"]
    assert fixed_t1[4] == f"12.37 m, {math.degrees(0.1):.2f}°"
    assert fixed_t1[6] == f"37.12 m, {math.degrees(0.02):.2f}°"
    # Table II: bad / medium / good in order, smoothed mean first
    assert rows["Bad Prior"][0] == [
        "Bad Prior",
        "3.00 m, 5.73°",
        "0.25 m, 1.15°",
        "6.00 m, 5.73°",
        "1.50 m, 1.15°",
    ]
    assert rows["Good Prior"][0] == [
        "Good Prior",
        "1.00 m, 5.73°",
        "0.25 m, 1.15°",
        "2.00 m, 5.73°",
        "0.50 m, 1.15°",
    ]
    assert text.index("Bad Prior") < text.index("Medium Prior") < text.index("Good Prior")
    # Extended table: one row per head × strategy at the good prior, NEES with bounds, counts
    ext = [r for r in rows["svgp"] if len(r) == 12]
    assert [r[1] for r in ext] == ["none", "robust"]
    assert ext[0][2:5] == ["2.00", "1.50", "2.50"] and ext[0][9] == "3.10 [2.70, 3.30]"
    assert ext[0][11] == "90 / 6 / 4"
    # Extended Table II: online / smoothed mean per prior
    per_prior = [r for r in rows["fixed"] if len(r) == 5]
    assert per_prior[0] == ["fixed", "none", "6.00 / 3.00", "4.00 / 2.00", "2.00 / 1.00"]
    # missing values print as a dash, never as nan
    runs[("fixed", "none", "good")] = {"trajectories": {}, "consistency": {"nees": None}}
    assert "nan" not in nclt.tables_markdown(config, facts, runs).lower()


# ---------------------------------------------------------------------------------- end to end (slow)


@pytest.fixture(scope="module")
def synthetic_root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from relocalize.synth import SynthConfig, write_synthetic_root

    base = SynthConfig()
    config = replace(
        base,
        camera=replace(base.camera, width_px=64, height_px=16),
        route=replace(base.route, duration_s=60.0),
        measurements=False,
    )
    root = tmp_path_factory.mktemp("nclt_root")
    assert write_synthetic_root(root, config, list(DATES), seed=3) == list(DATES)
    return root


@pytest.mark.slow
def test_study_end_to_end_on_a_synthetic_nclt_root(
    synthetic_root: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "study"
    args = ["--root", str(synthetic_root), "--out", str(out), "--heads", "fixed,mc-dropout"]
    args += ["--strategies", "none,robust", "--area", "overlap", "--epochs", "2", "-q", *_sets(TINY)]
    args += _sets(['priors=["bad", "good"]', "overlap_radius_m=12.0"])
    assert nclt.main(args) == 0
    assert capsys.readouterr().out.strip() == str(out / "tables.md")

    text = (out / "tables.md").read_text(encoding="utf-8")
    for heading in ("### Table I", "### Table II", "### Extended: every head", "### Extended Table II"):
        assert heading in text
    assert "Bad Prior" in text and "Good Prior" in text and "nan" not in text.lower()
    results = json.loads((out / "results.json").read_text(encoding="utf-8"))
    facts = results["facts"]
    assert facts["train_dates"] == list(DATES[:4]) and facts["test_date"] == "2012-03-31"
    assert facts["area"].startswith("overlap of the 4 training routes")

    # The test frames lie in the overlap, and there are fewer of them than the session has frames.
    test = read_session(synthetic_root, "2012-03-31")
    m = read_measurements(out / "measurements_fixed_2012-03-31.csv").measurements
    assert 0 < len(m) == facts["test_frames"] < len(test.images[5])
    xy = interpolate_poses(test.groundtruth, m.utime)[:, :2]
    train_routes = [read_session(synthetic_root, d).groundtruth.pose[:, :2] for d in DATES[:4]]
    for route in train_routes:
        distance = np.min(np.linalg.norm(xy[:, None, :] - route[None, ::5, :], axis=2), axis=1)
        assert distance.max() < 12.0 + 1.0  # within the radius (route thinned to ≈ 1 m here by ::5)

    runs = results["runs"]
    assert set(runs) == {"fixed", "mc-dropout"} and set(runs["fixed"]) == {"none", "robust"}
    for head in runs:
        for strategy in runs[head]:
            for prior in ("bad", "good"):
                folder = out / "runs" / head / strategy / prior
                assert (folder / "metrics.json").is_file() and (folder / "trajectory_smoothed.tum").is_file()
    # PoseNet++ Table II's question: with plain Gaussian fusion, a 1 km / 180° prior costs accuracy
    # against a good one, and the good prior's smoothed estimate is not worse than the regressor alone.
    good, bad = runs["fixed"]["none"]["good"], runs["fixed"]["none"]["bad"]
    ate = lambda r, s: r["trajectories"][s]["ate"]["translation_m"]["mean"]  # noqa: E731
    assert ate(good, "online") < ate(bad, "online")
    assert ate(good, "smoothed") < ate(good, "measurements") + 1.0
    assert good["counts"]["frames"] == facts["test_frames"]
    assert (out / "runs" / "fixed" / "none" / "good" / "report.md").is_file()

    # A second run with the same training settings reuses both checkpoints (only the replays change).
    stamp = {h: (out / "models" / f"{h}.pt").stat().st_mtime_ns for h in ("fixed", "mc-dropout")}
    again = [*args[: args.index("--strategies")], "--strategies", "gate", *args[args.index("--area") :]]
    again += _sets(['reference_strategy="gate"', 'priors=["good"]', 'extended_prior="good"', "report=false"])
    assert nclt.main(again) == 0
    assert {h: (out / "models" / f"{h}.pt").stat().st_mtime_ns for h in stamp} == stamp
    assert set(json.loads((out / "results.json").read_text(encoding="utf-8"))["runs"]["fixed"]) == {"gate"}
