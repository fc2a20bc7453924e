"""Progress display on stderr, the one helper every long step uses (replay, sweep, synth, train, …).

On a terminal it is a tqdm bar; when stderr is not a terminal (redirected to a file, a CI log) it prints
plain lines instead of ``\\r`` updates: one when the step starts, one at every further 10 % of the total
or 5 s (whichever comes first), and one when it ends.

Whether a bar shows is the caller's choice (``enabled``); with ``enabled=None`` it follows
:func:`showing_progress`, a scope the command line opens (``--no-progress`` and ``-q`` leave it closed),
so library functions deep in a call (the regressor's batch loop) show progress under the CLI and stay
quiet when the library is used directly.
"""

from __future__ import annotations

import contextlib
import contextvars
import sys
import time
from collections.abc import Iterable, Iterator
from typing import IO, Any, Protocol, TypeVar

T = TypeVar("T")

#: A line is printed at least every this many seconds when stderr is not a terminal (and at each 10 %).
LINE_PERIOD_S = 5.0
#: … and at every 1/LINE_STEPS of the total.
LINE_STEPS = 10

_SHOWING: contextvars.ContextVar[bool] = contextvars.ContextVar("relocalize_progress", default=False)


class Progress(Protocol):
    """What a progress display offers (a subset of tqdm's interface)."""

    def update(self, n: int = 1) -> None: ...
    def set_postfix_str(self, s: str = "", refresh: bool = True) -> None: ...
    def close(self) -> None: ...
    def __enter__(self) -> Progress: ...
    def __exit__(self, *exc: object) -> None: ...


@contextlib.contextmanager
def showing_progress(enabled: bool = True) -> Iterator[None]:
    """Within this block, progress displays asked for with ``enabled=None`` show (or not, ``enabled``)."""
    token = _SHOWING.set(enabled)
    try:
        yield
    finally:
        _SHOWING.reset(token)


def progress_enabled(enabled: bool | None = None) -> bool:
    """``enabled``, or when None whether the enclosing :func:`showing_progress` scope shows progress."""
    return _SHOWING.get() if enabled is None else bool(enabled)


def progress_bar(
    *,
    total: int | None,
    desc: str,
    unit: str,
    enabled: bool | None = None,
    initial: int = 0,
    leave: bool = True,
    file: IO[str] | None = None,
) -> Progress:
    """A progress display of ``total`` ``unit`` (None: unknown) labelled ``desc``, on ``file`` (stderr).

    A tqdm bar when the stream is a terminal, plain lines otherwise, nothing when not enabled.
    """
    stream = sys.stderr if file is None else file
    if not progress_enabled(enabled):
        return _Silent()
    if _is_terminal(stream):
        from tqdm import tqdm

        bar: Progress = tqdm(
            total=total, desc=desc, unit=unit, initial=initial, leave=leave, file=stream, dynamic_ncols=True
        )
        return bar
    return LineProgress(total=total, desc=desc, unit=unit, initial=initial, file=stream)


def progress(
    items: Iterable[T],
    *,
    total: int | None = None,
    desc: str,
    unit: str,
    enabled: bool | None = None,
    leave: bool = True,
) -> Iterator[T]:
    """``items``, advancing a :func:`progress_bar` by one per item (``total`` defaults to ``len(items)``)."""
    if total is None and hasattr(items, "__len__"):
        total = len(items)  # type: ignore[arg-type]
    bar = progress_bar(total=total, desc=desc, unit=unit, enabled=enabled, leave=leave)
    try:
        for item in items:
            yield item
            bar.update(1)
    finally:
        bar.close()


def _is_terminal(stream: IO[str]) -> bool:
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError):  # a closed or file-less stream
        return False


class _Silent:
    def update(self, n: int = 1) -> None:
        pass

    def set_postfix_str(self, s: str = "", refresh: bool = True) -> None:
        pass

    def close(self) -> None:
        pass

    def __enter__(self) -> _Silent:
        return self

    def __exit__(self, *exc: object) -> None:
        pass


class LineProgress:
    """Progress as plain lines, ``desc: 46/460 frame (10%), 1.2 s[, postfix]``, for a stream that is not
    a terminal: at the start, at every further 1/``LINE_STEPS`` of the total or ``LINE_PERIOD_S``, and at
    the end."""

    def __init__(
        self,
        *,
        total: int | None,
        desc: str,
        unit: str,
        initial: int = 0,
        file: IO[str],
        clock: Any = time.monotonic,
    ) -> None:
        self.total, self.desc, self.unit, self.n = total, desc, unit, initial
        self._file, self._clock = file, clock
        self._start = self._last_time = clock()
        self._last_step = self._step()
        self._postfix = ""
        self._closed = False
        self._print()

    def _step(self) -> int:
        return self.n * LINE_STEPS // self.total if self.total else 0

    def update(self, n: int = 1) -> None:
        self.n += n
        now = self._clock()
        step = self._step()
        if step > self._last_step or now - self._last_time >= LINE_PERIOD_S:
            self._last_step, self._last_time = step, now
            if not (self.total and self.n >= self.total):  # the end is said by close()
                self._print()

    def set_postfix_str(self, s: str = "", refresh: bool = True) -> None:
        self._postfix = s

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            self._print()

    def __enter__(self) -> LineProgress:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _print(self) -> None:
        elapsed = self._clock() - self._start
        if self.total:
            done = f"{self.n}/{self.total} {self.unit} ({100 * self.n / self.total:.0f}%)"
        else:
            done = f"{self.n} {self.unit}"
        extra = f", {self._postfix}" if self._postfix else ""
        print(f"{self.desc}: {done}, {elapsed:.1f} s{extra}", file=self._file, flush=True)
