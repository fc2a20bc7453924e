"""The kidnap experiment, tiny: through the CLI, its files, and the summary it computes."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest

from relocalize.cli import main
from relocalize.experiments.kidnap_summary import rate_upper_bound, success_interval

TINY = [
    "kidnap_sessions=1",
    "long_kidnap_sessions=1",
    "kidnaps_per_session=2",
    "piece_s=40.0",
    "long_piece_s=45.0",
    "featureless_fraction=0.0",
    "free_sessions=1",
    "free_duration_s=120.0",
    "look_alike_free_sessions=1",
    "baseline_free_sessions=1",
]


def test_kidnap_cli_writes_the_study(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    args = ["-q", "kidnap", "--out", str(tmp_path), "--workers", "1", "--strategies", "robust,detect"]
    for item in TINY:
        args += ["--set", item]
    assert main([*args, "--no-progress"]) == 0
    printed = capsys.readouterr().out
    assert "| detect |" in printed and "| robust |" in printed
    for name in ("events.csv", "runs.csv", "summary.json", "config.toml"):
        assert (tmp_path / name).is_file()
    with (tmp_path / "events.csv").open() as f:
        events = list(csv.DictReader(f))
    assert {e["strategy"] for e in events} == {"robust", "detect"}
    assert sum(e["strategy"] == "detect" for e in events) == 4  # both teleport sets
    assert sum(e["strategy"] == "robust" for e in events) == 2  # the long set only
    with (tmp_path / "runs.csv").open() as f:
        runs = list(csv.DictReader(f))
    assert {(r["strategy"], r["set"]) for r in runs} == {
        ("detect", "kidnap"),
        ("detect", "free-no-look-alike"),
        *((s, t) for s in ("robust", "detect") for t in ("kidnap-long", "free")),
    }
    summary = json.loads((tmp_path / "summary.json").read_text())
    detect, robust = summary["strategies"]["detect"], summary["strategies"]["robust"]
    for kset in ("kidnap", "kidnap-long"):
        assert detect[kset]["teleport"]["n"] == 2 and detect[kset]["teleport"]["recovered"] == 2
    # Declared within two seconds (10 frames at 5 Hz) of each teleport.
    assert all(float(e["detection_delay_s"]) <= 2.0 for e in events if e["strategy"] == "detect")
    assert "kidnap" not in robust and robust["kidnap-long"]["teleport"]["recovered"] == 0
    assert robust["free"]["false_declarations"] == 0
    assert detect["free-no-look-alike"]["km"] > 0.05


def test_interval_helpers() -> None:
    lo, hi = success_interval(300, 300)
    assert hi == 1.0 and 0.98 < lo < 0.99  # 300/300 supports a ≥ 98.8 % success claim
    assert success_interval(0, 0) == (None, None)
    # No event in 30 km: the rate is below 0.1 per km with 95 % confidence.
    bound = rate_upper_bound(0, 30.0)
    assert bound is not None and bound < 0.1


def test_first_session_shifts_the_dates_and_nothing_else() -> None:
    from relocalize.config import resolve
    from relocalize.errors import ConfigError
    from relocalize.experiments.kidnap import KidnapStudyConfig, check_study, tasks

    base = resolve(KidnapStudyConfig, overrides=TINY)
    shifted = resolve(KidnapStudyConfig, overrides=[*TINY, "first_session=3"])
    a, b = tasks(base), tasks(shifted)
    assert [(t.set, t.index, t.strategies) for t in a] == [(t.set, t.index, t.strategies) for t in b]
    assert [t.date for t in a] == ["2012-01-08", "2012-01-15", "2012-01-22"]
    assert [t.date for t in b] == ["2012-02-02", "2012-02-04", "2012-02-05"]  # the 4th to 6th NCLT dates
    with pytest.raises(ConfigError, match="first_session"):
        check_study(resolve(KidnapStudyConfig, overrides=[*TINY, "first_session=-1"]))


def test_a_pool_of_two_writes_the_same_study_as_one(tmp_path: Path) -> None:
    base = ["-q", "kidnap", "--strategies", "robust,detect", "--no-progress"]
    for item in TINY:
        base += ["--set", item]
    for workers in ("1", "2"):
        assert main([*base, "--out", str(tmp_path / workers), "--workers", workers]) == 0
    for name in ("events.csv", "runs.csv"):
        tables = []
        for w in ("1", "2"):
            with (tmp_path / w / name).open() as f:
                rows = [{k: v for k, v in r.items() if k != "online_s"} for r in csv.DictReader(f)]
            tables.append(sorted(rows, key=lambda r: sorted(r.items())))
        assert tables[0] == tables[1], name  # every column but the time taken
