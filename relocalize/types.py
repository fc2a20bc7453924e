"""Columnar data types shared by every layer (numpy only).

A stream is a handful of numpy arrays, never one Python object per row: a 400,000-row odometry log is
four arrays. Time is int64 microseconds (``utime``); poses are (x, y, θ) in metres and radians with θ
wrapped to (−π, π]; covariances are (x, y, θ)-ordered 3×3 blocks. Which axes a covariance is on is part
of each type's contract, written in its docstring (see docs/conventions.md).

The constructors validate shapes, dtypes, strictly increasing time and finiteness, and raise
:class:`~relocalize.errors.DataError` naming the first offending row. They copy nothing they need not
and never mutate the caller's arrays (inputs are made read-only views' copies where converted).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from relocalize.errors import DataError

IntArray = NDArray[np.int64]
FloatArray = NDArray[np.float64]

WorldFrame = Literal["NED", "ENU"]
OdometryKind = Literal["absolute", "relative"]
MeasurementStatus = Literal["used", "down-weighted", "rejected", "kidnap", "missing"]
MEASUREMENT_STATUSES: tuple[str, ...] = ("used", "down-weighted", "rejected", "kidnap", "missing")
#: Largest |x| or |y| (m) a measurement may hold: 1e8 m is 2.5 times the Earth's circumference, beyond
#: any map (UTM northings reach 1e7 m). A larger value is a corrupt field, not a position, and its square
#: would overflow the error statistics (a silently dropped frame) long before it reached 1e300.
MAX_MEASUREMENT_COORDINATE_M = 1e8
#: Smallest eigenvalue (m², rad²; σ 1 µm or 1 µrad) of a measurement covariance the measurements reader
#: and the replay accept: the back end's default ``min_variance``, which would otherwise stand in,
#: unannounced, for a zero, −0.0 or 1e-300 variance — a missing uncertainty, not a confident one.
MIN_MEASUREMENT_VARIANCE = 1e-12


def _check_utime(name: str, utime: IntArray) -> None:
    if utime.dtype != np.int64 or utime.ndim != 1:
        raise DataError(f"{name}: utime must be a 1-D int64 array, got {utime.dtype} {utime.shape}")
    if utime.size > 1:
        steps = np.diff(utime)
        bad = np.flatnonzero(steps <= 0)
        if bad.size:
            i = int(bad[0]) + 1
            raise DataError(
                f"{name}: utime must be strictly increasing; row {i} has {int(utime[i])} "
                f"after {int(utime[i - 1])}"
            )


def _check_rows(name: str, what: str, array: FloatArray, n: int, tail: tuple[int, ...]) -> None:
    if array.shape != (n, *tail):
        raise DataError(f"{name}: {what} must have shape {(n, *tail)}, got {array.shape}")


def _first_nonfinite(array: FloatArray) -> int | None:
    rows = ~np.all(np.isfinite(array.reshape(array.shape[0], -1)), axis=1)
    idx = np.flatnonzero(rows)
    return int(idx[0]) if idx.size else None


def _as_float(a: object) -> FloatArray:
    return np.asarray(a, dtype=np.float64)


def _as_int(a: object) -> IntArray:
    return np.asarray(a, dtype=np.int64)


@dataclass(frozen=True, eq=False)
class PoseSeries:
    """Timestamped planar poses, e.g. ground truth or an estimated trajectory.

    Attributes:
        utime: (N,) int64 µs, strictly increasing.
        pose: (N, 3) world_T_body as (x, y, θ) in the log's world frame.
        covariance: (N, 3, 3) in **world axes** (x, y, θ), or None.
    """

    utime: IntArray
    pose: FloatArray
    covariance: FloatArray | None = None
    name: str = "poses"

    def __post_init__(self) -> None:
        object.__setattr__(self, "utime", _as_int(self.utime))
        object.__setattr__(self, "pose", _as_float(self.pose))
        _check_utime(self.name, self.utime)
        n = self.utime.shape[0]
        _check_rows(self.name, "pose", self.pose, n, (3,))
        bad = _first_nonfinite(self.pose) if n else None
        if bad is not None:
            raise DataError(f"{self.name}: pose row {bad} is not finite: {self.pose[bad].tolist()}")
        if self.covariance is not None:
            object.__setattr__(self, "covariance", _as_float(self.covariance))
            assert self.covariance is not None
            _check_rows(self.name, "covariance", self.covariance, n, (3, 3))

    def __len__(self) -> int:
        return int(self.utime.shape[0])

    def slice(self, index: slice | NDArray[np.bool_] | IntArray) -> PoseSeries:
        """A new series holding the selected rows."""
        cov = None if self.covariance is None else self.covariance[index]
        return PoseSeries(self.utime[index], self.pose[index], cov, name=self.name)


@dataclass(frozen=True, eq=False)
class Odometry:
    """An odometry stream, planar.

    ``kind == "absolute"``: ``pose[k]`` is odom_T_body at ``utime[k]``, integrated poses in an odometry
    frame fixed at the session start (NCLT ``odometry_mu_100hz.csv``).
    ``kind == "relative"``: ``pose[k]`` is prev_T_curr, the motion from row k−1's time to row k's time
    in the body frame at k−1 (NCLT ``odometry_mu.csv``); row 0's reference is before the log.

    Attributes:
        utime: (N,) int64 µs.
        pose: (N, 3) as above.
        step_covariance: (N, 3, 3) covariance of the increment that ends at row k, on the **end pose's
            body axes** (the tangent space a GTSAM between factor expects); row 0 of an absolute stream is
            zero. None when the log has none: the accumulator then uses its configured noise model.
        covariance_source: how ``step_covariance`` was obtained: ``"per-step"`` (read as such),
            ``"cumulative"`` (differenced from a cumulative file), ``"missing"`` or ``"zero"`` (the log's
            covariance was absent or all zero; ``step_covariance`` is None).
    """

    utime: IntArray
    pose: FloatArray
    kind: OdometryKind
    step_covariance: FloatArray | None = None
    covariance_source: str = "missing"
    name: str = "odometry"

    def __post_init__(self) -> None:
        object.__setattr__(self, "utime", _as_int(self.utime))
        object.__setattr__(self, "pose", _as_float(self.pose))
        if self.kind not in ("absolute", "relative"):
            raise DataError(f"{self.name}: kind must be 'absolute' or 'relative', got {self.kind!r}")
        _check_utime(self.name, self.utime)
        n = self.utime.shape[0]
        _check_rows(self.name, "pose", self.pose, n, (3,))
        bad = _first_nonfinite(self.pose) if n else None
        if bad is not None:
            raise DataError(f"{self.name}: pose row {bad} is not finite: {self.pose[bad].tolist()}")
        if self.step_covariance is not None:
            object.__setattr__(self, "step_covariance", _as_float(self.step_covariance))
            assert self.step_covariance is not None
            _check_rows(self.name, "step_covariance", self.step_covariance, n, (3, 3))

    def __len__(self) -> int:
        return int(self.utime.shape[0])


#: Largest number of modes one measurement may carry (a max-mixture factor evaluates every mode).
MAX_MEASUREMENT_MODES = 8


def mode_numbers(row: IntArray) -> IntArray:
    """(M,) the mode index each row of a grouped mode table must carry: 0, 1, … within each run of equal
    ``row`` (the owning measurement), restarting at every new one."""
    m = row.shape[0]
    starts = np.r_[True, row[1:] != row[:-1]] if m else np.zeros(0, dtype=bool)
    return np.arange(m) - np.maximum.accumulate(np.where(starts, np.arange(m), 0))


@dataclass(frozen=True, eq=False)
class MeasurementModes:
    """The weighted Gaussian modes of multimodal measurements (``measurement_modes_<date>.csv``).

    A measurement whose image fits several places carries K ≤ :data:`MAX_MEASUREMENT_MODES` modes, each
    a full Gaussian in world axes with a weight; the probability the modes leave (1 − Σ weights) is the
    null component (the image fits no place the model knows). A measurement without modes is its own
    single mode of weight 1. Rows are grouped by measurement: ``row`` is non-decreasing and ``mode``
    counts 0, 1, … within each measurement, most probable first.

    Attributes:
        row: (M,) int64 index of the measurement (row of the owning :class:`Measurements`) each mode
            belongs to, non-decreasing.
        mode: (M,) int64 mode index within its measurement, 0 … K − 1 in order.
        weight: (M,) float64 in (0, 1]; each measurement's weights sum to at most 1 (+1e-9).
        pose: (M, 3) the mode's world_T_body (x, y, θ); θ NaN for a position-only mode.
        covariance: (M, 3, 3) in **world axes**, as :class:`Measurements`.
    """

    row: IntArray
    mode: IntArray
    weight: FloatArray
    pose: FloatArray
    covariance: FloatArray
    name: str = "measurement modes"

    def __post_init__(self) -> None:
        for key in ("row", "mode"):
            object.__setattr__(self, key, _as_int(getattr(self, key)))
        for key in ("weight", "pose", "covariance"):
            object.__setattr__(self, key, _as_float(getattr(self, key)))
        m = self.row.shape[0]
        if self.row.ndim != 1 or self.mode.shape != (m,) or self.weight.shape != (m,):
            raise DataError(f"{self.name}: row, mode and weight must be 1-D arrays of one length")
        _check_rows(self.name, "pose", self.pose, m, (3,))
        _check_rows(self.name, "covariance", self.covariance, m, (3, 3))
        if m == 0:
            return
        if np.any(np.diff(self.row) < 0) or self.row[0] < 0:
            raise DataError(f"{self.name}: rows must be grouped by measurement (non-decreasing, ≥ 0)")
        expected = mode_numbers(self.row)
        bad = np.flatnonzero(self.mode != expected)
        if bad.size:
            i = int(bad[0])
            raise DataError(
                f"{self.name}: row {i}: mode {int(self.mode[i])} of measurement {int(self.row[i])}, "
                f"expected mode {int(expected[i])} (modes count 0, 1, … within a measurement)"
            )
        if int(expected.max()) >= MAX_MEASUREMENT_MODES:
            raise DataError(f"{self.name}: a measurement has more than {MAX_MEASUREMENT_MODES} modes")
        bad = np.flatnonzero(~(np.isfinite(self.weight) & (self.weight > 0) & (self.weight <= 1)))
        if bad.size:
            raise DataError(f"{self.name}: row {int(bad[0])}: weight must be in (0, 1]")
        totals = np.bincount(self.row, weights=self.weight)
        over = np.flatnonzero(totals > 1 + 1e-9)
        if over.size:
            raise DataError(
                f"{self.name}: the weights of measurement {int(over[0])} sum to "
                f"{float(totals[over[0]]):.6g} > 1"
            )
        row = _first_nonfinite(self.pose[:, :2])
        if row is not None:
            raise DataError(f"{self.name}: position of row {row} is not finite")
        row = _first_nonfinite(self.covariance[:, :2, :2])
        if row is not None:
            raise DataError(f"{self.name}: position covariance of row {row} is not finite")

    def __len__(self) -> int:
        return int(self.row.shape[0])

    def count(self, n_measurements: int) -> IntArray:
        """(n_measurements,) number of modes of each measurement (0 where it carries none)."""
        return np.bincount(self.row, minlength=n_measurements).astype(np.int64)

    def of(self, row: int) -> slice:
        """The slice of this table holding measurement ``row``'s modes (empty when it has none)."""
        lo, hi = np.searchsorted(self.row, [row, row + 1])
        return slice(int(lo), int(hi))

    def take(self, rows: IntArray) -> MeasurementModes:
        """The modes of the measurements ``rows`` (increasing), renumbered 0 … len(rows) − 1."""
        rows = np.asarray(rows, dtype=np.int64)
        keep = np.isin(self.row, rows)
        new_row = np.searchsorted(rows, self.row[keep])
        return MeasurementModes(
            new_row,
            self.mode[keep],
            self.weight[keep],
            self.pose[keep],
            self.covariance[keep],
            name=self.name,
        )


@dataclass(frozen=True, eq=False)
class Measurements:
    """Absolute pose measurements (a regressor's outputs, GPS-like fixes).

    Attributes:
        utime: (N,) int64 µs, strictly increasing.
        pose: (N, 3) measured world_T_body (x, y, θ); θ is NaN for a **position-only** measurement.
        covariance: (N, 3, 3) in **world axes**; for a position-only row the θ row and column are NaN
            and only the 2×2 position block is meaningful.
        modes: the measurements' weighted Gaussian modes (:class:`MeasurementModes`), or None when every
            measurement is the single Gaussian above. ``pose`` / ``covariance`` stay the moment-matched
            single Gaussian for readers that want one.
    """

    utime: IntArray
    pose: FloatArray
    covariance: FloatArray
    name: str = "measurements"
    modes: MeasurementModes | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "utime", _as_int(self.utime))
        object.__setattr__(self, "pose", _as_float(self.pose))
        object.__setattr__(self, "covariance", _as_float(self.covariance))
        _check_utime(self.name, self.utime)
        n = self.utime.shape[0]
        _check_rows(self.name, "pose", self.pose, n, (3,))
        _check_rows(self.name, "covariance", self.covariance, n, (3, 3))
        if self.modes is not None and len(self.modes) and int(self.modes.row[-1]) >= n:
            raise DataError(
                f"{self.name}: a mode belongs to measurement {int(self.modes.row[-1])}; there are {n}"
            )
        if n == 0:
            return
        bad = _first_nonfinite(self.pose[:, :2])
        if bad is not None:
            raise DataError(f"{self.name}: position of row {bad} is not finite")
        far = np.flatnonzero(np.any(np.abs(self.pose[:, :2]) > MAX_MEASUREMENT_COORDINATE_M, axis=1))
        if far.size:
            i = int(far[0])
            raise DataError(
                f"{self.name}: position of row {i} ({self.pose[i, 0]:g}, {self.pose[i, 1]:g}) is beyond "
                f"±{MAX_MEASUREMENT_COORDINATE_M:g} m, the largest plausible coordinate"
            )
        bad = _first_nonfinite(self.covariance[:, :2, :2])
        if bad is not None:
            raise DataError(f"{self.name}: position covariance of row {bad} is not finite")
        full = self.has_heading
        bad = _first_nonfinite(self.covariance[full]) if np.any(full) else None
        if bad is not None:
            row = int(np.flatnonzero(full)[bad])
            raise DataError(f"{self.name}: row {row} has a heading but a non-finite covariance")

    @property
    def has_heading(self) -> NDArray[np.bool_]:
        """(N,) True where the measurement is a full pose, False where it is position-only."""
        return np.asarray(np.isfinite(self.pose[:, 2]))

    def smallest_variance(self) -> FloatArray:
        """(N,) smallest eigenvalue of each row's covariance as the back end uses it: the 3×3 of a full
        pose (m², rad² mixed, as ``backend.min_variance`` floors it), the 2×2 position block of a
        position-only row (m²)."""
        out = np.empty(len(self))
        full = self.has_heading
        if np.any(full):
            out[full] = np.linalg.eigvalsh(self.covariance[full])[:, 0]
        if np.any(~full):
            out[~full] = np.linalg.eigvalsh(self.covariance[~full][:, :2, :2])[:, 0]
        return out

    def __len__(self) -> int:
        return int(self.utime.shape[0])

    def slice(self, index: slice | NDArray[np.bool_] | IntArray) -> Measurements:
        modes = None
        if self.modes is not None:
            rows = np.arange(len(self))[index]
            if np.any(np.diff(rows) <= 0):
                raise DataError(f"{self.name}: a slice of multimodal measurements must keep their order")
            modes = self.modes.take(rows)
        return Measurements(
            self.utime[index], self.pose[index], self.covariance[index], name=self.name, modes=modes
        )


@dataclass(frozen=True, eq=False)
class Events:
    """Teleports and other events of a session (``events_<date>.csv``).

    Attributes:
        utime: (K,) int64 µs, non-decreasing.
        kind: (K,) event kinds, e.g. ``"teleport"`` or ``"teleport-featureless"``.
        pose_from: (K, 3) true pose just before the event (world frame).
        pose_to: (K, 3) true pose just after it.
    """

    utime: IntArray
    kind: tuple[str, ...]
    pose_from: FloatArray
    pose_to: FloatArray

    def __post_init__(self) -> None:
        object.__setattr__(self, "utime", _as_int(self.utime))
        object.__setattr__(self, "pose_from", _as_float(self.pose_from).reshape(-1, 3))
        object.__setattr__(self, "pose_to", _as_float(self.pose_to).reshape(-1, 3))
        object.__setattr__(self, "kind", tuple(self.kind))
        n = self.utime.shape[0]
        if len(self.kind) != n or self.pose_from.shape[0] != n or self.pose_to.shape[0] != n:
            raise DataError("events: utime, kind, pose_from and pose_to must have the same length")
        if n > 1 and np.any(np.diff(self.utime) < 0):
            raise DataError("events: utime must be non-decreasing")

    def __len__(self) -> int:
        return int(self.utime.shape[0])

    @staticmethod
    def empty() -> Events:
        return Events(np.zeros(0, np.int64), (), np.zeros((0, 3)), np.zeros((0, 3)))


@dataclass(frozen=True, eq=False)
class ImageStream:
    """Lazily loaded camera frames of one camera.

    Attributes:
        utime: (N,) int64 µs of each frame.
        camera: camera index (NCLT Ladybug3 numbering: 5 faces forward).
        loader: ``loader(i)`` returns frame i **upright** as an (H, W, 3) uint8 array; it raises
            :class:`~relocalize.errors.InputFormatError` naming the file when a frame is unreadable.
        source: where the frames come from (a folder or file), for messages.
    """

    utime: IntArray
    camera: int
    loader: Callable[[int], NDArray[np.uint8]]
    source: str = ""

    def __post_init__(self) -> None:
        object.__setattr__(self, "utime", _as_int(self.utime))
        _check_utime(f"images (camera {self.camera})", self.utime)

    def __len__(self) -> int:
        return int(self.utime.shape[0])

    def load(self, i: int) -> NDArray[np.uint8]:
        return self.loader(i)


@dataclass(frozen=True, eq=False)
class Session:
    """Everything one log holds, in the log's own world frame.

    Attributes:
        name: the session name (an NCLT date such as ``2012-01-08``).
        world_frame: ``"NED"`` (NCLT) or ``"ENU"`` (ROS 2); the SE(2) maths is the same in both.
        odometry: the odometry streams found, by name: ``"odometry_100hz"`` (absolute) and/or
            ``"odometry_rel"`` (relative per image event), or a topic name for MCAP sources.
        groundtruth: ground-truth poses (NaN rows already dropped), or None.
        groundtruth_node_utimes: utimes of the ground truth's graph nodes (``cov_<date>.csv``), where
            the ground truth is precise; or None.
        groundtruth_node_covariance: (M, 3, 3) planar ground-truth covariance at those nodes, or None.
        measurements: absolute pose measurements, or None.
        events: teleports, or None.
        images: camera frames by camera index.
        notes: what the reader skipped or decided by policy (counts, detected conventions), for
            ``relocalize info`` and reports.
    """

    name: str
    world_frame: WorldFrame
    odometry: Mapping[str, Odometry]
    groundtruth: PoseSeries | None = None
    groundtruth_node_utimes: IntArray | None = None
    groundtruth_node_covariance: FloatArray | None = None
    measurements: Measurements | None = None
    events: Events | None = None
    images: Mapping[int, ImageStream] = field(default_factory=dict)
    notes: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        if self.world_frame not in ("NED", "ENU"):
            raise DataError(f"session {self.name}: world_frame must be NED or ENU, got {self.world_frame!r}")

    def primary_odometry(self, prefer: str | None = None) -> Odometry:
        """The odometry stream a replay uses: ``prefer`` if given, else the 100 Hz absolute stream,
        else the relative one, else the only one."""
        if not self.odometry:
            raise DataError(f"session {self.name}: no odometry stream")
        if prefer is not None:
            if prefer not in self.odometry:
                raise DataError(
                    f"session {self.name}: no odometry stream {prefer!r}; have {sorted(self.odometry)}"
                )
            return self.odometry[prefer]
        for name in ("odometry_100hz", "odometry_rel"):
            if name in self.odometry:
                return self.odometry[name]
        return next(iter(self.odometry.values()))


@dataclass(frozen=True, eq=False)
class Estimates:
    """Online estimates, one row per measurement frame (``estimates.csv``).

    Attributes:
        utime: (N,) int64 µs.
        pose: (N, 3) estimated world_T_body; NaN rows where no estimate exists yet (e.g. while a global
            localization is still collecting measurements).
        covariance: (N, 3, 3) marginal covariance in **world axes**; NaN where ``pose`` is NaN.
        status: (N,) status of that frame's measurement, one of :data:`MEASUREMENT_STATUSES`.
        mode: (N,) int64 the measurement's mode the estimate used (0 for a single-mode measurement), −1
            where none was (the null component, rejected, missing, kidnap); None when not recorded.
        trust: (N, 2) the factors the measurement trust applied to the frame's stated position and
            heading covariance (variance units; 1: unchanged); None when trust was off.
    """

    utime: IntArray
    pose: FloatArray
    covariance: FloatArray
    status: tuple[str, ...]
    name: str = "estimates"
    mode: IntArray | None = None
    trust: FloatArray | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "utime", _as_int(self.utime))
        object.__setattr__(self, "pose", _as_float(self.pose))
        object.__setattr__(self, "covariance", _as_float(self.covariance))
        object.__setattr__(self, "status", tuple(self.status))
        _check_utime(self.name, self.utime)
        n = self.utime.shape[0]
        _check_rows(self.name, "pose", self.pose, n, (3,))
        _check_rows(self.name, "covariance", self.covariance, n, (3, 3))
        if len(self.status) != n:
            raise DataError(f"{self.name}: {len(self.status)} status values for {n} rows")
        if self.mode is not None:
            object.__setattr__(self, "mode", _as_int(self.mode))
            if self.mode.shape != (n,) or (n and int(self.mode.min()) < -1):
                raise DataError(f"{self.name}: mode must hold one index ≥ −1 per row")
        if self.trust is not None:
            object.__setattr__(self, "trust", _as_float(self.trust))
            if self.trust.shape != (n, 2) or not bool(np.all(self.trust > 0)):
                raise DataError(f"{self.name}: trust must hold two factors > 0 per row")
        unknown = sorted(set(self.status) - set(MEASUREMENT_STATUSES))
        if unknown:
            raise DataError(f"{self.name}: unknown status {unknown[0]!r}; expected {MEASUREMENT_STATUSES}")

    def __len__(self) -> int:
        return int(self.utime.shape[0])

    @property
    def valid(self) -> NDArray[np.bool_]:
        """(N,) rows that hold an estimate."""
        return np.asarray(np.all(np.isfinite(self.pose), axis=1))

    def as_series(self) -> PoseSeries:
        """The rows that hold an estimate, as a pose series (covariance in world axes)."""
        v = self.valid
        return PoseSeries(self.utime[v], self.pose[v], self.covariance[v], name=self.name)


def in_gaps(utime: IntArray, query: IntArray, max_gap_us: int) -> NDArray[np.bool_]:
    """(M,) True where a query time falls between two consecutive rows of ``utime`` (strictly increasing)
    more than ``max_gap_us`` apart — the one gap rule of interpolation, ground-truth coverage and
    odometry coverage. A query on a row is never in a gap; queries outside [utime[0], utime[−1]] are
    judged by the first or last pair of rows (callers test coverage apart); fewer than two rows have no
    gap."""
    t = np.asarray(utime, dtype=np.int64)
    q = np.asarray(query, dtype=np.int64)
    if t.shape[0] < 2:
        return np.zeros(q.shape, dtype=bool)
    hi = np.clip(np.searchsorted(t, q, side="left"), 1, t.shape[0] - 1)
    exact = t[np.minimum(np.searchsorted(t, q), t.shape[0] - 1)] == q
    return np.asarray(~exact & ((t[hi] - t[hi - 1]) > max_gap_us))


def interpolate_poses(series: PoseSeries, utime: IntArray, *, max_gap_us: int | None = None) -> FloatArray:
    """Poses of ``series`` at the query times: linear position, shortest-arc heading.

    Refuses to extrapolate: every query must lie inside [first, last] utime of the series, and, when
    ``max_gap_us`` is given, the bracketing rows must be at most that far apart.

    Args:
        series: source poses, strictly increasing utime.
        utime: (M,) int64 query times (any order).
        max_gap_us: largest allowed gap between the two bracketing rows.

    Returns:
        (M, 3) interpolated poses.

    Raises:
        DataError: naming the first query outside coverage or inside a gap.
    """
    from relocalize.geometry import interpolate_linear

    q = _as_int(utime)
    t = series.utime
    if len(series) == 0:
        raise DataError(f"{series.name}: cannot interpolate an empty series")
    outside = np.flatnonzero((q < t[0]) | (q > t[-1]))
    if outside.size:
        i = int(outside[0])
        raise DataError(
            f"{series.name}: query utime {int(q[i])} (query {i}) is outside the coverage "
            f"[{int(t[0])}, {int(t[-1])}]; refusing to extrapolate"
        )
    hi = np.clip(np.searchsorted(t, q, side="left"), 1, max(len(t) - 1, 1))
    lo = hi - 1
    if len(t) == 1:
        return np.repeat(series.pose[:1], q.shape[0], axis=0)
    span = (t[hi] - t[lo]).astype(np.float64)
    if max_gap_us is not None:
        gap = np.flatnonzero(in_gaps(t, q, max_gap_us))
        if gap.size:
            i = int(gap[0])
            raise DataError(
                f"{series.name}: query utime {int(q[i])} (query {i}) falls in a gap of "
                f"{span[i] / 1e6:.3f} s > {max_gap_us / 1e6:.3f} s between rows {int(lo[i])} and {int(hi[i])}"
            )
    s = (q - t[lo]).astype(np.float64) / span
    return interpolate_linear(series.pose[lo], series.pose[hi], s)
