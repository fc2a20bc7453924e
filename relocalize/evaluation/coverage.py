"""Where a reference trajectory (ground truth) may be interpolated: the one gap rule of every error.

A query time is *covered* when it lies inside the reference's time span and the two reference rows around
it are at most ``max_gap_us`` apart (a query exactly at a reference row is always covered). The rule is
the one :func:`relocalize.types.interpolate_poses` enforces with ``max_gap_us``: this module only says
beforehand which queries it would refuse, so that a caller can leave them out and count them instead of
scoring a frame against a straight line drawn across a hole in the ground truth. The replay, its metrics
and the report all judge ground truth with it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from relocalize.types import IntArray, PoseSeries, in_gaps, interpolate_poses

#: Largest ground-truth gap (µs) across which a reference pose is still interpolated (the NCLT reader's
#: ``max_gt_gap_s`` default: NCLT ground truth comes at about 100 Hz outside its holes).
DEFAULT_MAX_GROUNDTRUTH_GAP_US = 1_000_000


@dataclass(frozen=True, eq=False)
class ReferenceCoverage:
    """Which query times a reference covers, and why the others are not.

    Attributes:
        covered: (M,) True where the reference may be interpolated.
        outside: (M,) True where the query lies before the reference's first or after its last row.
        in_gap: (M,) True where the query lies inside the span but between two rows more than
            ``max_gap_us`` apart.
        max_gap_us: the rule applied (None: no limit).
    """

    covered: NDArray[np.bool_]
    outside: NDArray[np.bool_]
    in_gap: NDArray[np.bool_]
    max_gap_us: int | None

    def counts(self) -> dict[str, int]:
        """``{"scored": …, "groundtruth_gap": …, "outside_groundtruth": …}`` (frames)."""
        return {
            "scored": int(np.count_nonzero(self.covered)),
            "groundtruth_gap": int(np.count_nonzero(self.in_gap)),
            "outside_groundtruth": int(np.count_nonzero(self.outside)),
        }


def reference_coverage(
    reference: PoseSeries, utime: IntArray, *, max_gap_us: int | None
) -> ReferenceCoverage:
    """Which of the query times ``reference`` covers (module docstring).

    Args:
        reference: the reference poses (strictly increasing utime; may be empty).
        utime: (M,) int64 µs query times, any order.
        max_gap_us: largest gap between the two bracketing rows; None = no limit.

    Returns:
        The coverage of each query.
    """
    q = np.asarray(utime, dtype=np.int64)
    t = reference.utime
    if t.shape[0] == 0:
        none = np.zeros(q.shape, dtype=bool)
        return ReferenceCoverage(none, ~none, none.copy(), max_gap_us)
    outside = (q < t[0]) | (q > t[-1])
    in_gap = np.zeros(q.shape, dtype=bool)
    if max_gap_us is not None:
        in_gap = ~outside & in_gaps(t, q, max_gap_us)
    return ReferenceCoverage(~outside & ~in_gap, outside, in_gap, max_gap_us)


def reference_at(
    reference: PoseSeries, utime: IntArray, *, max_gap_us: int | None, name: str | None = None
) -> tuple[PoseSeries, ReferenceCoverage]:
    """The reference interpolated at the covered query times, and the coverage of every query.

    Args:
        reference: as :func:`reference_coverage`.
        utime: (M,) int64 µs query times, strictly increasing.
        max_gap_us: as :func:`reference_coverage`.
        name: the returned series' name (default: the reference's).

    Returns:
        (series at the covered queries, possibly empty; the coverage of all M queries).
    """
    coverage = reference_coverage(reference, utime, max_gap_us=max_gap_us)
    q = np.asarray(utime, dtype=np.int64)[coverage.covered]
    pose = interpolate_poses(reference, q, max_gap_us=max_gap_us) if q.size else np.zeros((0, 3))
    return PoseSeries(q, pose, name=name or reference.name), coverage
