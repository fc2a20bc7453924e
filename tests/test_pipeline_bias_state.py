"""pipelines/bias_state_comparison.py end to end on one short log: every method scored, the run record
written, and the exact model ahead of the independent-error fusion."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
from _pipelines import load_pipeline

from relocalize.errors import ConfigError


@pytest.mark.slow
def test_bias_state_comparison_on_one_short_log(tmp_path: Path) -> None:
    pipe = load_pipeline("bias_state_comparison")
    out = tmp_path / "out"
    args = ["--out", str(out), "--seeds", "1", "--duration-s", "300", "--taus", "6"]
    assert pipe.main(args) == 0
    text = (out / "bias_state.md").read_text(encoding="utf-8")
    assert (out / "config.toml").is_file() and (out / "machine.json").is_file()
    rmse = {}
    for method in pipe.METHODS:
        row = re.search(
            rf"^\| 6 \| {re.escape(method)} \| ([0-9.]+) \| ([0-9.]+) \| ([0-9.]+) \|", text, re.M
        )
        assert row is not None, method
        rmse[method] = float(row.group(1))
    assert rmse["bias state (true)"] < 0.8 * rmse["independent"]
    with pytest.raises(ConfigError, match="--taus"):
        pipe.main(["--out", str(out), "--taus", "six"])
