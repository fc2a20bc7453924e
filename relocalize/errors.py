"""The one exception hierarchy of the project.

Every error a user can trigger is a :class:`RelocalizeError`. Messages say what was expected, what was
found and where (file, line, record, frame). The CLI turns these into one line and a non-zero exit.
"""

from __future__ import annotations

from pathlib import Path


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
