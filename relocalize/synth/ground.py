"""The campus's ground raster: a class per cell (grass, road, walkway, building) and a brightness texture;
look-alike blocks get the ground of their source block."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from relocalize.synth.config import WorldConfig
from relocalize.synth.textures import value_noise

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
BoolArray = NDArray[np.bool_]

# Ground classes of the ground raster.
GROUND_GRASS, GROUND_ROAD, GROUND_WALKWAY, GROUND_BUILDING = 0, 1, 2, 3


def ground_raster(
    cfg: WorldConfig,
    seed: int,
    nodes: FloatArray,
    edges: IntArray,
    walkway: BoolArray,
    buildings: list[FloatArray],
) -> tuple[NDArray[np.uint8], NDArray[np.float32]]:
    """The ground raster: grass, roads and walkways drawn as thick lines, building footprints filled.

    Args:
        cfg: the world configuration (extent, ``ground_resolution_m``, ``road_width_m``).
        seed: the world's seed (the brightness texture's generators are ``[seed, 3]`` and ``[seed, 4]``).
        nodes: (P, 2) path-network nodes, metres; edges: (E, 2) node indices; walkway: (E,) True for walkways.
        buildings: footprints, each (V, 2) metres.

    Returns:
        (R, C) uint8 ground classes (``GROUND_*``), cell (i, j) centred at ((i + ½)·res, (j + ½)·res), and
        (R, C) float32 brightness factors.
    """
    import cv2

    res = cfg.ground_resolution_m
    nr, nc = int(np.ceil(cfg.extent_x_m / res)), int(np.ceil(cfg.extent_y_m / res))
    cls = np.full((nr, nc), GROUND_GRASS, dtype=np.uint8)

    def px(p: FloatArray) -> tuple[int, int]:  # (column, row) = (y, x) / res
        return round(float(p[1]) / res), round(float(p[0]) / res)

    road_px = max(round(cfg.road_width_m / res), 1)
    walk_px = max(round(3.0 / res), 1)
    for k, (a, b) in enumerate(edges):
        if walkway[k]:
            cv2.line(cls, px(nodes[a]), px(nodes[b]), GROUND_WALKWAY, walk_px)
    for k, (a, b) in enumerate(edges):
        if not walkway[k]:
            cv2.line(cls, px(nodes[a]), px(nodes[b]), GROUND_ROAD, road_px)
    for poly in buildings:
        pts = np.round(poly[:, ::-1] / res).astype(np.int32)
        cv2.fillPoly(cls, [pts], GROUND_BUILDING)
    noise = value_noise(np.random.default_rng([seed, 3]), (nr, nc), (max(nr // 8, 2), max(nc // 8, 2)))
    fine = np.random.default_rng([seed, 4]).random((nr, nc))
    gnoise = (0.88 + 0.2 * noise + 0.04 * fine).astype(np.float32)
    return cls, gnoise


def copy_block_ground(
    gclass: NDArray[np.uint8],
    gnoise: NDArray[np.float32],
    copy_of: dict[tuple[int, int], tuple[int, int]],
    block_size: tuple[float, float],
    res: float,
) -> None:
    """Give each look-alike block the ground (class and texture) of its source block, in place."""
    bx, by = round(block_size[0] / res), round(block_size[1] / res)
    for (di, dj), (si, sj) in copy_of.items():
        dst = (slice(di * bx, (di + 1) * bx), slice(dj * by, (dj + 1) * by))
        src = (slice(si * bx, (si + 1) * bx), slice(sj * by, (sj + 1) * by))
        if gclass[dst].shape == gclass[src].shape:
            gclass[dst] = gclass[src]
            gnoise[dst] = gnoise[src]
