"""Teleport targets for kidnapped-robot sessions.

A teleport carries the robot to another place on the path network (kind ``teleport``) or into the open
featureless field (kind ``teleport-featureless``); the odometry does not see it. The session builder
(:mod:`relocalize.synth.session`) cuts the route there and records an :class:`~relocalize.types.Events`
row.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from relocalize.synth.world import World

FloatArray = NDArray[np.float64]

TELEPORT = "teleport"
TELEPORT_FEATURELESS = "teleport-featureless"


@dataclass(frozen=True)
class TeleportTarget:
    """Where a teleport lands.

    Attributes:
        kind: ``teleport`` or ``teleport-featureless``.
        pose: (3,) world_T_body after the teleport, on the path network, heading along the edge.
        next_node: the node the robot drives to first.
    """

    kind: str
    pose: FloatArray
    next_node: int


def teleport_kinds(rng: np.random.Generator, count: int, featureless_fraction: float) -> list[str]:
    """``count`` kinds, ``round(count · featureless_fraction)`` of them featureless, in random order."""
    n_f = round(count * featureless_fraction)
    kinds = [TELEPORT_FEATURELESS] * n_f + [TELEPORT] * (count - n_f)
    return [kinds[int(k)] for k in rng.permutation(count)]


def choose_target(
    world: World, rng: np.random.Generator, kind: str, here_xy: FloatArray, min_distance_m: float
) -> TeleportTarget:
    """A landing place of the given kind at least ``min_distance_m`` from ``here_xy``.

    When no path point of the asked kind is far enough (a world without a field, say), the farthest
    candidate is used and the kind says what it really is (``teleport`` if it is not featureless).
    """
    pts = world.path_points(2.0)
    featureless = world.is_featureless(pts)
    want = featureless if kind == TELEPORT_FEATURELESS else ~featureless
    far = np.linalg.norm(pts - np.asarray(here_xy)[None, :2], axis=1) >= min_distance_m
    cand = np.flatnonzero(want & far)
    if cand.size == 0:
        cand = np.flatnonzero(far) if np.any(far) else np.arange(pts.shape[0])
    k = int(cand[int(rng.integers(cand.size))])
    xy = pts[k]
    real_kind = TELEPORT_FEATURELESS if featureless[k] else TELEPORT
    _, edge, _ = world.nearest_path_point(xy[None])
    a, b = (int(v) for v in world.edges[int(edge[0])])
    forward = rng.random() < 0.5
    nxt = b if forward else a
    d = world.nodes[nxt] - xy
    heading = float(np.arctan2(d[1], d[0]))
    return TeleportTarget(real_kind, np.array([xy[0], xy[1], heading]), nxt)
