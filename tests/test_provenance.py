"""The machine description read from the machine, its JSON round trip, and the run record."""

from __future__ import annotations

import json
import os
import platform
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from relocalize.errors import InputFormatError, MissingInputError
from relocalize.provenance import (
    MACHINE_KEYS,
    cpu_model,
    describe_machine,
    machine_line,
    read_machine,
    write_machine,
    write_run_record,
)


def test_the_description_is_this_machine() -> None:
    import numpy

    m = describe_machine()
    assert set(m) == set(MACHINE_KEYS)
    assert m["cpu_count"] == os.cpu_count()
    assert m["python"] == platform.python_version()
    assert m["platform"] == platform.platform()
    assert m["packages"]["numpy"] == numpy.__version__
    assert "numpy" in m["loaded"]
    assert m["load_average"] is None or len(m["load_average"]) == 3
    line = machine_line(m)
    assert f"{m['cpu_count']} cores" in line and f"Python {m['python']}" in line
    assert "shared VM" not in line


def test_cpu_model_from_cpuinfo(tmp_path: Path) -> None:
    info = tmp_path / "cpuinfo"
    info.write_text(
        "processor\t: 0\nvendor_id\t: X\nmodel name\t: Test CPU 9000 @ 3 GHz\n\n", encoding="utf-8"
    )
    assert cpu_model(info) == "Test CPU 9000 @ 3 GHz"
    assert cpu_model(tmp_path / "absent") == (platform.processor() or "unknown")


def test_describing_imports_no_heavy_package() -> None:
    code = (
        "import sys; from relocalize.provenance import describe_machine; m = describe_machine();"
        "heavy = [n for n in ('torch', 'gtsam', 'matplotlib', 'scipy', 'ray') if n in sys.modules];"
        "assert not heavy, heavy; assert 'torch' not in m['loaded']"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


def test_machine_round_trip_and_errors(tmp_path: Path) -> None:
    m = describe_machine()
    assert read_machine(write_machine(tmp_path / "machine.json", m)) == m
    with pytest.raises(MissingInputError, match="machine description not found"):
        read_machine(tmp_path / "none.json")
    bad = tmp_path / "bad.json"
    bad.write_text("{\n  oops\n", encoding="utf-8")
    with pytest.raises(InputFormatError, match=r"bad.json, line 2: not JSON"):
        read_machine(bad)
    bad.write_text(json.dumps({k: m[k] for k in MACHINE_KEYS if k != "cpu_model"}), encoding="utf-8")
    with pytest.raises(InputFormatError, match="expected the key 'cpu_model'"):
        read_machine(bad)


def test_run_record(tmp_path: Path) -> None:
    out = tmp_path / "run"
    machine = write_run_record(out, {"seed": 3, "out": str(out), "study": {"runs": [1, 2]}})
    assert tomllib.loads((out / "config.toml").read_text(encoding="utf-8")) == {
        "seed": 3,
        "out": str(out),
        "study": {"runs": [1, 2]},
    }
    assert read_machine(out / "machine.json") == machine
    (out / "config.toml").write_text("kept = 1\n", encoding="utf-8")
    write_run_record(out, None)  # a library step wrote config.toml: left as it is
    assert (out / "config.toml").read_text(encoding="utf-8") == "kept = 1\n"
