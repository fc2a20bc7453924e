"""The replay's config: presets resolved at run time (a saved config.toml replays the same, and another
strategy on top of it means that strategy), values checked with one clear error line (exit status 2)."""

from __future__ import annotations

import json
import tomllib
from pathlib import Path

import numpy as np
import pytest

from relocalize.cli import main, one_line
from relocalize.config import from_dict, resolve
from relocalize.errors import ConfigError
from relocalize.replay import ReplayConfig, replay, write_outputs
from relocalize.replay.config import MeasurementConfig, PriorConfig, config_document
from tests.replay_sessions import small_session

SAMPLE = Path(__file__).resolve().parents[1] / "data" / "sample"
FAST = ("tum", "estimates", "metrics")


def _saved(tmp_path: Path, config: ReplayConfig) -> Path:
    session, meas = small_session(frames=40)
    write_outputs(replay(session, meas, config), tmp_path)
    return tmp_path / "config.toml"


def test_a_saved_config_with_another_strategy_runs_that_strategy(tmp_path: Path) -> None:
    saved = _saved(tmp_path, ReplayConfig(strategy="detect", outputs=FAST))
    again = resolve(ReplayConfig, files=[saved], overrides=['strategy="gate"'])
    plain = resolve(ReplayConfig, overrides=['strategy="gate"', 'outputs=["tum", "estimates", "metrics"]'])
    assert again == plain
    assert again.backend_config() == plain.backend_config()
    assert again.backend_config().kernel == "none" and again.backend_config().detect_kidnaps is False
    session, meas = small_session(frames=40)
    assert replay(session, meas, again).counts == replay(session, meas, plain).counts


def test_config_toml_keeps_the_given_keys_and_records_the_resolved_ones(tmp_path: Path) -> None:
    saved = _saved(tmp_path, ReplayConfig(strategy="gate", outputs=FAST))
    doc = tomllib.loads(saved.read_text())
    assert doc["strategy"] == "gate"
    assert not {"kernel", "kernel_threshold", "gate", "gate_probability", "detect_kidnaps"} & set(
        doc["backend"]
    )
    assert doc["resolved"] == {
        "backend": {"kernel": "none", "gate": True, "gate_probability": 0.999, "detect_kidnaps": False}
    }


def test_explicit_backend_keys_still_override_a_preset(tmp_path: Path) -> None:
    config = resolve(ReplayConfig, overrides=['strategy="detect"', 'backend.kernel="cauchy"'])
    saved = _saved(tmp_path, config)
    doc = tomllib.loads(saved.read_text())
    assert doc["backend"]["kernel"] == "cauchy" and doc["resolved"]["backend"]["kernel"] == "cauchy"
    backend = resolve(ReplayConfig, files=[saved], overrides=['strategy="gate"']).backend_config()
    assert backend.kernel == "cauchy" and backend.kernel_threshold == pytest.approx(2.3849)
    assert backend.gate is True and backend.gate_probability == 0.999 and backend.detect_kidnaps is False


def test_the_document_of_a_config_reads_back_as_the_same_config() -> None:
    config = ReplayConfig(strategy="kernel", measurements=MeasurementConfig(covariance_scale=2.0))
    doc = config_document(config)
    assert doc["resolved"]["backend"]["kernel"] == "cauchy"
    assert from_dict(ReplayConfig, {k: v for k, v in doc.items() if k != "resolved"}) == config


def _counts(out: Path) -> dict[str, object]:
    counts: dict[str, object] = json.loads((out / "metrics.json").read_text())["counts"]
    return counts


@pytest.mark.skipif(not SAMPLE.is_dir(), reason="data/sample is absent")
def test_on_data_sample_a_saved_detect_config_set_to_gate_counts_as_gate(tmp_path: Path) -> None:
    common = ["replay", str(SAMPLE), "--outputs", "metrics", "--no-progress"]
    assert main(["-q", *common, "--strategy", "detect", "--out", str(tmp_path / "detect")]) == 0
    saved = str(tmp_path / "detect" / "config.toml")
    assert (
        main(["-q", *common, "--config", saved, "--set", "strategy=gate", "--out", str(tmp_path / "re")]) == 0
    )
    assert main(["-q", *common, "--strategy", "gate", "--out", str(tmp_path / "gate")]) == 0
    assert _counts(tmp_path / "re") == _counts(tmp_path / "gate")
    assert _counts(tmp_path / "re") != _counts(tmp_path / "detect")  # the strategies differ on this session


def _error_line(capsys: pytest.CaptureFixture[str], argv: list[str]) -> str:
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "Traceback" not in err
    return err


@pytest.mark.parametrize(
    ("setting", "expected"),
    [
        (
            "measurements.floor_position_sigma_m=1e200",
            "--set: measurements.floor_position_sigma_m: expected a standard deviation >= 0 and at most "
            "1e+09 (its square must be a finite variance), got 1e+200",
        ),
        (
            "backend.down_weight_below=nan",
            "--set: backend.down_weight_below: expected a finite number, got nan",
        ),
        (
            "backend.down_weight_below=2",
            "backend.down_weight_below must be in [0, 1] (a kernel weight), got 2.0",
        ),
        ("prior.offset=[0, 0, inf]", "--set: prior.offset[2]: expected a finite number, got inf"),
    ],
)
def test_bad_values_are_one_line_and_exit_status_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], setting: str, expected: str
) -> None:
    err = _error_line(
        capsys, ["replay", str(tmp_path / "absent"), "--set", setting, "--out", str(tmp_path / "o")]
    )
    assert err == f"relocalize replay: error: {expected}"


def test_a_binary_or_directory_config_is_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / "bin.toml").write_bytes(bytes(range(128, 256)))
    (tmp_path / "dir.toml").mkdir()
    for name, expected in (("bin.toml", "not UTF-8 text (byte 0x80)"), ("dir.toml", "found a directory")):
        argv = ["replay", str(tmp_path), "--config", str(tmp_path / name), "--out", str(tmp_path / "o")]
        assert expected in _error_line(capsys, argv)


@pytest.mark.parametrize("flag", ["--prior-sigmas=1,nan,1", "--prior-offset=1e400,0,0"])
def test_prior_flags_take_finite_numbers(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], flag: str
) -> None:
    err = _error_line(capsys, ["replay", str(tmp_path), flag, "--out", str(tmp_path / "o")])
    assert f"error: {flag.split('=')[0]}: expected three comma-separated finite numbers" in err


@pytest.mark.parametrize("value", [0.0, 1.0, 0.25])
def test_down_weight_below_takes_any_kernel_weight(value: float) -> None:
    config = resolve(ReplayConfig, overrides=[f"backend.down_weight_below={value}"]).resolved()
    assert config.backend_config().down_weight_below == value


def test_errors_show_plain_numbers_not_numpy_reprs() -> None:
    config = ReplayConfig(prior=PriorConfig(sigmas=(1.0, np.float64(np.nan), 1.0)))
    with pytest.raises(ConfigError, match=r"^prior\.sigmas\[1\]: expected a finite number, got nan$"):
        config.resolved()
    config = ReplayConfig(prior=PriorConfig(first_inflation=np.float64(0.5)))
    with pytest.raises(ConfigError, match=r"^prior\.first_inflation must be >= 1, got 0\.5$"):
        config.resolved()


@pytest.mark.parametrize(
    ("flags", "name"),
    [
        (["--position-sigma=1e200"], "--position-sigma"),
        (["--position-sigma=1", "--heading-sigma=inf"], "--heading-sigma"),
    ],
)
def test_import_predictions_sigmas_are_checked(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], flags: list[str], name: str
) -> None:
    pred = tmp_path / "pred.csv"
    pred.write_text("utime,x,y,theta\n1326035895099728,1.0,2.0,0.1\n")
    err = _error_line(capsys, ["import-predictions", str(pred), *flags, "--out", str(tmp_path / "m.csv")])
    assert err.startswith(f"relocalize import-predictions: error: {name}: expected a standard deviation > 0")
    assert not (tmp_path / "m.csv").exists()


def test_a_message_over_several_lines_is_printed_on_one() -> None:
    assert one_line("GTSAM update failed: \nIndeterminate system\n\n  near x0.\n") == (
        "GTSAM update failed: Indeterminate system near x0."
    )
