from __future__ import annotations

import os
import stat
from pathlib import Path

import pytest

from relocalize.io.atomic import atomic_write, write_text_atomic


def test_complete_or_absent(tmp_path: Path) -> None:
    target = tmp_path / "result.txt"
    write_text_atomic(target, "old\n")
    with pytest.raises(RuntimeError), atomic_write(target) as f:
        f.write("partial")
        raise RuntimeError("interrupted")
    assert target.read_text() == "old\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["result.txt"]


def test_permissions_follow_the_umask(tmp_path: Path) -> None:
    old = os.umask(0o022)
    try:
        target = tmp_path / "r.txt"
        write_text_atomic(target, "x")
    finally:
        os.umask(old)
    assert stat.S_IMODE(target.stat().st_mode) == 0o644
