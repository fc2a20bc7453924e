"""Values in error messages: plain numbers (never ``np.float64(nan)``) and long values cut."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from relocalize.errors import InputFormatError, quoted
from relocalize.io.textio import float_column, read_header_table, require_finite, utime_fields


def test_numbers_are_shown_plain() -> None:
    assert quoted(np.float64(np.nan)) == "nan"
    assert quoted(np.float32(0.5)) == "0.5"
    assert quoted(np.int64(3)) == "3"
    assert quoted((np.float64(1.0), float("inf"))) == "(1.0, inf)"
    assert quoted(np.array([1.0, np.nan])) == "[1.0, nan]"
    assert quoted(1e200) == "1e+200" and quoted("first") == "'first'"


def test_long_values_are_cut_with_their_length() -> None:
    assert quoted("x" * 80) == repr("x" * 80)
    assert quoted("x" * 20_000_000) == repr("x" * 80) + "… (20000000 characters)"
    cut = quoted(list(range(1000)))
    assert cut.startswith("[0, 1, 2") and cut.endswith("… (1000 values)") and len(cut) < 100


def test_a_non_finite_table_value_is_named_plainly(tmp_path: Path) -> None:
    table = np.array([[1.0, 2.0], [3.0, np.nan]])
    with pytest.raises(InputFormatError) as e:
        require_finite(tmp_path / "t.csv", table, ("a", "b"))
    assert str(e.value).endswith("t.csv, line 2: column b: expected a finite number, found nan")


@pytest.mark.parametrize(
    "read",
    [
        lambda p, field: float_column(p, ["1", field], "x", first_line=2),
        lambda p, field: float_column(p, ["1", "nan" + field], "x", first_line=2),
        lambda p, field: utime_fields(p, ["1", field], first_line=2),
    ],
)
def test_a_20_mb_field_is_not_echoed_whole(tmp_path: Path, read: object) -> None:
    field = "9" * 20_000_000 + "x"
    with pytest.raises(InputFormatError) as e:
        read(tmp_path / "m.csv", field)  # type: ignore[operator]
    assert len(str(e.value)) < 300 and "characters)" in str(e.value)


def test_a_20_mb_header_is_not_echoed_whole(tmp_path: Path) -> None:
    p = tmp_path / "m.csv"
    p.write_text("h" * 20_000_000 + "\n1,2\n")
    with pytest.raises(InputFormatError) as e:
        read_header_table(p, ("a", "b"), "table")
    assert len(str(e.value)) < 300 and str(e.value).endswith("… (20000000 characters)")
