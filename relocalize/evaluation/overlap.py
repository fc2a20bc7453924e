"""Where a test route meets the training data: two different notions, kept apart by name.

- :func:`covered_by_training` (per frame, place *and* view): a test frame is *covered* when some
  training frame lies within 5 m and 30° of it. An appearance regressor cannot localize where it never
  was nor in a direction it never looked, so the regressor studies report the covered frames apart
  (docs/results.md "covered", docs/regressor.md).
- :func:`posenet_overlap` (per place, all routes): a position is in PoseNet++'s *overlap* area when it lies
  within 10 m of **every** training route; PoseNet++ trained and tested on the part of NCLT its four
  training routes share, and pipelines/nclt.py's ``--area overlap`` restricts the study to it
  (docs/nclt.md). Heading plays no part, and a place one training route saw is not enough.

A covered frame need not be in the overlap (one training route suffices) and a frame in the overlap need
not be covered (the routes may pass in the other direction, or 6–10 m away).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

from relocalize.errors import DataError
from relocalize.geometry import wrap_angle
from relocalize.types import FloatArray

#: :func:`covered_by_training`'s defaults: a training frame within this distance (m) and heading (rad).
COVERED_RADIUS_M = 5.0
COVERED_HEADING_RAD = float(np.radians(30.0))
#: :func:`posenet_overlap`'s default: within this distance (m) of every training route.
OVERLAP_RADIUS_M = 10.0


def covered_by_training(
    training_pose: FloatArray,
    query_pose: FloatArray,
    *,
    radius_m: float = COVERED_RADIUS_M,
    heading_rad: float = COVERED_HEADING_RAD,
) -> NDArray[np.bool_]:
    """(M,) True where a query pose has a training pose within ``radius_m`` and ``heading_rad``
    (both bounds inclusive; module docstring).

    Args:
        training_pose: (N, 3) world poses (x, y m, θ rad) of the training frames, any number of sessions.
        query_pose: (M, 3) world poses of the test frames.
        radius_m: the largest distance (m) between the two positions.
        heading_rad: the largest absolute heading difference (rad), wrapped.
    """
    from scipy.spatial import cKDTree  # scipy.spatial only where this is asked

    out = np.zeros(query_pose.shape[0], dtype=bool)
    if training_pose.shape[0] == 0 or query_pose.shape[0] == 0:
        return out
    tree = cKDTree(training_pose[:, :2])
    for i, near in enumerate(tree.query_ball_point(query_pose[:, :2], radius_m)):
        if near:
            dh = np.abs(wrap_angle(training_pose[near, 2] - query_pose[i, 2]))
            out[i] = bool((dh <= heading_rad).any())
    return out


def posenet_overlap(
    route_xy: Sequence[FloatArray], xy: FloatArray, *, radius_m: float = OVERLAP_RADIUS_M
) -> NDArray[np.bool_]:
    """(M,) True where a position lies closer than ``radius_m`` to every training route (module docstring).

    Args:
        route_xy: each training route's world positions (K_i, 2), m, dense along the route (a route is
            the points given, not the lines between them: thin ground truth to about 1 m, no more).
        xy: (M, 2) world positions to test, m.
        radius_m: the distance (m) every route must pass within.

    Raises:
        DataError: no route, or a route without positions.
    """
    from scipy.spatial import cKDTree  # scipy.spatial only where this is asked

    if len(route_xy) == 0:
        raise DataError("PoseNet++ overlap: no training route given")
    inside = np.ones(xy.shape[0], dtype=bool)
    for k, route in enumerate(route_xy):
        if route.shape[0] == 0:
            raise DataError(f"PoseNet++ overlap: training route {k} has no positions")
        distance, _ = cKDTree(route).query(xy, distance_upper_bound=radius_m)
        inside &= np.isfinite(distance)
    return inside
