"""Result tables: one cell format, typed reads, errors naming the line and column."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from relocalize.errors import ConfigError, InputFormatError
from relocalize.experiments.executors import Job, SerialExecutor, failure_reason
from relocalize.experiments.results import (
    ResultStore,
    TableSchema,
    keep_rows,
    number,
    read_table,
    to_cell,
    typed,
)

SCHEMA = TableSchema({"name": str, "n": int, "x": float, "ok": bool})


def test_cells_round_trip_with_their_types(tmp_path: Path) -> None:
    path = tmp_path / "t.csv"
    rows = [
        {"name": "a,b", "n": 3, "x": 0.1 + 0.2, "ok": True},
        {"name": None, "n": None, "x": math.nan, "ok": False},
        {"name": "c", "n": np.int64(7), "x": np.float64(math.inf), "ok": np.bool_(True)},
    ]
    store, done = ResultStore.open(path, SCHEMA.columns)
    assert done == set()
    for r in rows:
        store.append(r)
    store.close()
    assert path.read_text().splitlines() == [
        "name,n,x,ok",
        '"a,b",3,0.30000000000000004,true',
        ",,,false",
        "c,7,inf,true",
    ]
    back = list(read_table(path, SCHEMA))
    assert back == [
        {"name": "a,b", "n": 3, "x": 0.30000000000000004, "ok": True},
        {"name": None, "n": None, "x": None, "ok": False},
        {"name": "c", "n": 7, "x": math.inf, "ok": True},
    ]
    assert type(back[2]["n"]) is int and type(back[2]["ok"]) is bool
    assert math.isnan(number(back[1], "x")) and number(back[0], "n") == 3.0
    with pytest.raises(TypeError, match="column ok"):
        number(back[0], "ok")
    _, done = ResultStore.open(path, SCHEMA.columns)
    assert done == {"a,b", "", "c"}


def test_a_cell_of_the_wrong_type_names_its_line_and_column(tmp_path: Path) -> None:
    path = tmp_path / "t.csv"
    path.write_text("name,n,x,ok\na,1,2.0,true\nb,2,3.0,True\n")
    with pytest.raises(InputFormatError, match=r"t.csv, line 3: column ok: expected a bool cell"):
        list(read_table(path, SCHEMA))
    path.write_text("name,n,x,ok\na,1.5,2.0,true\n")
    with pytest.raises(InputFormatError, match="line 2: column n: expected a int cell"):
        list(read_table(path, SCHEMA))
    path.write_text("name,n,x\n")
    with pytest.raises(InputFormatError, match="line 1: damaged header, or another table's"):
        list(read_table(path, SCHEMA))


def test_values_are_checked_against_their_column() -> None:
    assert typed(2.0, int, "n") == 2 and typed(2, float, "x") == 2.0 and typed((1.0, 2), str, "s") == "1.0;2"
    assert typed(math.nan, float, "x") is None
    for value, tp in ((2.5, int), (True, int), (1, bool), ("1", float)):
        with pytest.raises(ConfigError, match="column c holds"):
            typed(value, tp, "c")
    with pytest.raises(TypeError):
        to_cell(object())
    with pytest.raises(ConfigError, match="not one of bool"):
        TableSchema({"c": list})


def test_keep_rows_rewrites_without_the_rejected(tmp_path: Path) -> None:
    path = tmp_path / "t.csv"
    store, _ = ResultStore.open(path, SCHEMA.columns)
    for i in range(4):
        store.append({"name": f"r{i}", "n": i, "x": float(i), "ok": i % 2 == 0})
    store.close()
    assert keep_rows(path, SCHEMA, lambda r: r["ok"] is True) == 2
    assert [r["name"] for r in read_table(path, SCHEMA)] == ["r0", "r2"]


def _square(x: int) -> dict[str, object]:
    if x == 3:
        raise ValueError("three is refused")
    return {"x": x, "y": x * x, "failure": None}


def _failed(x: int, reason: str) -> dict[str, object]:
    return {"x": x, "y": None, "failure": reason}


def test_a_failing_task_becomes_its_failure_row() -> None:
    job = Job(run=_square, failed=_failed)
    rows = list(SerialExecutor().map_unordered(job, range(5)))
    assert [r["y"] for r in rows] == [0, 1, 4, None, 16]
    assert rows[3]["failure"] == "ValueError: three is refused"
    assert failure_reason(ConfigError("bad\n  value")) == "bad value"
