"""ATE/APE and RPE with evo's definitions (evo 1.38), on planar pose series.

A planar pose (x, y, θ) is the SE(3) pose with z = 0 and a rotation by θ about z, so evo's quantities
have closed forms here. With E the error pose:

- APE, per associated pose i (estimate P_i after alignment, reference Q_i), E = P_i⁻¹ Q_i:
  ``trans_part`` ‖t(P_i) − t(Q_i)‖ (m); ``angle_deg``/``angle_rad`` |θ(E)|; ``rot_part``
  ‖R(E) − I₃‖_F = 2√2 |sin(θ/2)|; ``full`` ‖E − I₄‖_F = √(8 sin²(θ/2) + ‖t(E)‖²).
- RPE, per index pair (i, j), E = (Q_i⁻¹ Q_j)⁻¹ (P_i⁻¹ P_j): ``trans_part`` ‖t(E)‖ (expressed in the
  reference's relative frame), the angle and norm parts as above, ``point_distance``
  | ‖t(Q_i) − t(Q_j)‖ − ‖t(P_i) − t(P_j)‖ |.

Pairs (evo's ``filters``), computed from the estimate's poses unless ``pairs_from_reference``:
``f`` frames — anchors 0, Δ, 2Δ, … and consecutive anchors paired, or every (i, i + Δ) with
``all_pairs``; ``m`` metres — walk the poses summing the distance between successive positions, an
anchor each time the sum reaches Δ (then reset), **starting with index 0** (evo ≥ 1.38), or with
``all_pairs`` for every i the j > i whose travelled distance from i is closest to Δ, kept within
Δ · rel_tol; ``d``/``r`` degrees/radians — the same with the summed heading change, or with
``all_pairs`` every j whose direct heading difference is within Δ ± Δ · rel_tol.

RPE does not depend on a global alignment (it cancels in P_i⁻¹ P_j), so it is computed on the
associated poses as they are. Statistics are evo's (:mod:`relocalize.evaluation.statistics`).
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from relocalize import geometry
from relocalize.errors import ConfigError, DataError
from relocalize.evaluation.alignment import Alignment, align_se2, no_alignment
from relocalize.evaluation.association import DEFAULT_MAX_TIME_DIFF_US, associate
from relocalize.evaluation.statistics import Statistics, compute_statistics
from relocalize.types import FloatArray, IntArray, PoseSeries

AlignMethod = Literal["none", "se2"]
ErrorKind = Literal["trans_part", "angle_deg", "angle_rad", "rot_part", "full", "point_distance"]
DeltaUnit = Literal["f", "m", "d", "r"]

UNITS: dict[str, str] = {
    "trans_part": "m",
    "point_distance": "m",
    "angle_deg": "deg",
    "angle_rad": "rad",
    "rot_part": "",
    "full": "",
}


@dataclass(frozen=True)
class RpeDelta:
    """An RPE pair distance: ``value`` in ``unit`` (f frames, m metres, d degrees, r radians)."""

    value: float
    unit: DeltaUnit

    def __post_init__(self) -> None:
        if self.unit not in ("f", "m", "d", "r"):
            raise ConfigError(f"RPE delta unit must be f, m, d or r, got {self.unit!r}")
        if not np.isfinite(self.value) or self.value <= 0:
            raise ConfigError(f"RPE delta must be > 0, got {self.value!r}")
        if self.unit == "f" and self.value != int(self.value):
            raise ConfigError(f"RPE delta in frames must be an integer, got {self.value!r}")
        if (self.unit == "d" and self.value > 180.0) or (self.unit == "r" and self.value > np.pi):
            raise ConfigError(f"RPE delta angle must be within [0, 180°], got {self.label}")

    @property
    def label(self) -> str:
        v = int(self.value) if self.value == int(self.value) else self.value
        return f"{v}{self.unit}"

    @staticmethod
    def parse(text: str) -> RpeDelta:
        """``"1f"``, ``"10m"``, ``"90d"``, ``"0.5r"`` (a bare number means frames)."""
        m = re.fullmatch(r"\s*([0-9]*\.?[0-9]+(?:[eE][-+]?[0-9]+)?)\s*([fmdr]?)\s*", text)
        if m is None:
            raise ConfigError(f"RPE delta {text!r}: expected a number followed by f, m, d or r (e.g. 10m)")
        unit = m.group(2) or "f"
        return RpeDelta(float(m.group(1)), unit)  # type: ignore[arg-type]


@dataclass(frozen=True, eq=False)
class MetricResult:
    """One metric over a trajectory: its error vector and evo's statistics of it.

    Attributes:
        metric: ``"ape"`` or ``"rpe"``.
        kind: the error kind (``trans_part``, ``angle_deg``, …).
        unit: ``m``, ``deg``, ``rad`` or ``""`` (unitless).
        statistics: rmse, mean, median, std, min, max, sse, n.
        errors: (n,) per pose (APE) or per pair (RPE).
        utime: (n,) estimate utime of each pose (APE) or of each pair's second pose (RPE).
        delta: the RPE pair distance (None for APE).
        alignment: the alignment applied before the metric (APE).
        pairs: (n, 2) index pairs into the associated poses (RPE).
    """

    metric: str
    kind: str
    unit: str
    statistics: Statistics
    errors: FloatArray
    utime: IntArray
    delta: RpeDelta | None = None
    alignment: Alignment | None = None
    pairs: IntArray | None = field(default=None, repr=False)

    def as_dict(self, *, include_errors: bool = False) -> dict[str, object]:
        """JSON-serialisable summary; the per-pose errors only when asked."""
        out: dict[str, object] = {"metric": self.metric, "kind": self.kind, "unit": self.unit}
        if self.delta is not None:
            out["delta"] = self.delta.label
        if self.alignment is not None:
            out["alignment"] = self.alignment.as_dict()
        out["statistics"] = self.statistics.as_dict()
        if include_errors:
            out["utime"] = self.utime.tolist()
            out["errors"] = self.errors.tolist()
        return out


def _check_kind(kind: str, allowed: tuple[str, ...]) -> None:
    if kind not in allowed:
        raise ConfigError(f"error kind must be one of {list(allowed)}, got {kind!r}")


def _pose_error_values(err: FloatArray, kind: str) -> FloatArray:
    """The scalar of an (n, 3) planar error pose E for the angle and norm kinds."""
    theta = np.abs(geometry.wrap_angle(err[:, 2]))
    if kind == "angle_rad":
        return theta
    if kind == "angle_deg":
        return np.degrees(theta)
    half = 2.0 * np.sqrt(2.0) * np.abs(np.sin(theta / 2.0))
    if kind == "rot_part":
        return half
    if kind == "full":
        return np.sqrt(half * half + err[:, 0] ** 2 + err[:, 1] ** 2)
    return np.sqrt(err[:, 0] ** 2 + err[:, 1] ** 2)  # trans_part


def ape_errors(est_pose: FloatArray, ref_pose: FloatArray, kind: ErrorKind = "trans_part") -> FloatArray:
    """Per-pose APE of associated, already aligned (n, 3) poses; see the module docstring."""
    _check_kind(kind, ("trans_part", "angle_deg", "angle_rad", "rot_part", "full", "point_distance"))
    if kind in ("trans_part", "point_distance"):
        d = est_pose[:, :2] - ref_pose[:, :2]
        return np.sqrt(np.sum(d * d, axis=1))
    return _pose_error_values(geometry.between(est_pose, ref_pose), kind)


def rpe_errors(
    est_pose: FloatArray, ref_pose: FloatArray, pairs: IntArray, kind: ErrorKind = "trans_part"
) -> FloatArray:
    """Per-pair RPE of associated (n, 3) poses for (k, 2) index pairs; see the module docstring."""
    _check_kind(kind, tuple(UNITS))
    i, j = pairs[:, 0], pairs[:, 1]
    if kind == "point_distance":
        d_ref = np.sqrt(np.sum((ref_pose[i, :2] - ref_pose[j, :2]) ** 2, axis=1))
        d_est = np.sqrt(np.sum((est_pose[i, :2] - est_pose[j, :2]) ** 2, axis=1))
        return np.abs(d_ref - d_est)
    ref_rel = geometry.between(ref_pose[i], ref_pose[j])
    est_rel = geometry.between(est_pose[i], est_pose[j])
    return _pose_error_values(geometry.between(ref_rel, est_rel), kind)


def _step_lengths(pose: FloatArray) -> FloatArray:
    d = pose[:-1, :2] - pose[1:, :2]
    return np.sqrt(np.sum(d * d, axis=1))


def _pairs_by_frames(n: int, delta: int, all_pairs: bool) -> IntArray:
    if all_pairs:
        i = np.arange(max(n - delta, 0))
        return np.stack([i, i + delta], axis=1).astype(np.int64)
    ids = np.arange(0, n, delta)
    return np.stack([ids[:-1], ids[1:]], axis=1).astype(np.int64)


def _pairs_consecutive(steps: FloatArray, delta: float) -> IntArray:
    """evo's consecutive walk: anchors where the running sum (reset at each anchor) reaches delta."""
    ids = [0]
    current = 0.0
    for k, step in enumerate(steps.tolist(), start=1):
        current += step
        if current >= delta:
            ids.append(k)
            current = 0.0
    a = np.asarray(ids, dtype=np.int64)
    return np.stack([a[:-1], a[1:]], axis=1)


def _pairs_by_path_all(pose: FloatArray, delta: float, tol: float) -> IntArray:
    """For each i, the j > i with travelled distance from i closest to delta (first on ties), within tol."""
    n = pose.shape[0]
    dist = np.concatenate([[0.0], np.cumsum(_step_lengths(pose))])
    i = np.arange(n - 1)
    guess = np.searchsorted(dist, dist[i] + delta, side="left")
    best = np.full(i.shape, -1, dtype=np.int64)
    best_err = np.full(i.shape, np.inf)
    for off in (-2, -1, 0, 1):
        c = np.clip(guess + off, i + 1, n - 1)
        err = np.abs((dist[c] - dist[i]) - delta)
        better = (err < best_err) | ((err == best_err) & (c < best))
        best = np.where(better, c, best)
        best_err = np.where(better, err, best_err)
    # argmin picks the first of equal distances: move to the first index of a run of equal values.
    first = np.maximum(np.searchsorted(dist, dist[best], side="left"), i + 1)
    keep = best_err <= tol
    return np.stack([i[keep], first[keep]], axis=1).astype(np.int64)


def _pairs_by_angle_all(pose: FloatArray, delta: float, tol: float) -> IntArray:
    """Every (i, j > i) whose direct heading difference lies in [delta − tol, delta + tol] (O(n²))."""
    out = []
    theta = pose[:, 2]
    for i in range(theta.shape[0] - 1):
        ang = np.abs(geometry.wrap_angle(theta[i + 1 :] - theta[i]))
        j = np.flatnonzero((ang >= delta - tol) & (ang <= delta + tol)) + i + 1
        out.append(np.stack([np.full(j.shape, i), j], axis=1))
    return np.concatenate(out).astype(np.int64) if out else np.zeros((0, 2), np.int64)


def pair_indices(
    pose: FloatArray, delta: RpeDelta, *, all_pairs: bool = False, rel_tol: float = 0.1
) -> IntArray:
    """Index pairs (k, 2) of an (n, 3) pose sequence for the RPE, as evo's ``id_pairs_from_delta``.

    Raises:
        DataError: no pair can be formed (evo raises too).
    """
    n = pose.shape[0]
    if delta.unit == "f":
        pairs = _pairs_by_frames(n, int(delta.value), all_pairs)
    elif delta.unit == "m":
        if all_pairs:
            pairs = _pairs_by_path_all(pose, delta.value, delta.value * rel_tol)
        else:
            pairs = _pairs_consecutive(_step_lengths(pose), delta.value)
    else:
        to_rad = np.pi / 180.0 if delta.unit == "d" else 1.0
        if all_pairs:
            pairs = _pairs_by_angle_all(pose, delta.value * to_rad, delta.value * rel_tol * to_rad)
        else:
            turns = np.abs(geometry.wrap_angle(np.diff(pose[:, 2])))
            pairs = _pairs_consecutive(turns, delta.value * to_rad)
    if pairs.shape[0] == 0:
        raise DataError(
            f"RPE: no pose pair {delta.label} apart among {n} poses"
            + (" (all pairs)" if all_pairs else "")
            + "; use a smaller delta or a less strict tolerance"
        )
    return pairs


def _associated(
    est: PoseSeries, ref: PoseSeries, max_time_diff_us: int, time_offset_us: int
) -> tuple[FloatArray, FloatArray, IntArray]:
    assoc = associate(est, ref, max_time_diff_us=max_time_diff_us, time_offset_us=time_offset_us)
    return est.pose[assoc.est_index], ref.pose[assoc.ref_index], est.utime[assoc.est_index]


def ape(
    est: PoseSeries,
    ref: PoseSeries,
    *,
    kind: ErrorKind = "trans_part",
    align: AlignMethod = "none",
    max_time_diff_us: int = DEFAULT_MAX_TIME_DIFF_US,
    time_offset_us: int = 0,
) -> MetricResult:
    """Absolute pose error of ``est`` against ``ref`` (evo's ``evo_ape``; ``trans_part`` = ATE).

    Args:
        est: estimated poses.
        ref: reference (ground truth).
        kind: error kind; ``trans_part`` (m) is the ATE, ``angle_deg`` the heading error.
        align: ``"none"`` or ``"se2"`` (planar Umeyama of the associated positions, evo's ``-a`` on
            planar data whenever the best fit is a proper rotation).
        max_time_diff_us: association tolerance (evo ``--t_max_diff``).
        time_offset_us: added to the estimate's stamps (evo ``--t_offset``).
    """
    if align not in ("none", "se2"):
        raise ConfigError(f"alignment must be 'none' or 'se2', got {align!r}")
    p, q, utime = _associated(est, ref, max_time_diff_us, time_offset_us)
    if align == "se2":
        p, alignment = align_se2(p, q)
    else:
        alignment = no_alignment(p.shape[0])
    errors = ape_errors(p, q, kind)
    stats = compute_statistics(errors, what=f"APE {kind} of {est.name}")
    return MetricResult("ape", kind, UNITS[kind], stats, errors, utime, alignment=alignment)


def rpe(
    est: PoseSeries,
    ref: PoseSeries,
    *,
    delta: RpeDelta | str = "1f",
    kind: ErrorKind = "trans_part",
    all_pairs: bool = False,
    rel_tol: float = 0.1,
    pairs_from_reference: bool = False,
    max_time_diff_us: int = DEFAULT_MAX_TIME_DIFF_US,
    time_offset_us: int = 0,
) -> MetricResult:
    """Relative pose error of ``est`` against ``ref`` (evo's ``evo_rpe``).

    Args:
        est: estimated poses.
        ref: reference.
        delta: pair distance, an :class:`RpeDelta` or text such as ``"1f"`` or ``"10m"``.
        kind: error kind (``trans_part`` in m, ``angle_deg`` …).
        all_pairs: overlapping pairs (evo ``--all_pairs``).
        rel_tol: relative tolerance of all-pairs matching in metres/angles (evo ``--delta_tol``).
        pairs_from_reference: select pairs on the reference's poses (evo ``--pairs_from_reference``).
        max_time_diff_us: association tolerance.
        time_offset_us: added to the estimate's stamps.
    """
    d = RpeDelta.parse(delta) if isinstance(delta, str) else delta
    p, q, utime = _associated(est, ref, max_time_diff_us, time_offset_us)
    pairs = pair_indices(q if pairs_from_reference else p, d, all_pairs=all_pairs, rel_tol=rel_tol)
    errors = rpe_errors(p, q, pairs, kind)
    stats = compute_statistics(errors, what=f"RPE {kind} {d.label} of {est.name}")
    return MetricResult("rpe", kind, UNITS[kind], stats, errors, utime[pairs[:, 1]], delta=d, pairs=pairs)


@dataclass(frozen=True)
class EvaluationConfig:
    """What :func:`evaluate_trajectory` computes.

    Attributes:
        align: ``"none"`` or ``"se2"`` for the APE.
        max_time_diff_us: association tolerance (µs; evo's default 0.01 s).
        time_offset_us: added to the estimate's stamps.
        rpe_deltas: RPE pair distances (``"1f"``, ``"10m"``, …).
        rpe_all_pairs: overlapping RPE pairs.
        rpe_rel_tol: relative tolerance for all-pairs matching.
        rpe_pairs_from_reference: select RPE pairs on the reference.
    """

    align: AlignMethod = "none"
    max_time_diff_us: int = DEFAULT_MAX_TIME_DIFF_US
    time_offset_us: int = 0
    rpe_deltas: tuple[str, ...] = ("1f", "10m")
    rpe_all_pairs: bool = False
    rpe_rel_tol: float = 0.1
    rpe_pairs_from_reference: bool = False

    def __post_init__(self) -> None:
        if self.align not in ("none", "se2"):
            raise ConfigError(f"evaluation: align must be 'none' or 'se2', got {self.align!r}")
        for text in self.rpe_deltas:
            RpeDelta.parse(text)


@dataclass(frozen=True, eq=False)
class TrajectoryEvaluation:
    """ATE, heading error and RPE of one estimate against one reference.

    Attributes:
        name: the estimate's name.
        n_estimate: rows of the estimate.
        n_reference: rows of the reference.
        n_associated: associated pairs.
        ape_translation: APE ``trans_part`` (the ATE), m.
        ape_heading: APE ``angle_deg``.
        rpe: per delta, (``trans_part``, ``angle_deg``) results; a delta for which no pair exists is
            listed in ``rpe_skipped`` instead.
        rpe_skipped: (delta label, reason).
    """

    name: str
    n_estimate: int
    n_reference: int
    n_associated: int
    ape_translation: MetricResult
    ape_heading: MetricResult
    rpe: tuple[tuple[MetricResult, MetricResult], ...]
    rpe_skipped: tuple[tuple[str, str], ...] = ()
    rpe_all_pairs: bool = False

    @property
    def alignment(self) -> Alignment | None:
        return self.ape_translation.alignment

    def as_dict(self) -> dict[str, object]:
        """JSON-serialisable summary (statistics only)."""
        return {
            "name": self.name,
            "n_estimate": self.n_estimate,
            "n_reference": self.n_reference,
            "n_associated": self.n_associated,
            "alignment": None if self.alignment is None else self.alignment.as_dict(),
            "ape_translation_m": self.ape_translation.statistics.as_dict(),
            "ape_heading_deg": self.ape_heading.statistics.as_dict(),
            "rpe_all_pairs": self.rpe_all_pairs,
            "rpe": {
                (t.delta.label if t.delta else ""): {
                    "translation_m": t.statistics.as_dict(),
                    "heading_deg": h.statistics.as_dict(),
                }
                for t, h in self.rpe
            },
            "rpe_skipped": dict(self.rpe_skipped),
        }


def evaluate_trajectory(
    est: PoseSeries, ref: PoseSeries, config: EvaluationConfig | None = None
) -> TrajectoryEvaluation:
    """ATE (APE translation), heading error (APE angle_deg) and RPE for each configured delta.

    A delta for which no pair exists (a short trajectory) is skipped and named in ``rpe_skipped``.
    """
    cfg = config if config is not None else EvaluationConfig()
    dt, off = cfg.max_time_diff_us, cfg.time_offset_us
    ate = ape(est, ref, kind="trans_part", align=cfg.align, max_time_diff_us=dt, time_offset_us=off)
    heading = ape(est, ref, kind="angle_deg", align=cfg.align, max_time_diff_us=dt, time_offset_us=off)
    rpes, skipped = [], []
    for text in cfg.rpe_deltas:
        results = []
        try:
            for kind in ("trans_part", "angle_deg"):
                results.append(
                    rpe(
                        est,
                        ref,
                        delta=text,
                        kind=kind,  # type: ignore[arg-type]
                        all_pairs=cfg.rpe_all_pairs,
                        rel_tol=cfg.rpe_rel_tol,
                        pairs_from_reference=cfg.rpe_pairs_from_reference,
                        max_time_diff_us=dt,
                        time_offset_us=off,
                    )
                )
        except DataError as e:
            skipped.append((RpeDelta.parse(text).label, str(e)))
            continue
        rpes.append((results[0], results[1]))
    return TrajectoryEvaluation(
        est.name,
        len(est),
        len(ref),
        ate.statistics.n,
        ate,
        heading,
        tuple(rpes),
        tuple(skipped),
        cfg.rpe_all_pairs,
    )
