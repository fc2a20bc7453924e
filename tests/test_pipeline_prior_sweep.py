"""pipelines/prior_sweep.py: the sweep specs it builds are ones the sweep runner accepts (the spec without
a session name once passed ``sessions = []``, which the runner refuses)."""

from __future__ import annotations

from pathlib import Path

from _pipelines import load_pipeline

from relocalize.experiments.sweep import parse_spec

prior_sweep = load_pipeline("prior_sweep")


def test_spec_for_the_one_session_under_the_root_is_accepted(tmp_path: Path) -> None:
    cfg = prior_sweep.PriorSweepConfig()
    axes = {"prior.offset": [[0.0, 0.0, 0.0], [10.0, 0.0, 0.0]]}
    doc = prior_sweep._spec_doc(tmp_path, None, cfg, axes)
    assert "sessions" not in doc["sweep"]
    spec = parse_spec(doc)
    assert spec.sessions == ()
    named = parse_spec(prior_sweep._spec_doc(tmp_path, "2012-01-08", cfg, axes))
    assert named.sessions == ("2012-01-08",)
