"""Atomic file writes (a result file is either complete or absent) and the up-front check of an output
folder (:func:`check_output_dir`)."""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import IO

from relocalize.errors import ConfigError


@contextlib.contextmanager
def atomic_write(path: str | Path, mode: str = "w", *, newline: str | None = "") -> Iterator[IO[str]]:
    """Open a temporary file beside ``path``; on success fsync and rename it over ``path``.

    On an exception the temporary file is removed and ``path`` is left as it was.
    Use ``mode="wb"`` for binary files (``newline`` is then ignored).
    """
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent)
    try:
        # mkstemp creates the file 0600; a result file gets the usual permissions (0666 less the umask).
        os.chmod(tmp, 0o666 & ~_umask())
        f = os.fdopen(fd, mode) if "b" in mode else os.fdopen(fd, mode, encoding="utf-8", newline=newline)
        with f:
            yield f  # type: ignore[misc]
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, target)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def write_text_atomic(path: str | Path, text: str) -> None:
    """Write ``text`` to ``path`` atomically (UTF-8, newlines as given)."""
    with atomic_write(path) as f:
        f.write(text)


def write_bytes_atomic(path: str | Path, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically."""
    with atomic_write(path, "wb") as f:
        f.write(data)  # type: ignore[arg-type]


def check_output_dir(
    path: str | Path,
    *,
    files: Iterable[str] = (),
    folders: Iterable[str] = (),
    flag: str = "--out",
) -> Path:
    """Check, before anything is written, that ``path`` can be a command's output folder.

    Nothing is created: a probe file is made and removed in ``path`` (or, when ``path`` does not exist
    yet, in the nearest folder above it that does), which catches read-only and immutable folders and
    pseudo file systems such as /proc.

    Args:
        path: the output folder (the value of ``flag``).
        files: names of the files the command writes directly in ``path``; none may be a folder.
        folders: names of the folders the command writes in ``path``; none may be a file.
        flag: the option named in the messages.

    Returns:
        ``path`` as a Path.

    Raises:
        ConfigError: an empty path, a path that is a file or lies under one, a folder in which no file
            can be created, or an output name already taken by the other kind of entry.
    """
    if not str(path).strip():
        raise ConfigError(f"{flag}: empty path; name a folder (. for the working directory)")
    out = Path(path)
    where = f"{flag} {out}"
    if out.is_symlink() and not out.exists():
        raise ConfigError(f"{where}: a symbolic link to {os.readlink(out)}, which does not exist")
    if out.exists() and not out.is_dir():
        raise ConfigError(f"{where}: this is a file, not a folder; choose another {flag}")
    existing = out
    while not existing.exists():
        existing = existing.parent
    if not existing.is_dir():
        raise ConfigError(f"{where}: {existing} is a file, so no folder can be made under it")
    _probe_writable(existing, where)
    if out.is_dir():
        for name in files:
            if (out / name).is_dir():
                raise ConfigError(
                    f"{where}: {out / name} is a folder, but this command writes a file of that name; "
                    f"move it or choose another {flag}"
                )
        for name in folders:
            if (out / name).exists() and not (out / name).is_dir():
                raise ConfigError(
                    f"{where}: {out / name} is a file, but this command writes a folder of that name; "
                    f"move it or choose another {flag}"
                )
    return out


def _probe_writable(folder: Path, where: str) -> None:
    try:
        fd, probe = tempfile.mkstemp(prefix=".relocalize-probe-", dir=folder)
    except OSError as e:
        reason = e.strerror or type(e).__name__
        raise ConfigError(
            f"{where}: cannot create files in {folder} ({reason}: read-only, immutable or not a real "
            "folder); choose a writable folder"
        ) from None
    os.close(fd)
    os.unlink(probe)


@contextlib.contextmanager
def removing_new_files_on_error(folder: str | Path) -> Iterator[None]:
    """Leave ``folder`` as it was when the block fails: remove the files created in it, and the folder
    itself when the block created it and it is left empty.

    Only an ``Exception`` cleans up; a ``KeyboardInterrupt`` keeps what was written (an interrupted
    command keeps its partial results and says where). Files that existed before are not touched (a
    file replaced atomically keeps its new content). Sub-folders are left alone.
    """
    out = Path(folder)
    existed = out.is_dir()
    before = set(os.listdir(out)) if existed else set()
    try:
        yield
    except Exception:
        if out.is_dir():
            for name in set(os.listdir(out)) - before:
                entry = out / name
                if entry.is_file() and not entry.is_symlink():
                    with contextlib.suppress(OSError):
                        entry.unlink()
            if not existed:
                with contextlib.suppress(OSError):
                    out.rmdir()  # only when empty
        raise
