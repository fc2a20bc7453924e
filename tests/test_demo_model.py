"""The demo's shipped checkpoint (data/demo/mixture.pt) is what its documented command makes: `make
demo-model-train` (the Makefile's recipe, run here into a temporary folder) reproduces the shipped
metrics file's accuracy on the held-out session within 10 % relative."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SHIPPED = REPO / "data" / "demo"


def test_the_shipped_checkpoint_and_its_metrics_are_in_the_clone() -> None:
    about = json.loads((SHIPPED / "mixture.json").read_text(encoding="utf-8"))
    assert about["head"] == "mixture" and about["data"] == "2012-10-28/Cam5"
    size = (SHIPPED / "mixture.pt").stat().st_size
    assert 1_000_000 < size <= 20_000_000, size  # a real network, within the 20 MB the clone allows


@pytest.mark.slow
def test_make_demo_model_reproduces_the_shipped_metrics(tmp_path: Path) -> None:
    shipped = json.loads((SHIPPED / "mixture.json").read_text(encoding="utf-8"))
    subprocess.run(
        ["make", "-s", "--no-print-directory", "demo-model-train", f"DEMO_MODEL_OUT={tmp_path}"],
        cwd=REPO,
        check=True,
    )
    made = json.loads((tmp_path / "mixture.json").read_text(encoding="utf-8"))
    assert made["data"] == shipped["data"] and made["frames"] == shipped["frames"]
    for key in ("position_error_median_m", "heading_error_median_deg"):
        assert made[key] == pytest.approx(shipped[key], rel=0.10), key
