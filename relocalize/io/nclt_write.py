"""Writing a session in the project's NCLT layout (:func:`write_session`); :mod:`relocalize.io.nclt` reads
it back exactly. The layout is described in docs/formats.md.
"""

from __future__ import annotations

import logging
import re
from collections.abc import Iterable, Mapping
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from relocalize.errors import DataError
from relocalize.io.atomic import atomic_write, write_bytes_atomic
from relocalize.io.csvfiles import write_events, write_measurements
from relocalize.io.nclt_layout import (
    ODOMETRY_100HZ,
    ODOMETRY_COV_100HZ,
    ODOMETRY_COV_REL,
    ODOMETRY_REL,
    PLANAR_INDEX,
    TRIU6_COLS,
    TRIU6_ROWS,
)
from relocalize.progress import progress as shown
from relocalize.types import Odometry, Session

log = logging.getLogger(__name__)

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

# Variances the writer gives z, roll and pitch so that the written 6×6 is positive definite (m², rad²).
TINY_VARIANCE = 1e-12
_SAFE_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]*")


def _six_dof_lines(utime: IntArray, pose: FloatArray) -> Iterable[str]:
    """Rows ``utime,x,y,0.0,0.0,0.0,θ`` (repr floats: they read back exactly)."""
    for k in range(utime.shape[0]):
        x, y, theta = float(pose[k, 0]), float(pose[k, 1]), float(pose[k, 2])
        yield f"{int(utime[k])},{x!r},{y!r},0.0,0.0,0.0,{theta!r}\n"


def _cov_lines(utime: IntArray, planar: FloatArray | None) -> Iterable[str]:
    """Rows ``utime`` + the 21 upper-triangle entries of the 6×6 holding ``planar`` (x, y, yaw) and
    :data:`TINY_VARIANCE` for z, roll and pitch; all zero when ``planar`` is None."""
    tiny = "0.0" if planar is None else repr(TINY_VARIANCE)
    slot_of = {(int(i), int(j)): k for k, (i, j) in enumerate(zip(TRIU6_ROWS, TRIU6_COLS, strict=True))}
    template = ["0.0"] * 21
    for i in (2, 3, 4):
        template[slot_of[(i, i)]] = tiny
    slots = [
        (a, b, slot_of[(int(PLANAR_INDEX[a]), int(PLANAR_INDEX[b]))]) for a in range(3) for b in range(a, 3)
    ]
    for k in range(utime.shape[0]):
        fields = list(template)
        if planar is not None:
            for a, b, s in slots:
                fields[s] = repr(float(planar[k, a, b]))
        yield f"{int(utime[k])}," + ",".join(fields) + "\n"


def _write_lines(path: Path, lines: Iterable[str]) -> None:
    with atomic_write(path) as f:
        chunk: list[str] = []
        for line in lines:
            chunk.append(line)
            if len(chunk) >= 8192:
                f.write("".join(chunk))
                chunk.clear()
        f.write("".join(chunk))


def _require_finite_covariance(name: str, covariance: FloatArray) -> None:
    bad = np.flatnonzero(~np.isfinite(covariance).all(axis=(1, 2)))
    if bad.size:
        raise DataError(f"{name}: covariance of row {int(bad[0])} is not finite; it cannot be written")


def _write_odometry(folder: Path, odometry: Mapping[str, Odometry]) -> None:
    by_kind: dict[str, Odometry] = {}
    for name, stream in odometry.items():
        if stream.kind in by_kind:
            raise DataError(
                f"odometry streams {by_kind[stream.kind].name!r} and {name!r} are both {stream.kind}; "
                "the NCLT layout holds one of each kind"
            )
        by_kind[stream.kind] = stream
    for kind, stream in by_kind.items():
        mu_name, cov_name = (
            (ODOMETRY_100HZ, ODOMETRY_COV_100HZ) if kind == "absolute" else (ODOMETRY_REL, ODOMETRY_COV_REL)
        )
        if stream.step_covariance is not None:
            _require_finite_covariance(stream.name, stream.step_covariance)
        _write_lines(folder / mu_name, _six_dof_lines(stream.utime, stream.pose))
        if stream.step_covariance is not None:
            _write_lines(folder / cov_name, _cov_lines(stream.utime, stream.step_covariance))
        elif stream.covariance_source == "zero":
            _write_lines(folder / cov_name, _cov_lines(stream.utime, None))


def _write_images(root: Path, session: Session, progress: bool) -> None:
    import cv2

    for camera, stream in sorted(session.images.items()):
        folder = root / "images" / session.name / "lb3" / f"Cam{int(camera)}"
        frames: Iterable[int] = range(len(stream))
        if progress:
            frames = shown(frames, desc=f"Cam{camera}", unit="frame", enabled=True)
        for i in frames:
            image = np.asarray(stream.load(i))
            if image.dtype != np.uint8 or image.ndim != 3 or image.shape[2] != 3:
                raise DataError(
                    f"images (camera {camera}): frame {i} must be an (H, W, 3) uint8 array, "
                    f"got {image.dtype} {image.shape}"
                )
            stored = cv2.rotate(cv2.cvtColor(image, cv2.COLOR_RGB2BGR), cv2.ROTATE_90_COUNTERCLOCKWISE)
            ok, encoded = cv2.imencode(".tiff", stored)
            if not ok:
                raise DataError(f"images (camera {camera}): frame {i} could not be encoded as TIFF")
            write_bytes_atomic(folder / f"{int(stream.utime[i])}.tiff", encoded.tobytes())


def write_session(root: str | Path, session: Session, *, progress: bool = False) -> None:
    """Write ``session`` in the project's NCLT layout (docs/formats.md §1.9) under ``root``.

    Writes ``groundtruth_<name>.csv``, ``cov_<name>.csv`` (ground-truth nodes), ``sensor_data/<name>/``
    odometry files (an absolute stream as ``odometry_mu_100hz.csv`` + ``odometry_cov_100hz.csv``, a
    relative one as ``odometry_mu.csv`` + ``odometry_cov.csv``; per-step covariances as 6×6 upper
    triangles), ``images/<name>/lb3/Cam<k>/<utime>.tiff`` (stored rotated 90° counter-clockwise from
    upright, as NCLT stores them), ``measurements_<name>.csv`` and ``events_<name>.csv``, each only when
    the session has it. Planar poses become 6-DoF rows with z = roll = pitch = 0. Every file is written
    atomically; ``read_session`` reads the result back exactly.

    Args:
        root: output folder (created).
        session: at least one odometry stream; images are rendered through their loaders.
        progress: show a tqdm progress bar while writing images.

    Raises:
        DataError: no odometry, two streams of the same kind, an unsafe session name, or a frame that
            is not an (H, W, 3) uint8 array.
    """
    base = Path(root)
    name = session.name
    if _SAFE_NAME.fullmatch(name) is None or name.endswith(("_sen", "_lb3")):
        raise DataError(f"session name {name!r} cannot be a file name (letters, digits and _.- only)")
    if not session.odometry:
        raise DataError(f"session {name}: no odometry stream to write")
    _write_odometry(base / "sensor_data" / name, session.odometry)
    if session.groundtruth is not None:
        _write_lines(
            base / f"groundtruth_{name}.csv",
            _six_dof_lines(session.groundtruth.utime, session.groundtruth.pose),
        )
    if session.groundtruth_node_utimes is not None:
        node_utime = np.asarray(session.groundtruth_node_utimes, dtype=np.int64)
        node_cov = session.groundtruth_node_covariance
        if node_cov is None or np.shape(node_cov) != (node_utime.size, 3, 3):
            raise DataError(f"session {name}: groundtruth_node_covariance must be ({node_utime.size}, 3, 3)")
        node_cov = np.asarray(node_cov, dtype=np.float64)
        _require_finite_covariance("groundtruth_node_covariance", node_cov)
        _write_lines(base / f"cov_{name}.csv", _cov_lines(node_utime, node_cov))
    if session.measurements is not None:
        write_measurements(base / f"measurements_{name}.csv", session.measurements)
    if session.events is not None:
        write_events(base / f"events_{name}.csv", session.events)
    _write_images(base, session, progress)
    log.info("wrote session %s under %s", name, base)
