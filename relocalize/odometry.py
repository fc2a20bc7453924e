"""The odometry accumulator: high-rate increments → one Gaussian relative pose per measurement interval.

For consecutive query times t₀ < t₁ < … (the measurement frames) :func:`accumulate` returns the relative
pose Δᵢ = pose(tᵢ)⁻¹ ∘ pose(tᵢ₊₁) and its covariance **on Δᵢ's end axes**, the tangent space of a GTSAM
``BetweenFactor<Pose2>`` (right perturbation, Δ ⊕ Exp(ξ)).

How it is computed (``mode = "se2"``, the default):

1. Increments. An absolute stream (integrated poses) is differenced, increment k = pose[k−1]⁻¹ ∘ pose[k];
   a relative stream's row k already is that increment. Increment k spans (utime[k−1], utime[k]]; row 0 of
   a relative stream starts before the log and is not used, so both kinds cover [utime[0], utime[−1]].
2. Splitting. An increment that straddles a query time is split on the SE(2) geodesic: the part up to the
   fraction s of its duration is Exp(s · Log(δ)) — the same curve as ``geometry.interpolate_se2`` between
   the two integrated poses — and the rest is Exp((1 − s) · Log(δ)). Its covariance is split in
   proportion, s · Q and (1 − s) · Q: the noise of an increment is taken to accumulate linearly in time
   within it (constant velocity, the assumption every interpolation of odometry makes). Composing the
   two parts back gives the increment's mean exactly and its covariance to first order in the increment
   (the part's covariance is transported by Ad of a fraction of one increment: a relative difference of
   order the increment's turn and length, ~1e-4 at 100 Hz). Each interval ends exactly at its query utime.
3. Composition. With P_k the pose after piece k relative to the interval start and P_N the interval's
   relative pose, first-order propagation with GTSAM's compose Jacobians, Σ ← J₁ Σ J₁ᵀ + J₂ Q_k J₂ᵀ with
   J₁ = Ad(δ_k⁻¹) and J₂ = I, unrolls to

       Σ_N = Σ_k Ad(T_{k,N}⁻¹) Q_k Ad(T_{k,N}⁻¹)ᵀ,   T_{k,N} = P_k⁻¹ P_N,
           = Ad(P_N⁻¹) [Σ_k Ad(P_k) Q_k Ad(P_k)ᵀ] Ad(P_N⁻¹)ᵀ,

   so the bracket is one ``np.add.reduceat`` per interval, with no Python loop over increments. P_k is
   built from per-interval cumulative headings and cumulative rotated translations (cumulative sums of the
   whole stream re-anchored at each interval start, so the numbers stay of the size of one interval's
   motion, not of the session's).

``mode = "naive"`` sums the increments' (x, y, θ) and their covariances component-wise, as PoseNet++'s
public code did ("the sum of Gaussian independent random variables"); it ignores that the robot turns,
and is here only to reproduce and compare with it. (That code also mixed variances and sigmas; this mode
does not reproduce that slip: it sums covariances.)

Covariance source: the log's per-step covariance (``Odometry.step_covariance``) when present and not all
zero, else the configured :class:`OdometryNoiseConfig`; the result's ``covariance_source`` and
``covariance_detail`` say which, so a report can announce it. ``covariance_scale`` multiplies either (the
sensitivity sweeps vary it), then the per-interval floors are applied.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from relocalize import geometry
from relocalize.errors import ConfigError, DataError
from relocalize.types import FloatArray, IntArray, Odometry, PoseSeries, in_gaps

logger = logging.getLogger(__name__)

AccumulatorMode = Literal["se2", "naive"]
CovarianceSourceChoice = Literal["auto", "log", "model"]


@dataclass(frozen=True)
class OdometryNoiseConfig:
    """Odometry noise model used where the log has no (or an all-zero) covariance.

    Each increment gets a diagonal covariance on its body axes, x along the direction of travel (the body
    x axis, forward) and y across it. The errors of successive metres, radians and seconds are modelled as
    independent (a random walk), so **variances** grow linearly with distance, turn and time and the result
    does not depend on the odometry rate (a 100 Hz and a 5 Hz log of the same motion get the same interval
    covariance). Hence the units: a sigma accumulated over one metre is ``..._m_per_sqrt_m``, and over d
    metres it is that times √d.

    Attributes:
        along_sigma_m_per_sqrt_m: along-track position error per √(metre travelled).
        across_sigma_m_per_sqrt_m: cross-track position error per √(metre travelled).
        heading_sigma_rad_per_sqrt_rad: heading error per √(radian turned).
        heading_sigma_rad_per_sqrt_m: heading error per √(metre travelled) (wheel slip, gyro drift
            while driving straight).
        position_sigma_m_per_sqrt_s: position error per √second, along and across, also when standing.
        heading_sigma_rad_per_sqrt_s: heading error per √second (gyro bias).
        min_position_sigma_m: floor of the x and y sigma of each **accumulated interval** (any source), so
            that a between factor over a standstill stays positive definite.
        min_heading_sigma_rad: floor of the θ sigma of each accumulated interval (any source).
    """

    along_sigma_m_per_sqrt_m: float = 0.05
    across_sigma_m_per_sqrt_m: float = 0.02
    heading_sigma_rad_per_sqrt_rad: float = 0.02
    heading_sigma_rad_per_sqrt_m: float = 0.002
    position_sigma_m_per_sqrt_s: float = 0.002
    heading_sigma_rad_per_sqrt_s: float = 0.0005
    min_position_sigma_m: float = 0.001
    min_heading_sigma_rad: float = 0.0002

    def __post_init__(self) -> None:
        for name, value in vars(self).items():
            if not np.isfinite(value) or value < 0.0:
                raise ConfigError(f"odometry noise: {name} must be a finite number ≥ 0, got {value!r}")

    def describe(self) -> str:
        """One line naming every parameter with its unit, for reports."""
        return (
            f"along {self.along_sigma_m_per_sqrt_m:g} m/√m, across {self.across_sigma_m_per_sqrt_m:g} m/√m, "
            f"heading {self.heading_sigma_rad_per_sqrt_rad:g} rad/√rad + "
            f"{self.heading_sigma_rad_per_sqrt_m:g} rad/√m, "
            f"time {self.position_sigma_m_per_sqrt_s:g} m/√s and "
            f"{self.heading_sigma_rad_per_sqrt_s:g} rad/√s, "
            f"floors {self.min_position_sigma_m:g} m and {self.min_heading_sigma_rad:g} rad"
        )


@dataclass(frozen=True)
class AccumulatorConfig:
    """Configuration of :func:`accumulate`.

    Attributes:
        mode: ``"se2"`` (composition with Jacobian propagation) or ``"naive"`` (PoseNet++'s component-wise
            sum of means and covariances, for comparison only).
        covariance_source: ``"auto"`` (the log's step covariance when present and not all zero, else the
            noise model), ``"log"`` (require the log's; an error if missing) or ``"model"`` (always the
            noise model).
        covariance_scale: factor applied to every accumulated covariance (before the floors); 1 = as is.
        noise: the noise model and the per-interval floors.
    """

    mode: AccumulatorMode = "se2"
    covariance_source: CovarianceSourceChoice = "auto"
    covariance_scale: float = 1.0
    noise: OdometryNoiseConfig = field(default_factory=OdometryNoiseConfig)

    def __post_init__(self) -> None:
        if self.mode not in ("se2", "naive"):
            raise ConfigError(f"accumulator: mode must be 'se2' or 'naive', got {self.mode!r}")
        if self.covariance_source not in ("auto", "log", "model"):
            raise ConfigError(
                f"accumulator: covariance_source must be auto, log or model, got {self.covariance_source!r}"
            )
        if not np.isfinite(self.covariance_scale) or self.covariance_scale <= 0.0:
            raise ConfigError(f"accumulator: covariance_scale must be > 0, got {self.covariance_scale!r}")


@dataclass(frozen=True, eq=False)
class RelativePoses:
    """Accumulated odometry between consecutive query times (one row per interval).

    Attributes:
        utime_start: (K,) int64 µs, the interval starts (query i).
        utime_end: (K,) int64 µs, the interval ends (query i + 1); ``utime_start[1:] == utime_end[:-1]``.
        delta: (K, 3) start_T_end as (x, y, θ), metres and radians, θ wrapped.
        covariance: (K, 3, 3) covariance of ``delta`` on its **end pose's axes** (GTSAM between-factor
            tangent), (x, y, θ) order, after ``covariance_scale`` and the floors.
        path_length_m: (K,) distance travelled in the interval (sum of the increments' chord lengths).
        n_increments: (K,) number of odometry increments (or parts of split ones) composed.
        covariance_source: ``"log"`` or ``"model"``.
        covariance_detail: a sentence saying where the covariance came from, for reports.
        mode: the accumulator mode that produced it.
    """

    utime_start: IntArray
    utime_end: IntArray
    delta: FloatArray
    covariance: FloatArray
    path_length_m: FloatArray
    n_increments: IntArray
    covariance_source: Literal["log", "model"]
    covariance_detail: str
    mode: AccumulatorMode = "se2"

    def __post_init__(self) -> None:
        k = self.utime_start.shape[0]
        shapes = {
            "utime_end": (self.utime_end.shape, (k,)),
            "delta": (self.delta.shape, (k, 3)),
            "covariance": (self.covariance.shape, (k, 3, 3)),
            "path_length_m": (self.path_length_m.shape, (k,)),
            "n_increments": (self.n_increments.shape, (k,)),
        }
        for name, (got, want) in shapes.items():
            if got != want:
                raise DataError(f"relative poses: {name} must have shape {want}, got {got}")

    def __len__(self) -> int:
        return int(self.utime_start.shape[0])


#: Order of the six distinct entries of a symmetric 3×3 covariance in the (6, P) component layout.
_UPPER = ((0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 2))


@dataclass(frozen=True)
class _Pieces:
    """Increments cut at the query times: piece p spans (boundaries[p], boundaries[p + 1]]."""

    mean: FloatArray  # (P, 3) prev_T_curr of each piece
    cov_upper: FloatArray  # (6, P) covariance entries (order _UPPER) on the piece's end axes, unscaled
    diagonal: bool  # the covariances are diagonal (noise model): off-diagonal rows are zero
    starts: IntArray  # (M−1,) index of each interval's first piece
    boundaries: IntArray  # (P+1,) utime of the piece boundaries, the queries among them
    source: Literal["log", "model"]
    detail: str


def coverage_mask(odometry: Odometry, utime: IntArray, *, max_gap_us: int | None = None) -> NDArray[np.bool_]:
    """Which query times the odometry covers.

    A query is covered when it lies in [utime[0], utime[−1]] of the stream and, if ``max_gap_us`` is
    given, the odometry rows around it are at most that far apart (an increment spanning a longer gap
    would be split under a constant-velocity assumption nobody checked). The replay drops, and counts,
    the measurements outside coverage.

    Args:
        odometry: the stream (at least two rows to cover anything).
        utime: (M,) int64 µs query times, any order.
        max_gap_us: largest odometry gap a query may fall in; None = no limit.

    Returns:
        (M,) bool.
    """
    q = np.asarray(utime, dtype=np.int64)
    t = odometry.utime
    if t.shape[0] < 2:
        return np.zeros(q.shape, dtype=bool)
    inside = (q >= t[0]) & (q <= t[-1])
    if max_gap_us is not None:
        inside &= ~in_gaps(t, q, max_gap_us)
    return np.asarray(inside)


def _increments(odometry: Odometry, first: int, last: int) -> tuple[FloatArray, FloatArray | None]:
    """Increments first…last (increment i goes from row i to row i + 1), (n, 3), and their (n, 3, 3)
    covariance (or None); only the rows a query span needs are touched."""
    if odometry.kind == "absolute":
        inc = geometry.between(odometry.pose[first : last + 1], odometry.pose[first + 1 : last + 2])
    else:
        inc = odometry.pose[first + 1 : last + 2].copy()
    cov = None if odometry.step_covariance is None else odometry.step_covariance[first + 1 : last + 2]
    return inc, cov


def model_step_covariance(
    increment: FloatArray, duration_s: FloatArray, noise: OdometryNoiseConfig
) -> FloatArray:
    """Covariance of odometry increments under the noise model, on the increment's axes.

    Args:
        increment: (P, 3) prev_T_curr (x, y, θ).
        duration_s: (P,) duration of each increment in seconds.
        noise: the model.

    Returns:
        (P, 3, 3) diagonal covariances (m², rad²), x along the body's forward axis.
    """
    return _from_upper(_model_upper(increment, np.asarray(duration_s, dtype=np.float64), noise))


def _choose_source(
    odometry: Odometry, cov: FloatArray | None, config: AccumulatorConfig
) -> tuple[Literal["log", "model"], str]:
    has_log = cov is not None and bool(cov.any())
    # The reader records an all-zero covariance as None with covariance_source "zero".
    state = "all zero" if cov is not None or odometry.covariance_source == "zero" else "missing"
    if config.covariance_source == "log" or (config.covariance_source == "auto" and has_log):
        if not has_log:
            raise DataError(
                f"{odometry.name}: covariance_source = 'log' but the log's odometry covariance is {state}"
            )
        return "log", f"odometry covariance from the log ({odometry.covariance_source})"
    why = "configured" if config.covariance_source == "model" else f"the log's odometry covariance is {state}"
    return "model", f"odometry noise model ({why}): {config.noise.describe()}"


def _check_queries(odometry: Odometry, q: IntArray) -> None:
    if q.ndim != 1 or q.dtype != np.int64:
        raise DataError(f"accumulate: query utime must be a 1-D int64 array, got {q.dtype} {q.shape}")
    if q.size > 1 and np.any(np.diff(q) <= 0):
        i = int(np.flatnonzero(np.diff(q) <= 0)[0]) + 1
        raise DataError(f"accumulate: query utime must be strictly increasing; query {i} is {int(q[i])}")
    if len(odometry) < 2:
        raise DataError(f"{odometry.name}: at least two odometry rows are needed, got {len(odometry)}")
    t = odometry.utime
    outside = np.flatnonzero((q < t[0]) | (q > t[-1]))
    if outside.size:
        i = int(outside[0])
        raise DataError(
            f"{odometry.name}: query utime {int(q[i])} (query {i}) is outside the odometry coverage "
            f"[{int(t[0])}, {int(t[-1])}]; drop it first (coverage_mask)"
        )


def _model_upper(increment: FloatArray, duration_s: FloatArray, noise: OdometryNoiseConfig) -> FloatArray:
    """:func:`model_step_covariance` in the (6, P) component layout (off-diagonal rows zero)."""
    dist = np.hypot(increment[:, 0], increment[:, 1])
    time_pos = noise.position_sigma_m_per_sqrt_s**2 * duration_s
    out = np.zeros((6, increment.shape[0]))
    out[0] = noise.along_sigma_m_per_sqrt_m**2 * dist + time_pos
    out[1] = noise.across_sigma_m_per_sqrt_m**2 * dist + time_pos
    out[2] = (
        noise.heading_sigma_rad_per_sqrt_rad**2 * np.abs(increment[:, 2])
        + noise.heading_sigma_rad_per_sqrt_m**2 * dist
        + noise.heading_sigma_rad_per_sqrt_s**2 * duration_s
    )
    return out


def _log_upper(log_cov: FloatArray, idx: IntArray) -> FloatArray:
    """The log's (N−1, 3, 3) step covariances gathered at ``idx`` into the (6, P) layout.

    One transposing copy makes each entry a contiguous row, so the gathers and all later element-wise
    work run on contiguous memory (reading one entry of (N, 3, 3) stacks strides 72 bytes).
    Covariances are symmetric by contract; the upper triangle is read.
    """
    rows = np.ascontiguousarray(log_cov.reshape(-1, 9)[:, [3 * i + j for i, j in _UPPER]].T)
    return np.take(rows, idx, axis=1)


def _pieces(odometry: Odometry, q: IntArray, config: AccumulatorConfig) -> _Pieces:
    """Cut the increments at the query times (geodesic split, proportional covariance)."""
    _check_queries(odometry, q)
    t = odometry.utime
    source, detail = _choose_source(odometry, odometry.step_covariance, config)
    inner = t[np.searchsorted(t, q[0], side="right") : np.searchsorted(t, q[-1], side="left")]
    # Sorted piece boundaries, the queries included exactly. Both inputs are sorted, so a stable sort of
    # their concatenation is a merge (np.union1d hashes and is several times slower).
    merged = np.sort(np.concatenate([q, inner]), kind="stable")
    bounds = merged[np.concatenate([[True], merged[1:] != merged[:-1]])]
    idx = np.searchsorted(t, bounds[1:], side="left") - 1  # piece p lies in increment idx[p]
    first = int(idx[0])
    inc, log_cov = _increments(odometry, first, int(idx[-1]))
    # Only the pieces next to a query strictly inside an increment are parts of one.
    row = np.minimum(np.searchsorted(t, q), t.shape[0] - 1)
    split_at = np.searchsorted(bounds, q[t[row] != q])
    part = np.sort(np.concatenate([split_at - 1, split_at]))
    part = part[(part >= 0) & (part < idx.shape[0])]
    part = part[np.concatenate([[True], part[1:] != part[:-1]])] if part.size else part
    k = idx[part]
    frac = (bounds[part + 1] - bounds[part]).astype(np.float64) / (t[k + 1] - t[k]).astype(np.float64)
    local = idx - first
    mean = np.take(inc, local, axis=0)  # a copy (np.take gathers rows faster than fancy indexing)
    mean[part] = geometry.expmap(frac[:, None] * geometry.logmap(inc[k - first]))
    if source == "log":
        assert log_cov is not None
        upper = _log_upper(log_cov, local)
    else:
        span_s = (t[idx + 1] - t[idx]).astype(np.float64) * 1e-6
        upper = _model_upper(np.take(inc, local, axis=0), span_s, config.noise)
    upper[:, part] *= frac
    starts = np.searchsorted(bounds, q[:-1]).astype(np.int64)
    return _Pieces(mean, upper, source == "model", starts, bounds, source, detail)


def _segment_cumsum(values: FloatArray, starts: IntArray) -> FloatArray:
    """Inclusive cumulative sum of ``values`` (axis 0) restarting at each index in ``starts``.

    One cumulative sum of the whole stream, re-anchored by subtracting its value just before each
    segment, so each result is of the size of one segment's sum (plus rounding of order eps times the
    stream's running sum).
    """
    csum = np.cumsum(values, axis=0)
    before = np.where((starts > 0).reshape(-1, *([1] * (values.ndim - 1))), csum[starts - 1], 0.0)
    lengths = np.diff(np.append(starts, values.shape[0]))
    return csum - np.repeat(before, lengths, axis=0)


def _piece_poses(mean: FloatArray, starts: IntArray) -> tuple[FloatArray, FloatArray, FloatArray]:
    """(P, 3) pose P_k after each piece relative to its interval's start (heading not wrapped), and the
    cosine and sine of its heading (P,).

    The heading before piece k is the heading after piece k − 1 (zero at an interval start), so one pair
    of trigonometric passes serves both the rotation of the increments and the adjoints.
    """
    theta_after = _segment_cumsum(mean[:, 2], starts)
    cos_after, sin_after = np.cos(theta_after), np.sin(theta_after)
    c, s = np.empty_like(cos_after), np.empty_like(sin_after)
    c[1:], s[1:] = cos_after[:-1], sin_after[:-1]
    c[starts], s[starts] = 1.0, 0.0
    after = np.empty_like(mean)
    after[:, 0] = c * mean[:, 0] - s * mean[:, 1]
    after[:, 1] = s * mean[:, 0] + c * mean[:, 1]
    after[:, :2] = _segment_cumsum(after[:, :2], starts)
    after[:, 2] = theta_after
    return after, cos_after, sin_after


def _adjoint_sandwich(
    pose: FloatArray, cos_sin: tuple[FloatArray, FloatArray], upper: FloatArray, *, diagonal: bool = False
) -> FloatArray:
    """Ad(P) Q Ad(P)ᵀ for (P, 3) poses (with cos θ, sin θ given) and covariances Q in the (6, P) layout;
    returns (6, P).

    Written out element-wise on contiguous rows (small matmuls on (P, 3, 3) stacks are several times
    slower): with Ad(P) = [[R, u], [0, 1]], u = (y, −x) and w = R q_pθ, the blocks are R Q_pp Rᵀ + w uᵀ +
    u wᵀ + q_θθ u uᵀ, w + q_θθ u and q_θθ. ``diagonal`` skips the terms of the off-diagonal entries.
    """
    a, d, q = upper[0], upper[1], upper[2]
    c, s = cos_sin
    ux, uy = pose[:, 1], -pose[:, 0]
    cc, ss, cs = c * c, s * s, c * s
    qux, quy = q * ux, q * uy
    out = np.empty_like(upper)
    out[0] = cc * a + ss * d + qux * ux
    out[1] = ss * a + cc * d + quy * uy
    out[2] = q
    out[3] = cs * (a - d) + qux * uy
    out[4] = qux
    out[5] = quy
    if not diagonal:
        b, px, py = upper[3], upper[4], upper[5]
        wx, wy = c * px - s * py, s * px + c * py
        cs2b = 2.0 * cs * b
        out[0] += 2.0 * wx * ux - cs2b
        out[1] += 2.0 * wy * uy + cs2b
        out[3] += (cc - ss) * b + wx * uy + ux * wy
        out[4] += wx
        out[5] += wy
    return out


def _from_upper(upper: FloatArray) -> FloatArray:
    """(6, K) entries (order of :data:`_UPPER`) → (K, 3, 3) symmetric matrices."""
    out = np.empty((upper.shape[1], 3, 3))
    for row, (i, j) in enumerate(_UPPER):
        out[:, i, j] = upper[row]
        out[:, j, i] = upper[row]
    return out


def _transport(delta: FloatArray, inner: FloatArray) -> FloatArray:
    """Ad(Δ⁻¹) S Ad(Δ⁻¹)ᵀ for (K, 3) poses and (K, 3, 3) matrices: onto Δ's end axes."""
    ad_inv = geometry.adjoint(geometry.inverse(delta))
    return np.asarray(np.matmul(np.matmul(ad_inv, inner), np.swapaxes(ad_inv, -1, -2)))


def _compose_se2(pieces: _Pieces) -> tuple[FloatArray, FloatArray]:
    """Per-interval relative pose (K, 3) and its covariance (K, 3, 3) on the end axes, unscaled."""
    after, cos_after, sin_after = _piece_poses(pieces.mean, pieces.starts)
    upper = _adjoint_sandwich(after, (cos_after, sin_after), pieces.cov_upper, diagonal=pieces.diagonal)
    inner = _from_upper(np.add.reduceat(upper, pieces.starts, axis=1))
    last = np.append(pieces.starts[1:], pieces.mean.shape[0]) - 1
    delta = after[last].copy()
    delta[:, 2] = geometry.wrap_angle(delta[:, 2])
    return delta, _transport(delta, inner)


def _finish_covariance(cov: FloatArray, config: AccumulatorConfig) -> FloatArray:
    """Scale, symmetrise and floor the diagonal (adding a non-negative diagonal keeps PSD)."""
    out = geometry.symmetrize(cov) * config.covariance_scale
    pos, head = config.noise.min_position_sigma_m**2, config.noise.min_heading_sigma_rad**2
    diag = np.diagonal(out, axis1=-2, axis2=-1)
    raise_by = np.maximum(np.array([pos, pos, head]) - diag, 0.0)
    return out + raise_by[..., :, None] * np.eye(3)


def _empty(odometry: Odometry, q: IntArray, cfg: AccumulatorConfig) -> RelativePoses:
    _check_queries(odometry, q)
    source, detail = _choose_source(odometry, odometry.step_covariance, cfg)
    none = np.zeros(0, np.int64)
    return RelativePoses(
        none, none, np.zeros((0, 3)), np.zeros((0, 3, 3)), np.zeros(0), none, source, detail, cfg.mode
    )


def accumulate(odometry: Odometry, utime: IntArray, config: AccumulatorConfig | None = None) -> RelativePoses:
    """Relative poses and covariances between consecutive query times.

    Args:
        odometry: an absolute or relative stream (see :class:`~relocalize.types.Odometry`).
        utime: (M,) int64 µs query times, strictly increasing, all inside the odometry coverage (filter
            with :func:`coverage_mask` first). Not modified.
        config: mode, covariance source, scale and noise model; defaults to ``AccumulatorConfig()``.

    Returns:
        K = max(M − 1, 0) intervals; interval i is from ``utime[i]`` to ``utime[i + 1]``.

    Raises:
        DataError: queries not strictly increasing or outside coverage; fewer than two odometry rows;
            ``covariance_source = "log"`` without a log covariance.
    """
    cfg = config if config is not None else AccumulatorConfig()
    q = np.asarray(utime)
    if q.ndim == 1 and q.size < 2:
        return _empty(odometry, q, cfg)
    pieces = _pieces(odometry, q, cfg)
    if cfg.mode == "naive":
        delta = np.add.reduceat(pieces.mean, pieces.starts, axis=0)
        delta[:, 2] = geometry.wrap_angle(delta[:, 2])
        cov = _from_upper(np.add.reduceat(pieces.cov_upper, pieces.starts, axis=1))
    else:
        delta, cov = _compose_se2(pieces)
    counts = np.diff(np.append(pieces.starts, pieces.mean.shape[0])).astype(np.int64)
    length = np.add.reduceat(np.hypot(pieces.mean[:, 0], pieces.mean[:, 1]), pieces.starts)
    logger.debug(
        "accumulated %d pieces into %d intervals (%s)", pieces.mean.shape[0], counts.size, pieces.source
    )
    return RelativePoses(
        utime_start=q[:-1].copy(),
        utime_end=q[1:].copy(),
        delta=delta,
        covariance=_finish_covariance(cov, cfg),
        path_length_m=length,
        n_increments=counts,
        covariance_source=pieces.source,
        covariance_detail=pieces.detail,
        mode=cfg.mode,
    )


def integrate(
    odometry: Odometry,
    utime: IntArray,
    start_pose: FloatArray,
    config: AccumulatorConfig | None = None,
    *,
    start_covariance: FloatArray | None = None,
) -> PoseSeries:
    """The odometry-only (dead-reckoned) trajectory at the query times, anchored at ``start_pose``.

    The pose at ``utime[0]`` is ``start_pose`` (typically the first ground-truth pose); later poses are
    ``start_pose ∘ P_j`` with P_j the SE(2) composition of the increments since ``utime[0]`` (split
    exactly at the query times, as in :func:`accumulate`). Always SE(2) composition, whatever
    ``config.mode``. The covariance is the dead-reckoning covariance grown from ``start_covariance``
    (zero by default) with the chosen covariance source and ``covariance_scale`` (no floors),
    returned in **world axes**.

    Args:
        odometry: absolute or relative stream.
        utime: (M,) int64 µs, strictly increasing, inside coverage.
        start_pose: (3,) world_T_body at ``utime[0]``.
        config: covariance source, scale and noise model.
        start_covariance: (3, 3) world-axes covariance of ``start_pose``; None = zero.

    Returns:
        A :class:`PoseSeries` named ``"odometry"`` with (M, 3) poses and (M, 3, 3) world-axes covariances.
    """
    cfg = config if config is not None else AccumulatorConfig()
    q = np.asarray(utime)
    start = np.asarray(start_pose, dtype=np.float64).reshape(3)
    _check_queries(odometry, q)
    body0 = np.zeros((3, 3))
    if start_covariance is not None:
        body0 = geometry.covariance_world_to_body(np.asarray(start_covariance, dtype=np.float64), start[2])
    if q.size < 2:
        cov_world = np.repeat(geometry.covariance_body_to_world(body0, start[2])[None], q.size, axis=0)
        return PoseSeries(q.copy(), np.repeat(start[None], q.size, axis=0), cov_world, name="odometry")
    pieces = _pieces(odometry, q, cfg)
    # One segment from utime[0]: P_k relative to the start, cumulative (not per-interval) sums.
    after, cos_after, sin_after = _piece_poses(pieces.mean, np.zeros(1, np.int64))
    scaled = pieces.cov_upper * cfg.covariance_scale
    upper = _adjoint_sandwich(after, (cos_after, sin_after), scaled, diagonal=pieces.diagonal)
    at = np.searchsorted(pieces.boundaries, q[1:]) - 1  # the piece that ends at each query
    inner = _from_upper(np.cumsum(upper, axis=1)[:, at])
    rel = np.concatenate([np.zeros((1, 3)), after[at]], axis=0)
    rel[:, 2] = geometry.wrap_angle(rel[:, 2])
    inner_q = np.concatenate([np.zeros((1, 3, 3)), inner], axis=0) + body0
    cov_body = geometry.symmetrize(_transport(rel, inner_q))
    world = geometry.compose(start, rel)
    return PoseSeries(
        q.copy(), world, geometry.covariance_body_to_world(cov_body, world[:, 2]), name="odometry"
    )
