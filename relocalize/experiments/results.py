"""Result tables: CSV files appended a row at a time, read back with typed cells.

One cell format for every table the experiments write (a sweep's ``results.csv``, the kidnap study's
``events.csv`` and ``runs.csv``): empty for a missing value (None, or a NaN float), ``true``/``false``
for booleans, floats by ``repr`` (exact round trip, ``inf`` as ``inf``), integers and strings as they are,
a list as its items joined by ``;``. A table's :class:`TableSchema` gives each column's type;
:func:`read_table` checks the header and returns bool, int, float, str or None (empty) cells, so no
reader re-parses strings.

:class:`ResultStore` appends rows durably (flush and fsync per row, the header once). Opening an existing
table checks its header, drops a partial last line left by a crash and returns the keys already
recorded, so that an interrupted study resumes where it stopped.
"""

from __future__ import annotations

import csv
import io
import logging
import math
import os
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

import numpy as np

from relocalize.errors import ConfigError, InputFormatError
from relocalize.io.atomic import write_text_atomic

logger = logging.getLogger(__name__)

#: A typed cell: what :func:`read_table` returns for one column of one row.
Cell = bool | int | float | str | None
#: The types a column can hold.
COLUMN_TYPES: tuple[type[Any], ...] = (bool, int, float, str)


@dataclass(frozen=True)
class TableSchema:
    """The columns of a result table, in order, each with the type of its cells.

    Attributes:
        types: column name → ``bool``, ``int``, ``float`` or ``str``, in column order.
    """

    types: Mapping[str, type[Any]]

    def __post_init__(self) -> None:
        for name, tp in self.types.items():
            if tp not in COLUMN_TYPES:
                raise ConfigError(f"column {name}: type {tp!r} is not one of bool, int, float, str")

    @property
    def columns(self) -> tuple[str, ...]:
        return tuple(self.types)


def to_cell(value: Any) -> str:
    """A value as a cell of the format above (numpy scalars as their Python values).

    Raises:
        TypeError: a value that is none of None, bool, int, float, str, or a list or tuple of them.
    """
    if isinstance(value, np.generic):  # a numpy scalar (np.float64 is a float whose repr names numpy)
        value = value.item()
    if value is None:
        return ""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return "" if math.isnan(value) else repr(value)
    if isinstance(value, (int, str)):
        return str(value)
    if isinstance(value, (list, tuple)):
        return ";".join(to_cell(v) for v in value)
    raise TypeError(f"cannot write {value!r} to a result table")


def typed(value: Any, tp: type[Any], column: str) -> Cell:
    """``value`` as a cell of type ``tp`` (what reading its written cell back gives).

    Integral floats are accepted for an ``int`` column and integers for a ``float`` one; NaN is None;
    any other value in a ``str`` column is its cell text (a list's items joined by ``;``).

    Raises:
        ConfigError: a value that does not fit the column, naming it.
    """
    if isinstance(value, np.generic):
        value = value.item()  # a numpy scalar
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return None
    if tp is bool and isinstance(value, bool):
        return value
    if tp is int and not isinstance(value, bool):
        if isinstance(value, int):
            return value
        if isinstance(value, float) and value.is_integer():
            return int(value)
    if tp is float and isinstance(value, (int, float)) and not isinstance(value, bool):
        return float(value)
    if tp is str and isinstance(value, (str, bool, int, float, list, tuple)):
        return value if isinstance(value, str) else to_cell(value)
    raise ConfigError(f"column {column} holds {tp.__name__} values, got {value!r}")


def parse_cell(text: str, tp: type[Any]) -> Cell:
    """One cell read back as ``tp`` (empty → None).

    Raises:
        ValueError: text that is not a value of ``tp`` in the format above.
    """
    if text == "":
        return None
    if tp is bool:
        if text not in ("true", "false"):
            raise ValueError(f"expected true or false, found {text!r}")
        return text == "true"
    if tp is int:
        return int(text)
    if tp is float:
        return float(text)
    return text


def check_header(
    path: Path, header: Sequence[str] | None, columns: Sequence[str], *, owner: str = "table"
) -> None:
    """Raise :class:`InputFormatError` (line 1) unless ``header`` is ``columns`` (``owner``: what the
    table belongs to, as the message names it: "damaged header, or another sweep's")."""
    if header is not None and tuple(header) == tuple(columns):
        return
    found = ",".join(header) if header is not None else "an empty file"
    found = found if len(found) <= 200 else found[:200] + "…"
    raise InputFormatError(
        path,
        f"damaged header, or another {owner}'s: expected {','.join(columns)}; found {found}; "
        "repair line 1 or move the table away",
        line=1,
    )


def read_table(path: str | Path, schema: TableSchema, *, owner: str = "table") -> Iterator[dict[str, Cell]]:
    """Stream the rows of a result table as dicts of typed cells (the paired reader of
    :class:`ResultStore`).

    Raises:
        InputFormatError: a header that is not ``schema``'s, a row of the wrong width, or a cell that is
            not of its column's type (naming the line and column).
    """
    p = Path(path)
    types = list(schema.types.items())
    with p.open(encoding="utf-8", newline="") as f:
        reader = csv.reader(f)
        check_header(p, next(reader, None), schema.columns, owner=owner)
        for cells in reader:
            if len(cells) != len(types):
                raise InputFormatError(
                    p, f"expected {len(types)} fields, got {len(cells)}", line=reader.line_num
                )
            row: dict[str, Cell] = {}
            for (name, tp), text in zip(types, cells, strict=True):
                try:
                    row[name] = parse_cell(text, tp)
                except ValueError as e:
                    raise InputFormatError(
                        p, f"column {name}: expected a {tp.__name__} cell: {e}", line=reader.line_num
                    ) from None
            yield row


def read_keys(path: str | Path, columns: Sequence[str], key: str, *, owner: str = "table") -> set[str]:
    """The ``key`` cells of a result table, checking its header and the width of every row.

    Raises:
        InputFormatError: a header that is not ``columns`` (damaged, or another table's), or a row of the
            wrong width.
    """
    p = Path(path)
    at = list(columns).index(key)
    keys: set[str] = set()
    with p.open(encoding="utf-8", newline="") as f:
        reader = csv.reader(f)
        header = next(reader, None)
        if header is None:
            return keys
        check_header(p, header, columns, owner=owner)
        for row in reader:
            if len(row) != len(columns):
                raise InputFormatError(
                    p, f"expected {len(columns)} fields, got {len(row)}", line=reader.line_num
                )
            keys.add(row[at])
    return keys


def write_table(path: str | Path, columns: Sequence[str], rows: Iterable[Mapping[str, Any]]) -> None:
    """``rows`` as one CSV written atomically (header first), cells in the format above."""
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(columns)
    writer.writerows([to_cell(r.get(k)) for k in columns] for r in rows)
    write_text_atomic(path, buffer.getvalue())


def keep_rows(path: str | Path, schema: TableSchema, keep: Callable[[Mapping[str, Cell]], bool]) -> int:
    """Rewrite a table (atomically) without the rows ``keep`` rejects; returns how many were dropped.

    A study whose unit of work spans several rows (a kidnap-study session) uses it on resume to drop the
    rows of a unit that an interruption cut short, before it runs that unit again.
    """
    p = Path(path)
    rows = list(read_table(p, schema))
    kept = [r for r in rows if keep(r)]
    if len(kept) < len(rows):
        write_table(p, schema.columns, kept)
    return len(rows) - len(kept)


class ResultStore:
    """One result table, appended a row at a time (flush + fsync per row).

    Open with :meth:`open`, which creates the file with its header, or checks the header of an
    existing one, drops a partial last line and returns the keys already recorded.
    """

    def __init__(self, path: Path, columns: Sequence[str], handle: IO[str]) -> None:
        self.path = path
        self.columns = tuple(columns)
        self._f = handle
        self._buf = io.StringIO()
        self._writer = csv.writer(self._buf, lineterminator="\n")

    @classmethod
    def open(
        cls, path: str | Path, columns: Sequence[str], *, key: str | None = None, owner: str = "table"
    ) -> tuple[ResultStore, set[str]]:
        """Open (or create) the table; returns the store and the ``key`` cells (default: the first
        column's) already in it (``owner`` names the table's kind in a header error)."""
        p = Path(path)
        done: set[str] = set()
        if p.exists() and p.stat().st_size > 0:
            drop_partial_line(p)
        if p.exists() and p.stat().st_size > 0:
            done = read_keys(p, columns, key if key is not None else columns[0], owner=owner)
            f = p.open("a", encoding="utf-8", newline="")
            return cls(p, columns, f), done
        # A new table, or one whose header line was cut before its end (nothing was recorded yet): the
        # header is written whole, so that no row is ever appended without one.
        p.parent.mkdir(parents=True, exist_ok=True)
        f = p.open("w", encoding="utf-8", newline="")
        store = cls(p, columns, f)
        store._write_line(",".join(columns) + "\n")
        return store, done

    def _write_line(self, text: str) -> None:
        self._f.write(text)
        self._f.flush()
        os.fsync(self._f.fileno())

    def append(self, row: Mapping[str, Any]) -> None:
        """Write one row durably (a missing column is an empty cell)."""
        self._buf.seek(0)
        self._buf.truncate()
        self._writer.writerow([to_cell(row.get(k)) for k in self.columns])
        self._write_line(self._buf.getvalue())

    def close(self) -> None:
        self._f.close()

    def __enter__(self) -> ResultStore:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def drop_partial_line(path: Path) -> None:
    """Truncate a last line that has no newline (a row cut by a crash)."""
    with path.open("rb+") as f:
        f.seek(0, os.SEEK_END)
        size = f.tell()
        if size == 0:
            return
        f.seek(size - 1)
        if f.read(1) == b"\n":
            return
        block = min(size, 1 << 16)
        pos = size
        while pos > 0:
            start = max(0, pos - block)
            f.seek(start)
            chunk = f.read(pos - start)
            nl = chunk.rfind(b"\n")
            if nl >= 0:
                keep = start + nl + 1
                break
            pos = start
        else:
            keep = 0
        logger.warning(
            "%s: dropping a partial last line (%d bytes) left by an interruption", path, size - keep
        )
        f.truncate(keep)
        f.flush()
        os.fsync(f.fileno())


def number(row: Mapping[str, Cell], column: str) -> float:
    """The value of a numeric column of a typed row as a float, NaN where the cell is empty.

    Raises:
        TypeError: the column holds something else than numbers (a boolean or a string).
    """
    value = row.get(column)
    if value is None:
        return math.nan
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise TypeError(f"column {column} holds {value!r}, not a number")
    return float(value)
