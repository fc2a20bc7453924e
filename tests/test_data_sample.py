"""data/sample regenerates as data/README.md says: its documented command, run into a temporary folder,
gives the same files, every CSV/TOML number within the stated tolerance and nearly every pixel equal."""

from __future__ import annotations

import re
import shlex
from pathlib import Path

import cv2
import numpy as np
import pytest

from relocalize.cli import main

ROOT = Path(__file__).resolve().parents[1]
SAMPLE = ROOT / "data" / "sample"
# what data/README.md states; a change to either belongs in both
RTOL, ATOL = 1e-9, 1e-12
MAX_CHANGED_PIXEL_SHARE = 1e-3
_NUMBER = re.compile(r"[-+]?(?:\d+\.?\d*(?:[eE][-+]?\d+)?|\.\d+(?:[eE][-+]?\d+)?|nan|inf)", re.IGNORECASE)


def documented_command() -> list[str]:
    """The argv of the ``relocalize synth data/sample …`` command in data/README.md (continuations
    joined), without the program name."""
    text = (ROOT / "data" / "README.md").read_text(encoding="utf-8").replace("\\\n", " ")
    lines = [line for line in text.splitlines() if "relocalize synth data/sample" in line]
    assert len(lines) == 1, f"data/README.md should document one command writing data/sample, found {lines}"
    argv = shlex.split(lines[0])
    assert argv[0].endswith("relocalize"), argv
    return argv[1:]


def _files(root: Path) -> list[str]:
    return sorted(str(p.relative_to(root)) for p in root.rglob("*") if p.is_file())


def text_mismatch(a: str, b: str) -> str | None:
    """None if ``a`` and ``b`` are the same text apart from numbers within the tolerance (integers equal);
    else the first difference."""
    la, lb = a.splitlines(), b.splitlines()
    if len(la) != len(lb):
        return f"{len(la)} lines vs {len(lb)}"
    for i, (x, y) in enumerate(zip(la, lb, strict=True), start=1):
        if x == y:
            continue
        if _NUMBER.sub("#", x) != _NUMBER.sub("#", y):
            return f"line {i}: {x!r} vs {y!r}"
        for u, v in zip(_NUMBER.findall(x), _NUMBER.findall(y), strict=True):
            if u == v:
                continue
            if re.fullmatch(r"[-+]?\d+", u) and re.fullmatch(r"[-+]?\d+", v):
                return f"line {i}: integers {u} vs {v}"
            fu, fv = float(u), float(v)
            if not abs(fu - fv) <= ATOL + RTOL * max(abs(fu), abs(fv)):
                return f"line {i}: {u} vs {v} (beyond rtol {RTOL}, atol {ATOL})"
    return None


def test_text_mismatch_sees_what_the_claim_excludes() -> None:
    assert text_mismatch("1,0.30000000000000004\n", "1,0.3\n") is None
    assert text_mismatch("t,1.0\n", "t,1.0000001\n") is not None
    assert text_mismatch("1326035895099728,1\n", "1326035895099729,1\n") is not None
    assert text_mismatch("a,1\n", "b,1\n") is not None
    assert text_mismatch("1\n", "1\n2\n") is not None


@pytest.mark.skipif(not SAMPLE.is_dir(), reason="data/sample is not in this checkout")
def test_sample_regenerates_as_documented(tmp_path: Path) -> None:
    argv = documented_command()
    out = tmp_path / "sample"
    assert main([str(out) if a == "data/sample" else a for a in argv]) == 0
    assert _files(out) == _files(SAMPLE)
    changed_pixels, pixels = 0, 0
    for name in _files(SAMPLE):
        if name.endswith(".tiff"):
            a = cv2.imread(str(SAMPLE / name), cv2.IMREAD_UNCHANGED)
            b = cv2.imread(str(out / name), cv2.IMREAD_UNCHANGED)
            assert a is not None and b is not None and a.shape == b.shape and a.dtype == b.dtype, name
            changed_pixels += int(np.count_nonzero(a != b))
            pixels += a.size
        else:
            problem = text_mismatch(
                (SAMPLE / name).read_text(encoding="utf-8"), (out / name).read_text(encoding="utf-8")
            )
            assert problem is None, f"{name}: {problem}"
    assert pixels > 0, "no frames in data/sample"
    share = changed_pixels / pixels
    assert share <= MAX_CHANGED_PIXEL_SHARE, f"{changed_pixels} of {pixels} pixel values differ"
