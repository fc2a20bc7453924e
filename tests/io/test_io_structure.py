"""The io package's structure: no module over 700 lines, no private name across modules, no import circle
(function-local imports count; tests/structure.py's checkers), every import of the project at a module's
top, and the MCAP modules layered one way: format → scan → ROS 2 → readers, the writer apart."""

from __future__ import annotations

from pathlib import Path

from tests.structure import (
    function_local_imports,
    import_cycles,
    import_graph,
    long_modules,
    private_name_uses,
)

IO = Path(__file__).resolve().parents[2] / "relocalize" / "io"
MAX_LINES = 700
# Imported inside functions on purpose: packages loaded only when a file of their kind is read or written
# (OpenCV for images, the mcap library and its decompressors, ROS 2 and rosbag2 decoding, protobuf).
LAZY_OK = {"cv2", "mcap", "mcap_ros2", "zstandard", "lz4", "rosbags", "apsw", "google"}


def _io(*names: str) -> set[str]:
    return {f"relocalize.io.{n}" for n in names}


def test_no_io_module_is_over_the_line_limit() -> None:
    assert long_modules(IO, MAX_LINES) == []


def test_no_private_name_crosses_an_io_module_boundary() -> None:
    assert private_name_uses(IO) == []


def test_io_has_no_import_circle() -> None:
    assert import_cycles(IO) == []


def test_io_imports_of_the_project_are_at_module_top() -> None:
    assert function_local_imports(IO, LAZY_OK) == []


def test_function_local_imports_of_the_project_are_found(tmp_path: Path) -> None:
    pkg = tmp_path / "pkg"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("", encoding="utf-8")
    (pkg / "a.py").write_text(
        "import cv2\ndef f():\n    import cv2\n    from pkg import b\n"
        "class C:\n    def g(self):\n        from .b import x\n",
        encoding="utf-8",
    )
    (pkg / "b.py").write_text("x = 1\n", encoding="utf-8")
    assert function_local_imports(pkg, LAZY_OK) == ["pkg.a:4: pkg", "pkg.a:7: .b"]


def test_the_mcap_modules_depend_one_way() -> None:
    # The circle this layering broke: mcap_io.read_mcap imported ros2, and ros2 imported mcap_io's scan.
    graph = import_graph(IO)
    assert graph["relocalize.io.mcap_format"] == set()
    assert graph["relocalize.io.mcap_scan"] == _io("mcap_format")
    assert graph["relocalize.io.ros2"] == _io("mcap_scan")
    assert graph["relocalize.io.rosbag2"] == _io("mcap_scan", "ros2")
    assert graph["relocalize.io.mcap_read"] <= _io("mcap_format", "mcap_scan", "ros2", "foxglove")
    writer = graph["relocalize.io.mcap_write"] | graph["relocalize.io.mcap_display"]
    assert not writer & _io("mcap_scan", "mcap_read", "ros2", "rosbag2")


def test_the_nclt_writer_does_not_need_the_reader() -> None:
    graph = import_graph(IO)
    assert "relocalize.io.nclt" not in graph["relocalize.io.nclt_write"]
    assert graph["relocalize.io.nclt_layout"] == set()
    assert "relocalize.io.nclt" not in graph["relocalize.io.nclt_planar"]
