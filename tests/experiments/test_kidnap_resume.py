"""The kidnap study through the executors and the result store: resume, crash isolation (fake sessions)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

from relocalize.config import resolve
from relocalize.errors import ConfigError
from relocalize.experiments import kidnap
from relocalize.experiments.kidnap import EVENTS_CSV, RUNS_CSV, KidnapStudyConfig, StudyTask, run_study

SMALL = ["kidnap_sessions=3", "long_kidnap_sessions=1", "free_sessions=2", "workers=1"]


def fake_run_task(c: KidnapStudyConfig, task: StudyTask) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """Rows shaped like the study's, from the task alone (no replay): two events per run."""
    events, runs = [], []
    for set_name, _ in kidnap.task_passes(c, task):
        for s in kidnap.pass_strategies(c, task, set_name):
            key = dict(strategy=s, set=set_name, session=task.date)
            for i in range(2):
                recovered = (task.index + i) % 3 != 0
                events.append({
                    **key, "event": i, "kind": "teleport", "recovered": recovered,
                    "outcome": "recovered" if recovered else "gave up",
                    "time_to_recover_s": 1.0 + 0.1 * i if recovered else None,
                    "distance_to_recover_m": 0.0 if recovered else None,
                    "frames_to_recover": 5 if recovered else None,
                    "detected": True, "detection_delay_s": 0.5, "landing_region": "ordinary",
                })  # fmt: skip
            runs.append({
                **key, "frames": 100, "km": 0.1 / 3, "events": 2, "declared": 2, "false_declarations": 0,
                "false_ordinary": 0, "false_featureless": 0, "false_look_alike": 0, "ate_outside_n": 90,
                "ate_outside_sum_m": 90 / 7, "ate_outside_sum_sq_m2": 3.0, "ate_ordinary_n": 90,
                "ate_ordinary_sum_m": 90 / 7, "online_s": 0.25,
            })  # fmt: skip
    return events, runs


def _tables(out: Path) -> list[list[str]]:
    return [sorted((out / name).read_text().splitlines()) for name in (EVENTS_CSV, RUNS_CSV)]


@pytest.fixture
def fake(monkeypatch: pytest.MonkeyPatch) -> list[StudyTask]:
    calls: list[StudyTask] = []

    def run_task(c: KidnapStudyConfig, task: StudyTask) -> Any:
        calls.append(task)
        if len(calls) == getattr(run_task, "interrupt_at", 0):
            raise KeyboardInterrupt
        if task.date in getattr(run_task, "fail", ()):
            raise RuntimeError("native crash stand-in")
        return fake_run_task(c, task)

    monkeypatch.setattr(kidnap, "run_task", run_task)
    fake.run_task = run_task  # type: ignore[attr-defined]
    return calls


def test_an_interrupted_study_resumes_to_the_same_tables_and_summary(
    tmp_path: Path, fake: list[StudyTask]
) -> None:
    c = resolve(KidnapStudyConfig, overrides=SMALL)
    full = run_study(c, tmp_path / "full")
    n_tasks = len(fake)
    fake.clear()
    fake_fn = kidnap.run_task
    fake_fn.interrupt_at = 4  # type: ignore[attr-defined]
    out = tmp_path / "out"
    with pytest.raises(KeyboardInterrupt):
        run_study(c, out)
    # An interruption between a session's event rows and its run rows: events of a session not recorded.
    with (out / EVENTS_CSV).open("a") as f:
        f.write("detect,kidnap,2099-01-01,0,teleport,true,recovered,1.0,0.0,5,true,0.5,ordinary\n")
        f.write("detect,kidnap,2099-01-01,1,tele")  # and a line cut short
    fake.clear()
    fake_fn.interrupt_at = 0  # type: ignore[attr-defined]
    with pytest.raises(ConfigError, match=r"another config \(differs in seed\)"):
        run_study(resolve(KidnapStudyConfig, overrides=[*SMALL, "seed=1"]), out, resume=True)
    # Another worker count changes no row (the fake run_task lives in this process: workers stays 1).
    kidnap.check_resume(resolve(KidnapStudyConfig, overrides=[*SMALL, "workers=2"]), out / "config.toml")
    resumed = run_study(c, out, resume=True)
    assert len(fake) == n_tasks - 3  # the three sessions recorded before the interruption are kept
    assert _tables(out) == _tables(tmp_path / "full")
    assert resumed == full and resumed["failed_sessions"] == []
    assert json.loads((out / "summary.json").read_text()) == json.loads(
        (tmp_path / "full" / "summary.json").read_text()
    )


def test_a_failed_session_is_reported_and_the_others_recorded(tmp_path: Path, fake: list[StudyTask]) -> None:
    c = resolve(KidnapStudyConfig, overrides=SMALL)
    bad = kidnap.tasks(c)[1]
    kidnap.run_task.fail = {bad.date}  # type: ignore[attr-defined]
    summary = run_study(c, tmp_path)
    assert summary["failed_sessions"] == [
        {"set": bad.set, "session": bad.date, "failure": "RuntimeError: native crash stand-in"}
    ]
    sessions = {line.split(",")[2] for line in (tmp_path / RUNS_CSV).read_text().splitlines()[1:]}
    assert sessions == {t.date for t in kidnap.tasks(c)} - {bad.date}
    kidnap.run_task.fail = set()  # type: ignore[attr-defined]
    fake.clear()
    summary = run_study(c, tmp_path, resume=True)
    assert [t.date for t in fake] == [bad.date] and summary["failed_sessions"] == []
