"""Time association of two pose series, with evo's ``nearest_time`` semantics (evo ≥ 1.38).

evo starts from the trajectory with fewer poses and, for each of its stamps, takes the closest stamp of
the other one (ties go to the earlier stamp), keeping the pair when |Δt| ≤ max_diff. Matches need not be
unique. Here times are int64 microseconds, so the comparison is exact (evo compares float seconds; its
default ``--t_max_diff 0.01`` s is 10,000 µs).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from relocalize.errors import DataError
from relocalize.types import IntArray, PoseSeries

DEFAULT_MAX_TIME_DIFF_US = 10_000


@dataclass(frozen=True, eq=False)
class Association:
    """Index pairs of associated poses.

    Attributes:
        est_index: (n,) rows of the estimate.
        ref_index: (n,) rows of the reference.
    """

    est_index: IntArray
    ref_index: IntArray

    def __len__(self) -> int:
        return int(self.est_index.shape[0])


def matching_time_indices(
    stamps_1: IntArray, stamps_2: IntArray, max_diff_us: int, offset_2_us: int = 0
) -> tuple[IntArray, IntArray]:
    """For each stamp of ``stamps_1`` the nearest of ``stamps_2 + offset`` within ``max_diff_us``.

    Args:
        stamps_1: (n1,) int64 µs, any order.
        stamps_2: (n2,) int64 µs, sorted (non-decreasing).
        max_diff_us: largest accepted |Δt|.
        offset_2_us: added to ``stamps_2``.

    Returns:
        Matching index arrays into ``stamps_1`` and ``stamps_2``, in the order of ``stamps_1``.
    """
    s1 = np.asarray(stamps_1, dtype=np.int64)
    s2 = np.asarray(stamps_2, dtype=np.int64) + np.int64(offset_2_us)
    if s2.size == 0 or s1.size == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    md = np.int64(max_diff_us)
    in_range = (s1 >= s2[0] - md) & (s1 <= s2[-1] + md)
    hi = np.minimum(np.searchsorted(s2, s1, side="right"), s2.size - 1)
    diff_ub = s2[hi] - s1  # signed: negative when hi was clamped to the last stamp, as in evo
    big = np.iinfo(np.int64).max
    diff_lb = np.where(hi > 0, s1 - s2[np.maximum(hi - 1, 0)], big)
    take_ub = (diff_ub <= md) & (diff_ub < diff_lb)
    take_lb = ~take_ub & (diff_lb <= md) & (diff_lb <= diff_ub)
    keep = in_range & (take_ub | take_lb)
    best = np.where(take_ub, hi, hi - 1)
    return np.flatnonzero(keep).astype(np.int64), best[keep].astype(np.int64)


def associate(
    est: PoseSeries,
    ref: PoseSeries,
    *,
    max_time_diff_us: int = DEFAULT_MAX_TIME_DIFF_US,
    time_offset_us: int = 0,
) -> Association:
    """Pairs of estimate and reference rows at (nearly) the same time, as ``evo.core.sync`` forms them.

    Args:
        est: the estimate (strictly increasing utime).
        ref: the reference.
        max_time_diff_us: largest accepted time difference (evo ``--t_max_diff``, in µs).
        time_offset_us: added to the estimate's stamps (evo's ``--t_offset``, which applies to the second
            trajectory of ``evo_ape ref est``).

    Returns:
        The index pairs, ordered by the shorter series' rows.

    Raises:
        DataError: when no pose can be associated (evo's ``SyncException``).
    """
    if len(est) > len(ref):
        ref_idx, est_idx = matching_time_indices(ref.utime, est.utime, max_time_diff_us, time_offset_us)
    else:
        est_idx, ref_idx = matching_time_indices(est.utime, ref.utime, max_time_diff_us, -time_offset_us)
    if est_idx.size == 0:
        raise DataError(
            f"no pose of {est.name} ({len(est)} rows) is within {max_time_diff_us} µs of one of "
            f"{ref.name} ({len(ref)} rows)"
        )
    return Association(est_idx, ref_idx)
