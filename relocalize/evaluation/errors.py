"""Per-frame errors of a trajectory against ground truth interpolated at its frames: the one error of
every score (the replay's metrics.json, the report's tables, a sweep's result rows, the pipelines'
figures), so that they agree wherever the ground truth has holes.

A frame is *scored* when it has an estimate (finite x, y) and the ground truth covers its time under the
gap rule of :mod:`relocalize.evaluation.coverage` (inside its span, in no gap longer than
``max_gap_us``). Every other frame is counted under one reason, the ground truth's first:
``outside_groundtruth``, ``groundtruth_gap``, then ``no_estimate``. At a scored frame, with P the
estimate and Q the ground truth there, the position error is evo's APE ``trans_part`` ‖t(P) − t(Q)‖ (m)
and the heading error its ``angle_rad`` |θ(P⁻¹Q)| (rad; NaN where the estimate has no heading); the signed
error P − Q (dx, dy, wrapped dθ) in world axes is kept for covariance checks (NEES, σ along the error).
No alignment: a localization is judged in the map's own frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from relocalize.errors import DataError
from relocalize.evaluation.coverage import ReferenceCoverage, reference_coverage
from relocalize.evaluation.metrics import ape_errors
from relocalize.geometry import wrap_angle
from relocalize.types import FloatArray, IntArray, PoseSeries, interpolate_poses

#: Why a frame is not scored, in the order a frame is assigned one.
NOT_SCORED_REASONS: tuple[str, ...] = ("outside_groundtruth", "groundtruth_gap", "no_estimate")


@dataclass(frozen=True, eq=False)
class FrameErrors:
    """Errors of M frames against ground truth (module docstring); NaN wherever a frame is not scored.

    Attributes:
        utime: (M,) int64 µs, the frames' times as given.
        estimate: (M, 3) the estimate at each frame (x, y m, θ rad; NaN where absent), as given.
        truth: (M, 3) ground truth interpolated at each scored frame.
        error: (M, 3) estimate − truth: dx, dy (m) and dθ wrapped to (−π, π] (rad).
        position_m: (M,) position error ‖(dx, dy)‖ (m).
        heading_rad: (M,) absolute heading error (rad); NaN also where the estimate has no heading.
        coverage: the ground truth's coverage of every frame (the gap rule and its outcome).
        no_estimate: (M,) True where the estimate's x or y is not finite.
    """

    utime: IntArray
    estimate: FloatArray
    truth: FloatArray
    error: FloatArray
    position_m: FloatArray
    heading_rad: FloatArray
    coverage: ReferenceCoverage
    no_estimate: NDArray[np.bool_]

    @property
    def scored(self) -> NDArray[np.bool_]:
        """(M,) True at the frames scored."""
        return self.coverage.covered & ~self.no_estimate

    def not_scored(self) -> dict[str, NDArray[np.bool_]]:
        """Reason → (M,) mask of the frames not scored for it (disjoint; :data:`NOT_SCORED_REASONS`)."""
        return {
            "outside_groundtruth": self.coverage.outside.copy(),
            "groundtruth_gap": self.coverage.in_gap.copy(),
            "no_estimate": self.coverage.covered & self.no_estimate,
        }

    def counts(self) -> dict[str, int]:
        """``{"scored": …, "outside_groundtruth": …, "groundtruth_gap": …, "no_estimate": …}`` (frames)."""
        out = {"scored": int(np.count_nonzero(self.scored))}
        out.update({k: int(np.count_nonzero(v)) for k, v in self.not_scored().items()})
        return out

    def scored_series(self, name: str = "estimate") -> tuple[PoseSeries, PoseSeries]:
        """(estimate, ground truth) at the scored frames, as pose series for aligned ATE and RPE.

        Raises:
            DataError: a scored frame's estimate has no heading (position-only frames have no pose).
        """
        s = self.scored
        est = PoseSeries(self.utime[s], self.estimate[s], name=name)
        return est, PoseSeries(self.utime[s], self.truth[s], name="groundtruth")


def frame_errors(
    groundtruth: PoseSeries, utime: IntArray, pose: FloatArray, *, max_gap_us: int | None
) -> FrameErrors:
    """Errors of the poses at ``utime`` against ``groundtruth`` interpolated there (module docstring).

    Args:
        groundtruth: the reference (strictly increasing utime; may be empty: then nothing is scored).
        utime: (M,) int64 µs frame times.
        pose: (M, 3) estimate at each frame (x, y m, θ rad, world frame); a row with non-finite x or y
            has no estimate, a non-finite θ no heading.
        max_gap_us: the gap rule, the largest ground-truth gap (µs) interpolated across (None: no limit;
            the replay's is ``max_groundtruth_gap_s``, default
            :data:`relocalize.evaluation.coverage.DEFAULT_MAX_GROUNDTRUTH_GAP_US`).

    Returns:
        The per-frame errors and why each unscored frame is not scored.

    Raises:
        DataError: ``utime`` and ``pose`` do not have M and (M, 3) rows.
    """
    q = np.asarray(utime, dtype=np.int64)
    p = np.asarray(pose, dtype=np.float64)
    if q.ndim != 1 or p.shape != (q.shape[0], 3):
        raise DataError(f"frame errors: expected (M,) times and (M, 3) poses, got {q.shape} and {p.shape}")
    no_estimate = ~np.all(np.isfinite(p[:, :2]), axis=1)
    coverage = reference_coverage(groundtruth, q, max_gap_us=max_gap_us)
    scored = coverage.covered & ~no_estimate
    truth = np.full(p.shape, np.nan)
    error = np.full(p.shape, np.nan)
    position = np.full(q.shape[0], np.nan)
    heading = np.full(q.shape[0], np.nan)
    if np.any(scored):
        truth[scored] = interpolate_poses(groundtruth, q[scored], max_gap_us=max_gap_us)
        error[scored] = p[scored] - truth[scored]
        error[scored, 2] = wrap_angle(error[scored, 2])
        position[scored] = ape_errors(p[scored], truth[scored], "trans_part")
        with_heading = scored & np.isfinite(p[:, 2])
        if np.any(with_heading):
            heading[with_heading] = ape_errors(p[with_heading], truth[with_heading], "angle_rad")
    return FrameErrors(q, p.copy(), truth, error, position, heading, coverage, no_estimate)
