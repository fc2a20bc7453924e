"""Procedural facade textures and value noise (numpy only, deterministic by the generator given).

A facade texture is an albedo image (h, w, 3) float32 in [0, 1] with one texel per 1/texels_per_m
metres, top row first: wall colour with brick-like noise, floor bands, a grid of windows each with its
own glass brightness (so that no two facades look alike unless copied), doors on the ground floor,
pilasters and the occasional sign.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

# Wall colours of the building styles (RGB albedo): brick, dark brick, sandstone, concrete, white
# panel, blue-grey glass, ochre, green-grey.
WALL_COLOURS: tuple[tuple[float, float, float], ...] = (
    (0.56, 0.28, 0.20),
    (0.38, 0.20, 0.15),
    (0.76, 0.66, 0.50),
    (0.58, 0.58, 0.56),
    (0.86, 0.85, 0.80),
    (0.36, 0.45, 0.55),
    (0.72, 0.55, 0.25),
    (0.45, 0.52, 0.46),
)


def value_noise(rng: np.random.Generator, shape: tuple[int, int], cells: tuple[int, int]) -> FloatArray:
    """Smooth noise in [0, 1]: a random (cells + 1) lattice bilinearly interpolated to ``shape``."""
    lattice = rng.random((cells[0] + 1, cells[1] + 1))
    yi = np.linspace(0.0, cells[0], shape[0], endpoint=False)
    xi = np.linspace(0.0, cells[1], shape[1], endpoint=False)
    y0, x0 = yi.astype(np.int64), xi.astype(np.int64)
    fy, fx = (yi - y0)[:, None], (xi - x0)[None, :]
    fy, fx = fy * fy * (3 - 2 * fy), fx * fx * (3 - 2 * fx)
    a = lattice[y0][:, x0]
    b = lattice[y0][:, x0 + 1]
    c = lattice[y0 + 1][:, x0]
    d = lattice[y0 + 1][:, x0 + 1]
    return np.asarray((a * (1 - fx) + b * fx) * (1 - fy) + (c * (1 - fx) + d * fx) * fy)


def facade_texture(
    rng: np.random.Generator,
    length_m: float,
    height_m: float,
    texels_per_m: float,
    floor_height_m: float,
    *,
    style_seed: int,
) -> NDArray[np.float32]:
    """The albedo of one facade.

    Args:
        rng: generator for this facade's own details (window brightness, doors, sign).
        length_m: facade length.
        height_m: wall height.
        texels_per_m: texture resolution.
        floor_height_m: storey height.
        style_seed: the building's style (wall colour, window size and spacing), shared by its facades.

    Returns:
        (h, w, 3) float32 albedo, h = ceil(height·tpm), w = ceil(length·tpm), top row first.
    """
    style = np.random.default_rng(style_seed)
    wall = np.array(WALL_COLOURS[int(style.integers(len(WALL_COLOURS)))]) * style.uniform(0.85, 1.15, 3)
    win_w = style.uniform(0.9, 2.4)
    spacing = win_w + style.uniform(0.8, 2.5)
    win_h = style.uniform(1.0, 2.0)
    sill = style.uniform(0.6, floor_height_m - win_h - 0.3)
    glass = np.array((0.16, 0.2, 0.26)) * style.uniform(0.7, 1.3, 3)
    band = style.uniform(0.6, 1.3)
    pilaster_every = int(style.integers(2, 6))

    w = max(int(np.ceil(length_m * texels_per_m)), 1)
    h = max(int(np.ceil(height_m * texels_per_m)), 1)
    s = (np.arange(w) + 0.5) / texels_per_m  # metres along the facade
    z = height_m - (np.arange(h) + 0.5) / texels_per_m  # metres above the ground, top row first
    floor = np.floor(z / floor_height_m).astype(np.int64)
    zf = z - floor * floor_height_m
    phase = rng.uniform(0.0, spacing)
    col = np.floor((s - phase) / spacing).astype(np.int64)
    sm = (s - phase) - col * spacing

    img = np.empty((h, w, 3))
    brick = 0.88 + 0.24 * rng.random((h, w)) * (0.5 + 0.5 * value_noise(rng, (h, w), (3, max(w // 20, 2))))
    img[:] = wall[None, None, :] * brick[..., None]
    in_band = (zf < 0.3)[:, None] & (floor > 0)[:, None]
    img = np.where(in_band[..., None], img * band, img)
    pil = (np.mod(col, pilaster_every) == 0) & (sm > spacing - 0.45)
    img[:, pil] *= 0.8

    n_floors = int(floor.max()) + 1
    n_cols = int(col.max() - col.min()) + 1
    brightness = rng.uniform(0.4, 2.6, size=(n_floors, n_cols))
    brightness[rng.random((n_floors, n_cols)) < 0.15] = 3.5  # lit or sun-reflecting windows
    is_win = (sm < win_w)[None, :] & ((zf > sill) & (zf < sill + win_h))[:, None]
    is_win &= (z < height_m - 0.6)[:, None]
    wb = brightness[np.clip(floor, 0, n_floors - 1)][:, np.clip(col - col.min(), 0, n_cols - 1)]
    win_colour = np.clip(glass[None, None, :] * wb[..., None], 0.0, 1.0)
    img = np.where(is_win[..., None], win_colour, img)

    # doors on the ground floor
    n_doors = int(rng.integers(0, max(2, int(length_m // 12)) + 1))
    door_colour = np.array((0.25, 0.16, 0.1)) * rng.uniform(0.6, 1.6)
    for centre in rng.uniform(1.5, max(length_m - 1.5, 1.6), n_doors):
        dmask = (np.abs(s - centre) < 0.9)[None, :] & (z < 2.4)[:, None]
        img = np.where(dmask[..., None], door_colour, img)
    # an occasional sign: a saturated rectangle
    if rng.random() < 0.4 and length_m > 6 and height_m > 5:
        c0 = rng.uniform(1.0, length_m - 4.0)
        width = rng.uniform(2.0, 4.0)
        z0 = rng.uniform(2.6, min(height_m - 1.0, 5.0))
        smask = ((s > c0) & (s < c0 + width))[None, :] & ((z > z0) & (z < z0 + 0.9))[:, None]
        img = np.where(smask[..., None], rng.random(3), img)
    # cornice
    img[z > height_m - 0.4] *= 0.7
    return np.clip(img, 0.0, 1.0).astype(np.float32)
