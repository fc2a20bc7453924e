"""Shared parsing of the text tables every reader of the project uses.

Two shapes of file:

- headerless numeric CSV (NCLT): parsed by numpy's C parser in one call, columnar; when that parser
  refuses a file, a line-by-line pass finds the first bad line and names it;
- CSV with a header row (the project's own files): split into string columns, converted per column,
  with empty fields allowed only where the schema allows them.

Every problem is an :class:`~relocalize.errors.InputFormatError` naming the file, the 1-based line and
what was expected. Nothing here substitutes a value.
"""

from __future__ import annotations

import io
import re
import warnings
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from relocalize.errors import InputFormatError, MissingInputError, quoted
from relocalize.geometry import is_psd

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

# A decimal number as a CSV field may hold it (Python's float() also accepts '1_0', which we do not).
# Possessive quantifiers (``\d++``): a long run of digits that is not a number fails at once instead of
# backtracking (``\d+\.?\d*`` took hours on a 20 MB field).
_NUMBER = re.compile(
    r"\s*+[+-]?(?:(?:\d++(?:\.\d*+)?|\.\d++)(?:[eE][+-]?\d++)?|nan|inf|infinity)\s*+", re.IGNORECASE
)
_MAX_EXACT_INT = 2**53


def read_bytes(path: str | Path, what: str = "file") -> bytes:
    """The bytes of ``path``; a missing file is a :class:`MissingInputError`, an unreadable one an
    :class:`InputFormatError`."""
    p = Path(path)
    try:
        return p.read_bytes()
    except FileNotFoundError:
        raise MissingInputError(f"{p}: {what} not found") from None
    except IsADirectoryError:
        raise InputFormatError(p, f"expected a {what}, found a directory") from None
    except OSError as e:
        raise InputFormatError(p, f"cannot read the {what}: {e.strerror or e}") from None


def decode_text(path: str | Path, data: bytes) -> str:
    """UTF-8 text of ``data`` with a leading BOM removed and CRLF turned into LF."""
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as e:
        line = data[: e.start].count(b"\n") + 1
        raise InputFormatError(path, f"not UTF-8 text (byte 0x{data[e.start]:02x})", line=line) from None
    if text.startswith("\ufeff"):
        text = text[1:]
    if "\r" in text:
        text = text.replace("\r\n", "\n")
        if "\r" in text:
            line = text[: text.index("\r")].count("\n") + 1
            raise InputFormatError(path, "stray carriage return (expected LF or CRLF line ends)", line=line)
    if "\x00" in text:
        line = text[: text.index("\x00")].count("\n") + 1
        raise InputFormatError(path, "NUL byte in a text file", line=line)
    return text


def read_text(path: str | Path, what: str = "file") -> str:
    """:func:`read_bytes` then :func:`decode_text`."""
    return decode_text(path, read_bytes(path, what))


def split_lines(text: str) -> list[str]:
    """Lines of ``text`` without the final empty line a trailing newline leaves."""
    lines = text.split("\n")
    if lines and lines[-1] == "":
        lines.pop()
    return lines


def parse_number(path: str | Path, field: str, line: int, column: str) -> float:
    """One CSV field as a float, or an error naming the line and column."""
    if _NUMBER.fullmatch(field) is None:
        raise InputFormatError(path, f"column {column}: expected a number, found {quoted(field)}", line=line)
    return float(field)


def parse_numeric_table(
    path: str | Path, text: str, columns: Sequence[str], *, first_line: int = 1
) -> FloatArray:
    """A headerless comma-separated numeric table as an (N, len(columns)) float64 array.

    Row i of the result is line ``first_line + i`` of the file. Blank lines are errors (except the
    newline ending the file). NaN and inf are parsed; the caller decides what they mean.

    Raises:
        InputFormatError: an empty table, a wrong field count or a non-numeric field, naming the line.
    """
    ncols = len(columns)
    if not text or text.isspace():
        raise InputFormatError(path, f"empty file; expected rows of {ncols} comma-separated numbers")
    nlines = text.count("\n") + (0 if text.endswith("\n") else 1)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            table = np.loadtxt(
                io.StringIO(text), delimiter=",", dtype=np.float64, comments=None, ndmin=2, encoding=None
            )
    except (ValueError, TypeError, OverflowError, IndexError):
        _locate_numeric_error(path, split_lines(text), columns, first_line)
        raise InputFormatError(path, f"cannot parse as rows of {ncols} comma-separated numbers") from None
    if table.shape != (nlines, ncols):
        _locate_numeric_error(path, split_lines(text), columns, first_line)
        raise InputFormatError(path, f"expected {nlines} rows of {ncols} numbers, parsed {table.shape}")
    return np.asarray(table, dtype=np.float64)


def parse_numeric_file(path: str | Path, columns: Sequence[str], what: str = "file") -> FloatArray:
    """:func:`parse_numeric_table` of a file, letting numpy's C parser read the file itself (no copy of
    the text in Python); the text is decoded and checked line by line only when that parser refuses it.

    Raises:
        MissingInputError: the file is absent.
        InputFormatError: as :func:`parse_numeric_table`, or text that is not UTF-8.
    """
    data = read_bytes(path, what)
    ncols = len(columns)
    if not data or data.isspace():
        raise InputFormatError(path, f"empty file; expected rows of {ncols} comma-separated numbers")
    nlines = data.count(b"\n") + (0 if data.endswith(b"\n") else 1)
    table = None
    if b"\r" not in data and b"\x00" not in data:
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                table = np.loadtxt(
                    Path(path), delimiter=",", dtype=np.float64, comments=None, ndmin=2, encoding="utf-8-sig"
                )
        except (ValueError, TypeError, OverflowError, IndexError, UnicodeDecodeError):
            table = None
    if table is not None and table.shape == (nlines, ncols):
        return np.asarray(table, dtype=np.float64)
    return parse_numeric_table(path, decode_text(path, data), columns)


def _locate_numeric_error(
    path: str | Path, lines: list[str], columns: Sequence[str], first_line: int
) -> None:
    """Raise an error naming the first line that is not ``len(columns)`` numbers; return if none is."""
    ncols = len(columns)
    for i, raw in enumerate(lines):
        line = first_line + i
        fields = raw.split(",")
        if raw.strip() == "":
            raise InputFormatError(path, f"empty line; expected {ncols} comma-separated numbers", line=line)
        if len(fields) != ncols:
            raise InputFormatError(
                path,
                f"expected {ncols} comma-separated fields ({','.join(columns)}), found {len(fields)}",
                line=line,
            )
        for name, field in zip(columns, fields, strict=True):
            parse_number(path, field, line, name)


def utime_column(
    path: str | Path, values: FloatArray, *, first_line: int = 1, strict: bool = True
) -> IntArray:
    """A float column of microsecond times as int64, checked integral, exact and increasing.

    Args:
        values: (N,) parsed floats; row i is line ``first_line + i``.
        strict: require strictly increasing times (else non-decreasing).

    Raises:
        InputFormatError: naming the first line whose utime is not a finite integer below 2**53 or is
            not after the previous one (a duplicate or a step back).
    """
    bad = np.flatnonzero(~np.isfinite(values) | (np.abs(values) >= _MAX_EXACT_INT))
    if bad.size == 0:
        bad = np.flatnonzero(values != np.round(values))
    if bad.size:
        i = int(bad[0])
        raise InputFormatError(
            path,
            f"utime must be an integer count of microseconds, found {float(values[i])}",
            line=first_line + i,
        )
    utime = values.astype(np.int64)
    check_increasing(path, utime, first_line=first_line, strict=strict)
    return utime


def check_increasing(path: str | Path, utime: IntArray, *, first_line: int = 1, strict: bool = True) -> None:
    """Raise naming the first line whose utime repeats or steps back (row i is line first_line + i)."""
    if utime.size < 2:
        return
    step = np.diff(utime)
    back = np.flatnonzero(step <= 0 if strict else step < 0)
    if back.size:
        i = int(back[0]) + 1
        what = "duplicate utime" if step[i - 1] == 0 else "utime goes back in time"
        order = "strictly increasing" if strict else "non-decreasing"
        raise InputFormatError(
            path,
            f"{what}: {int(utime[i])} after {int(utime[i - 1])} (timestamps must be {order})",
            line=first_line + i,
        )


_INTEGER = re.compile(r"\s*[+-]?\d{1,18}\s*")


def utime_fields(
    path: str | Path, fields: Sequence[str], *, first_line: int, strict: bool = True
) -> IntArray:
    """A string column of integer microsecond times as int64, checked increasing.

    Raises:
        InputFormatError: naming the first line whose field is not an integer, or out of order.
    """
    out = np.empty(len(fields), dtype=np.int64)
    for i, field in enumerate(fields):
        if _INTEGER.fullmatch(field) is None:
            raise InputFormatError(
                path,
                f"column utime: expected an integer count of microseconds, found {quoted(field)}",
                line=first_line + i,
            )
        out[i] = int(field)
    check_increasing(path, out, first_line=first_line, strict=strict)
    return out


def require_finite(
    path: str | Path, table: FloatArray, columns: Sequence[str], *, first_line: int = 1
) -> None:
    """Raise naming the first line and column of ``table`` (N, C) that holds NaN or ±inf."""
    finite = np.isfinite(table)
    if finite.all():
        return
    rows, cols = np.nonzero(~finite)
    i, j = int(rows[0]), int(cols[0])
    raise InputFormatError(
        path,
        f"column {columns[j]}: expected a finite number, found {quoted(float(table[i, j]))}",
        line=first_line + i,
    )


def read_header_table(path: str | Path, header: Sequence[str], what: str) -> tuple[list[list[str]], int]:
    """A CSV file with exactly the header ``header``, split into string columns.

    Returns:
        (columns, first_line): ``columns[j]`` holds column j's fields for every data row; data row i is
        line ``first_line + i`` of the file.

    Raises:
        MissingInputError: the file is absent.
        InputFormatError: the file is empty, the header differs, or a row has the wrong field count.
    """
    lines = split_lines(read_text(path, what))
    expected = ",".join(header)
    if not lines:
        raise InputFormatError(path, f"empty file; expected the header {expected!r}", line=1)
    if lines[0].strip() != expected:
        raise InputFormatError(path, f"expected the header {expected!r}, found {quoted(lines[0])}", line=1)
    rows = [ln.split(",") for ln in lines[1:]]
    for i, fields in enumerate(rows):
        if len(fields) != len(header):
            what_found = "an empty line" if lines[i + 1].strip() == "" else f"{len(fields)} fields"
            raise InputFormatError(
                path,
                f"expected {len(header)} comma-separated fields ({expected}), found {what_found}",
                line=i + 2,
            )
    columns = [list(c) for c in zip(*rows, strict=True)] if rows else [[] for _ in header]
    return columns, 2


def float_column(
    path: str | Path, fields: Sequence[str], name: str, *, first_line: int, allow_empty: bool = False
) -> FloatArray:
    """One string column as float64: finite numbers, and NaN for empty fields where ``allow_empty``.

    Raises:
        InputFormatError: naming the first line whose field is empty (when not allowed), not a number,
            or not finite.
    """
    out = np.full(len(fields), np.nan)
    for i, field in enumerate(fields):
        if field.strip() == "":
            if not allow_empty:
                raise InputFormatError(
                    path, f"column {name}: expected a number, found an empty field", line=first_line + i
                )
            continue
        value = parse_number(path, field, first_line + i, name)
        if not np.isfinite(value):
            raise InputFormatError(
                path,
                f"column {name}: expected a finite number, found {quoted(field.strip())}",
                line=first_line + i,
            )
        out[i] = value
    return out


def format_float(value: float) -> str:
    """The shortest text that reads back as exactly ``value`` (Python's repr); empty for NaN."""
    return "" if value != value else repr(float(value))


def psd_mask(covariance: FloatArray, tol: float = 0.0) -> NDArray[np.bool_]:
    """(N,) whether each symmetric (N, k, k) matrix, k ≤ 3, is positive semi-definite, by its principal
    minors (all ≥ −tol·sᵐ for an m×m minor, s the largest |entry|): elementwise, no eigen-decomposition.
    Symmetry is not checked here."""
    c = covariance
    k = c.shape[-1]
    if k > 3:
        raise ValueError("psd_mask handles matrices up to 3×3")
    scale = np.max(np.abs(c.reshape(c.shape[0], -1)), axis=1) if c.shape[0] else np.zeros(0)
    d = np.diagonal(c, axis1=1, axis2=2)
    ok = np.all(d >= -tol * scale[:, None], axis=1)
    for i in range(k):
        for j in range(i + 1, k):
            ok &= d[:, i] * d[:, j] - c[:, i, j] * c[:, j, i] >= -tol * scale**2
    if k == 3:
        det = (
            c[:, 0, 0] * (c[:, 1, 1] * c[:, 2, 2] - c[:, 1, 2] * c[:, 2, 1])
            - c[:, 0, 1] * (c[:, 1, 0] * c[:, 2, 2] - c[:, 1, 2] * c[:, 2, 0])
            + c[:, 0, 2] * (c[:, 1, 0] * c[:, 2, 1] - c[:, 1, 1] * c[:, 2, 0])
        )
        ok &= det >= -tol * scale**3
    return np.asarray(ok)


def require_psd(
    path: str | Path, covariance: FloatArray, *, lines: IntArray, what: str = "covariance", tol: float = 1e-9
) -> None:
    """Raise naming the first line whose (…, k, k) matrix is not symmetric positive semi-definite.

    Args:
        covariance: (N, k, k) matrices, one per row; NaN-free.
        lines: (N,) 1-based line number of each row.
        tol: relative tolerance on symmetry and on the smallest eigenvalue.
    """
    if covariance.shape[0] == 0:
        return
    c3 = covariance
    scale = np.maximum(np.max(np.abs(c3.reshape(c3.shape[0], -1)), axis=1), 1e-300)
    sym = np.max(np.abs(c3 - np.swapaxes(c3, -1, -2)).reshape(c3.shape[0], -1), axis=1) <= tol * scale
    fast = sym & psd_mask(c3, tol) if c3.shape[-1] <= 3 else np.zeros(c3.shape[0], dtype=bool)
    if fast.all():
        return
    ok = fast.copy()
    ok[~fast] = is_psd(covariance[~fast], tol=tol)
    if ok.all():
        return
    i = int(np.flatnonzero(~ok)[0])
    c = covariance[i]
    eig = np.linalg.eigvalsh(0.5 * (c + c.T)) if np.all(np.isfinite(c)) else c.diagonal()
    raise InputFormatError(
        path,
        f"{what} is not symmetric positive semi-definite (eigenvalues {np.array2string(eig, precision=3)}, "
        f"relative tolerance {tol:g})",
        line=int(lines[i]),
    )
