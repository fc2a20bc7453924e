"""The one exception hierarchy of the project.

Every error a user can trigger is a :class:`RelocalizeError`. Messages say what was expected, what was
found and where (file, line, record, frame). The CLI turns these into one line and a non-zero exit.
"""

from __future__ import annotations

from pathlib import Path

#: The most characters of a value an error message quotes; a longer value is cut there and its length said.
QUOTE_LIMIT = 80


def quoted(value: object, limit: int = QUOTE_LIMIT) -> str:
    """``value`` as an error message shows it: numbers plain (``nan``, ``1e+200``, never
    ``np.float64(nan)``), text in quotes, lists and tuples element by element, and anything longer than
    ``limit`` characters cut to its first ``limit`` with ``… (N characters)`` after them."""
    ndim = getattr(value, "ndim", None)
    if ndim == 0 and callable(getattr(value, "item", None)):  # a numpy scalar
        value = value.item()  # type: ignore[attr-defined]
    elif ndim and callable(getattr(value, "tolist", None)):  # a numpy array
        value = value.tolist()  # type: ignore[attr-defined]
    if isinstance(value, str):
        if len(value) <= limit:
            return repr(value)
        return f"{value[:limit]!r}… ({len(value)} characters)"
    if isinstance(value, (list, tuple)):
        # Each element takes at least two characters: more than limit / 2 of them cannot fit anyway.
        inner = ", ".join(quoted(v, limit) for v in value[: limit // 2 + 1])
        text = f"[{inner}]" if isinstance(value, list) else f"({inner}{',' if len(value) == 1 else ''})"
        return text if len(text) <= limit else f"{text[:limit]}… ({len(value)} values)"
    text = repr(value)
    return text if len(text) <= limit else f"{text[:limit]}… ({len(text)} characters)"


class RelocalizeError(Exception):
    """Base of every error the project raises on purpose."""


class InputFormatError(RelocalizeError):
    """A file or record does not have the expected format.

    Args:
        path: the file (or stream name) that is wrong.
        message: what was expected and what was found.
        line: 1-based line number in a text file, when known.
        record: 0-based record index (MCAP message, row of an array), when known.
    """

    def __init__(
        self,
        path: str | Path,
        message: str,
        *,
        line: int | None = None,
        record: int | None = None,
    ) -> None:
        self.path = str(path)
        self.line = line
        self.record = record
        self.detail = message
        where = self.path
        if line is not None:
            where += f", line {line}"
        if record is not None:
            where += f", record {record}"
        super().__init__(f"{where}: {message}")


class MissingInputError(RelocalizeError):
    """A required file, stream or topic is absent."""


class ConfigError(RelocalizeError):
    """A configuration key or value is invalid (unknown key, wrong type, out of range)."""


class DataError(RelocalizeError):
    """In-memory data violates an invariant (shapes, monotonic time, finite values, PSD covariance)."""


class SolverError(RelocalizeError):
    """The factor-graph back end failed; names the frame and utime it happened at."""

    def __init__(self, message: str, *, frame: int | None = None, utime: int | None = None) -> None:
        self.frame = frame
        self.utime = utime
        where = []
        if frame is not None:
            where.append(f"frame {frame}")
        if utime is not None:
            where.append(f"utime {utime}")
        prefix = f"at {', '.join(where)}: " if where else ""
        super().__init__(prefix + message)


class ModelError(RelocalizeError):
    """A regressor checkpoint or model configuration is unusable (wrong head, input size, corrupt file)."""
