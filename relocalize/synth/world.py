"""The synthetic campus: roads, buildings with textured facades, an open field, look-alike blocks.

The world frame is NED like NCLT's: x north, y east, headings from x toward y. Everything is generated
from one seed by :func:`make_world`; the :class:`World` holds flat numpy arrays that the renderer and the
regressor simulator read (facade segments, a texture atlas, billboard objects, a ground raster, the path
network) and answers the place queries experiments need (featureless, aliased, free positions, nearest
path point). The path network is drawn by :mod:`relocalize.synth.paths`, the ground raster by
:mod:`relocalize.synth.ground`; the blocks, their buildings, trees and poles and the look-alike pairs here.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from relocalize.errors import ConfigError
from relocalize.synth.config import WorldConfig
from relocalize.synth.ground import copy_block_ground, ground_raster
from relocalize.synth.paths import path_network
from relocalize.synth.textures import facade_texture

logger = logging.getLogger(__name__)

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
BoolArray = NDArray[np.bool_]

# Region labels returned by World.region_labels.
ORDINARY, FEATURELESS, ALIASED = 0, 1, 2
REGION_NAMES: tuple[str, ...] = ("ordinary", "featureless", "aliased")

# Billboard object kinds.
OBJ_TRUNK, OBJ_CROWN, OBJ_POLE, OBJ_LAMP = 0, 1, 2, 3


@dataclass(frozen=True, eq=False)
class World:
    """A generated campus (read-only arrays).

    Attributes:
        config: the world configuration it was made from.
        seed: the seed it was made from.
        facade_start: (S, 2) start point of each facade segment, metres.
        facade_vector: (S, 2) end − start, metres (buildings are counter-clockwise in (x, y), so the
            outward normal is (vy, −vx)/|v|).
        facade_normal: (S, 2) outward unit normal.
        facade_length: (S,) metres.
        facade_height: (S,) wall height, metres.
        facade_building: (S,) index of the building.
        facade_alias: (S,) True for facades of a look-alike block.
        facade_alias_offset: (S, 2) translation from this facade to its look-alike twin (zero if none).
        texture_offset: (S,) int64 start of the facade's texture in ``atlas`` (row-major, top row first).
        texture_width: (S,) texels along the facade.
        texture_height: (S,) texels up the facade.
        atlas: (T, 3) float32 albedo in [0, 1] of every texel of every facade.
        buildings: polygons (V, 2), counter-clockwise.
        object_xy: (M, 2) billboard centres (trees' trunks and crowns, poles, lamps).
        object_radius: (M,) metres.
        object_z: (M, 2) bottom and top height, metres.
        object_kind: (M,) one of OBJ_TRUNK, OBJ_CROWN, OBJ_POLE, OBJ_LAMP.
        object_colour: (M, 3) float32 albedo.
        nodes: (P, 2) path-network nodes.
        edges: (E, 2) int64 node indices.
        edge_walkway: (E,) True for the walkways across the field (False: roads).
        home_node: node every session starts from.
        ground_class: (R, C) uint8 raster of ground classes (``synth.ground.GROUND_*``), cell (i, j)
            centred at ((i + ½)·res, (j + ½)·res).
        ground_noise: (R, C) float32 brightness factor of the ground raster.
        field_rect: (x0, x1, y0, y1) of the open field, or None.
    """

    config: WorldConfig
    seed: int
    facade_start: FloatArray
    facade_vector: FloatArray
    facade_normal: FloatArray
    facade_length: FloatArray
    facade_height: FloatArray
    facade_building: IntArray
    facade_alias: BoolArray
    facade_alias_offset: FloatArray
    texture_offset: IntArray
    texture_width: IntArray
    texture_height: IntArray
    atlas: NDArray[np.float32]
    buildings: tuple[FloatArray, ...]
    object_xy: FloatArray
    object_radius: FloatArray
    object_z: FloatArray
    object_kind: IntArray
    object_colour: NDArray[np.float32]
    nodes: FloatArray
    edges: IntArray
    edge_walkway: BoolArray
    home_node: int
    ground_class: NDArray[np.uint8]
    ground_noise: NDArray[np.float32]
    field_rect: tuple[float, float, float, float] | None

    @property
    def extent(self) -> tuple[float, float]:
        """(extent_x_m, extent_y_m)."""
        return self.config.extent_x_m, self.config.extent_y_m

    # ----------------------------------------------------------------------------------------------
    # Place queries

    def facade_distance(self, xy: FloatArray) -> tuple[FloatArray, IntArray]:
        """Distance from each point to the nearest facade and that facade's index.

        Args:
            xy: (P, 2) points, metres.

        Returns:
            (P,) distances in metres and (P,) facade indices.
        """
        p = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        d, idx = _segment_distance(p, self.facade_start, self.facade_vector)
        return d, idx

    def is_featureless(self, xy: FloatArray) -> BoolArray:
        """(P,) True where no facade is within ``featureless_distance_m`` (open grass, sky, path)."""
        d, _ = self.facade_distance(xy)
        return np.asarray(d > self.config.featureless_distance_m)

    def _alias_mask(self, xy: FloatArray) -> tuple[BoolArray, IntArray]:
        """Aliased points and the nearest look-alike facade of each point."""
        p = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        alias = self.facade_alias
        if not np.any(alias):
            return np.zeros(p.shape[0], dtype=bool), np.zeros(p.shape[0], dtype=np.int64)
        d_alias, i_alias = _segment_distance(p, self.facade_start[alias], self.facade_vector[alias])
        d_other, _ = _segment_distance(p, self.facade_start[~alias], self.facade_vector[~alias])
        lim = self.config.alias_distance_m
        idx = np.flatnonzero(alias)[i_alias]
        # the twin place must look the same too: no other facade near it either
        d_twin, _ = _segment_distance(
            p + self.facade_alias_offset[idx], self.facade_start[~alias], self.facade_vector[~alias]
        )
        mask = (d_alias <= lim) & (d_other > lim) & (d_twin > lim)
        return np.asarray(mask), idx

    def is_aliased(self, xy: FloatArray) -> BoolArray:
        """(P,) True where every facade within ``alias_distance_m`` belongs to a look-alike block (and
        one does): the view there is the same as at the twin place."""
        return self._alias_mask(xy)[0]

    def alias_offset(self, xy: FloatArray) -> FloatArray:
        """(P, 2) translation to the look-alike twin place (zero where not aliased)."""
        mask, idx = self._alias_mask(xy)
        return np.where(mask[:, None], self.facade_alias_offset[idx], 0.0)

    def region_labels(self, xy: FloatArray) -> NDArray[np.int8]:
        """(P,) ORDINARY, FEATURELESS or ALIASED (names in :data:`REGION_NAMES`)."""
        d, _ = self.facade_distance(xy)
        out = np.full(d.shape, ORDINARY, dtype=np.int8)
        out[d > self.config.featureless_distance_m] = FEATURELESS
        out[self._alias_mask(xy)[0]] = ALIASED
        return out

    def inside_building(self, xy: FloatArray, margin_m: float = 0.0) -> BoolArray:
        """(P,) True inside a building footprint (or within ``margin_m`` of a facade)."""
        p = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        inside = np.zeros(p.shape[0], dtype=bool)
        for poly in self.buildings:
            inside |= _point_in_polygon(p, poly)
        if margin_m > 0:
            d, _ = self.facade_distance(p)
            inside |= d < margin_m
        return inside

    def random_free_positions(self, rng: np.random.Generator, n: int, margin_m: float = 1.0) -> FloatArray:
        """(n, 2) uniform random positions outside buildings and objects, inside the campus."""
        out: list[FloatArray] = []
        got = 0
        ex, ey = self.extent
        while got < n:
            cand = rng.uniform((0.0, 0.0), (ex, ey), size=(max(2 * (n - got), 16), 2))
            ok = ~self.inside_building(cand, margin_m)
            if self.object_xy.shape[0]:
                dobj = np.linalg.norm(cand[:, None, :] - self.object_xy[None], axis=-1) - self.object_radius
                ok &= np.min(dobj, axis=1) > margin_m
            cand = cand[ok]
            out.append(cand)
            got += cand.shape[0]
        return np.concatenate(out)[:n]

    def nearest_path_point(self, xy: FloatArray) -> tuple[FloatArray, IntArray, FloatArray]:
        """Projection of each point onto the path network.

        Args:
            xy: (P, 2) points.

        Returns:
            (P, 2) nearest points on the network, (P,) edge indices, (P,) fraction along each edge
            (0 at ``edges[e, 0]``, 1 at ``edges[e, 1]``).
        """
        p = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        a = self.nodes[self.edges[:, 0]]
        v = self.nodes[self.edges[:, 1]] - a
        _, e = _segment_distance(p, a, v)
        s = np.einsum("pk,pk->p", p - a[e], v[e]) / np.einsum("pk,pk->p", v[e], v[e])
        s = np.clip(s, 0.0, 1.0)
        return a[e] + s[:, None] * v[e], e, s

    def path_points(self, spacing_m: float = 1.0) -> FloatArray:
        """(Q, 2) points every ``spacing_m`` along every edge of the path network."""
        pts = []
        for a, b in self.edges:
            pa, pb = self.nodes[a], self.nodes[b]
            n = max(int(np.linalg.norm(pb - pa) / spacing_m), 1)
            s = np.arange(n) / n
            pts.append(pa + s[:, None] * (pb - pa))
        return np.concatenate(pts)


# --------------------------------------------------------------------------------------------------
# Geometry helpers


def _segment_distance(p: FloatArray, a: FloatArray, v: FloatArray) -> tuple[FloatArray, IntArray]:
    """Distance from points (P, 2) to segments a + s·v, s ∈ [0, 1]; (P,) minimum and argmin."""
    if a.shape[0] == 0:
        return np.full(p.shape[0], np.inf), np.zeros(p.shape[0], dtype=np.int64)
    out_d = np.empty(p.shape[0])
    out_i = np.empty(p.shape[0], dtype=np.int64)
    vv = np.maximum(np.einsum("sk,sk->s", v, v), 1e-12)
    chunk = 4096
    for lo in range(0, p.shape[0], chunk):
        q = p[lo : lo + chunk, None, :] - a[None]
        s = np.clip(np.einsum("psk,sk->ps", q, v) / vv, 0.0, 1.0)
        r = q - s[..., None] * v[None]
        d2 = np.einsum("psk,psk->ps", r, r)
        i = np.argmin(d2, axis=1)
        out_i[lo : lo + chunk] = i
        out_d[lo : lo + chunk] = np.sqrt(d2[np.arange(d2.shape[0]), i])
    return out_d, out_i


def _point_in_polygon(p: FloatArray, poly: FloatArray) -> BoolArray:
    """Even–odd rule: (P,) True where the points lie inside the polygon (V, 2)."""
    x, y = p[:, 0:1], p[:, 1:2]
    x0, y0 = poly[:, 0][None], poly[:, 1][None]
    x1, y1 = np.roll(poly[:, 0], -1)[None], np.roll(poly[:, 1], -1)[None]
    crosses = (y0 > y) != (y1 > y)
    with np.errstate(divide="ignore", invalid="ignore"):
        xi = x0 + (y - y0) * (x1 - x0) / (y1 - y0)
    return np.asarray(np.sum(crosses & (x < xi), axis=1) % 2 == 1)


def _ccw(poly: FloatArray) -> FloatArray:
    area = 0.5 * np.sum(poly[:, 0] * np.roll(poly[:, 1], -1) - np.roll(poly[:, 0], -1) * poly[:, 1])
    return poly if area > 0 else poly[::-1].copy()


# --------------------------------------------------------------------------------------------------
# Generation


@dataclass
class _BlockContent:
    """Buildings and trees of one block in block-local coordinates (origin at the block's min corner)."""

    polygons: list[FloatArray]
    heights: list[float]
    textures: list[list[NDArray[np.float32]]]
    trees: FloatArray  # (K, 5): x, y, crown radius, trunk height, crown top
    poles: FloatArray  # (K, 3): x, y, height


def _grid(config: WorldConfig) -> tuple[int, int, float, float]:
    rows = max(2, round(config.extent_x_m / config.block_m))
    cols = max(2, round(config.extent_y_m / config.block_m))
    return rows, cols, config.extent_x_m / rows, config.extent_y_m / cols


def _block_polygons(
    rng: np.random.Generator, config: WorldConfig, bx: float, by: float
) -> tuple[list[FloatArray], list[float]]:
    m = config.road_width_m / 2.0 + config.building_setback_m
    x0, x1, y0, y1 = m, bx - m, m, by - m
    if x1 - x0 < 4.0 or y1 - y0 < 4.0:
        raise ConfigError(
            f"world: block_m={config.block_m} leaves no room for buildings with road_width_m="
            f"{config.road_width_m} and building_setback_m={config.building_setback_m}"
        )
    rects: list[tuple[float, float, float, float]] = []
    if rng.random() < config.two_building_probability:
        if x1 - x0 > y1 - y0:
            cut = rng.uniform(x0 + 0.4 * (x1 - x0), x0 + 0.6 * (x1 - x0))
            rects += [(x0, cut - 2.0, y0, y1), (cut + 2.0, x1, y0, y1)]
        else:
            cut = rng.uniform(y0 + 0.4 * (y1 - y0), y0 + 0.6 * (y1 - y0))
            rects += [(x0, x1, y0, cut - 2.0), (x0, x1, cut + 2.0, y1)]
    else:
        rects.append((x0, x1, y0, y1))
    polys: list[FloatArray] = []
    heights: list[float] = []
    lo_h, hi_h = config.building_height_m
    for rx0, rx1, ry0, ry1 in rects:
        w, h = rx1 - rx0, ry1 - ry0
        sw, sh = rng.uniform(0.6, 1.0) * w, rng.uniform(0.6, 1.0) * h
        ox, oy = rx0 + rng.uniform(0, w - sw), ry0 + rng.uniform(0, h - sh)
        a, b, c, d = ox, ox + sw, oy, oy + sh
        if rng.random() < config.l_shape_probability and sw > 8 and sh > 8:
            nx, ny = rng.uniform(0.3, 0.6) * sw, rng.uniform(0.3, 0.6) * sh
            corner = int(rng.integers(4))
            pts = np.array([(a, c), (b, c), (b, d), (a, d)], dtype=np.float64)
            here, prev, nxt = pts[corner], pts[corner - 1], pts[(corner + 1) % 4]
            u1 = (prev - here) / np.linalg.norm(prev - here)
            u2 = (nxt - here) / np.linalg.norm(nxt - here)
            l1 = nx if abs(u1[0]) > 0.5 else ny
            l2 = nx if abs(u2[0]) > 0.5 else ny
            notch = [here + l1 * u1, here + l1 * u1 + l2 * u2, here + l2 * u2]
            poly_pts = [*pts[:corner], *notch, *pts[corner + 1 :]]
            poly = np.array(poly_pts, dtype=np.float64)
        else:
            poly = np.array([(a, c), (b, c), (b, d), (a, d)], dtype=np.float64)
        polys.append(_ccw(poly))
        heights.append(float(rng.uniform(lo_h, hi_h)))
    return polys, heights


def _block_content(rng: np.random.Generator, config: WorldConfig, bx: float, by: float) -> _BlockContent:
    polys, heights = _block_polygons(rng, config, bx, by)
    textures: list[list[NDArray[np.float32]]] = []
    for poly, height in zip(polys, heights, strict=True):
        style = rng.integers(1 << 30)
        faces = []
        for k in range(poly.shape[0]):
            length = float(np.linalg.norm(poly[(k + 1) % poly.shape[0]] - poly[k]))
            faces.append(
                facade_texture(
                    np.random.default_rng([int(style), k]),
                    length,
                    height,
                    config.texels_per_m,
                    config.floor_height_m,
                    style_seed=int(style),
                )
            )
        textures.append(faces)
    n_trees = int(rng.poisson(config.trees_per_block))
    m = config.road_width_m / 2.0 + 1.5
    trees = np.zeros((0, 3))
    if n_trees:
        cand = rng.uniform((m, m), (bx - m, by - m), size=(n_trees * 8, 2))
        ok = np.ones(cand.shape[0], dtype=bool)
        for poly in polys:
            ok &= ~_point_in_polygon(cand, poly)
            starts, vecs = poly, np.roll(poly, -1, axis=0) - poly
            d, _ = _segment_distance(cand, starts, vecs)
            ok &= d > 3.0
        cand = cand[ok][:n_trees]
        h_trunk = rng.uniform(1.8, 3.0, size=cand.shape[0])
        trees = np.column_stack(
            [
                cand,
                rng.uniform(1.6, 2.8, size=cand.shape[0]),
                h_trunk,
                h_trunk + rng.uniform(2.5, 5.0, cand.shape[0]),
            ]
        )
    return _BlockContent(polys, heights, textures, trees, _block_poles(rng, config, bx, by))


def _block_poles(rng: np.random.Generator, config: WorldConfig, bx: float, by: float) -> FloatArray:
    """(K, 3) poles (x, y, height) along the four sides of a block, just off the road's edge."""
    m = config.road_width_m / 2.0 + 0.6
    out = []
    for length, place in (
        (bx, lambda s: (s, m)),
        (bx, lambda s: (s, by - m)),
        (by, lambda s: (m, s)),
        (by, lambda s: (bx - m, s)),
    ):
        n = int(rng.poisson(config.poles_per_road_m * length / 2.0))
        for s in rng.uniform(m + 2.0, length - m - 2.0, n):
            out.append((*place(float(s)), float(rng.uniform(4.5, 7.0))))
    return np.array(out, dtype=np.float64).reshape(-1, 3)


def _choose_alias_blocks(
    rng: np.random.Generator, free: set[tuple[int, int]], pairs: int, shape: tuple[int, int]
) -> list[tuple[tuple[int, int], tuple[int, int]]]:
    """Pick ``pairs`` (source, target) origins of block groups of ``shape`` (rows, columns of blocks)."""

    def group(b: tuple[int, int]) -> set[tuple[int, int]]:
        return {(b[0] + i, b[1] + j) for i in range(shape[0]) for j in range(shape[1])}

    avail = set(free)
    starts = sorted(b for b in avail if group(b) <= avail)
    chosen: list[tuple[int, int]] = []
    for k in rng.permutation(len(starts)):
        b = starts[int(k)]
        # keep the groups apart so that the twins are truly different places
        far = all(abs(b[0] - c[0]) + abs(b[1] - c[1]) >= shape[0] + shape[1] for c in chosen)
        if group(b) <= avail and far:
            chosen.append(b)
            avail -= group(b)
        if len(chosen) == 2 * pairs:
            break
    if len(chosen) < 2 * pairs:
        logger.warning("world: room for %d look-alike pairs only (asked for %d)", len(chosen) // 2, pairs)
    return [(chosen[2 * k], chosen[2 * k + 1]) for k in range(len(chosen) // 2)]


def make_world(config: WorldConfig | None = None, seed: int = 0) -> World:
    """Generate a campus.

    Args:
        config: the world configuration (defaults: ≈ 150 m north × 300 m east).
        seed: the world's seed; the same seed gives the same world.

    Returns:
        The world.
    """
    cfg = config or WorldConfig()
    rng = np.random.default_rng([seed, 1])
    rows, cols, bx, by = _grid(cfg)
    field: tuple[int, int, int, int] | None = None
    fr, fc = min(cfg.field_blocks[0], rows - 1), min(cfg.field_blocks[1], cols - 1)
    if fr > 0 and fc > 0:
        fi, fj = int(rng.integers(0, rows - fr + 1)), int(rng.integers(0, cols - fc + 1))
        field = (fi, fj, fr, fc)
    blocks = {(i, j) for i in range(rows) for j in range(cols)}
    if field is not None:
        blocks -= {(i, j) for i in range(field[0], field[0] + fr) for j in range(field[1], field[1] + fc)}
    alias = _choose_alias_blocks(rng, blocks, cfg.alias_pairs, cfg.alias_group_blocks)
    copy_of: dict[tuple[int, int], tuple[int, int]] = {}
    for src, dst in alias:
        for di in range(cfg.alias_group_blocks[0]):
            for dj in range(cfg.alias_group_blocks[1]):
                copy_of[(dst[0] + di, dst[1] + dj)] = (src[0] + di, src[1] + dj)
    alias_blocks = set(copy_of) | set(copy_of.values())
    content: dict[tuple[int, int], _BlockContent] = {}
    for b in sorted(blocks):
        if b not in copy_of:
            content[b] = _block_content(np.random.default_rng([seed, 2, b[0], b[1]]), cfg, bx, by)
    for b, src in copy_of.items():
        content[b] = content[src]
    nodes, edges, walkway = path_network(rng, cfg, rows, cols, bx, by, field)
    world = _assemble(cfg, seed, rng, content, alias_blocks, copy_of, (bx, by), nodes, edges, walkway, field)
    logger.debug(
        "world seed %d: %d buildings, %d facades, %d objects, %d path edges",
        seed,
        len(world.buildings),
        world.facade_start.shape[0],
        world.object_xy.shape[0],
        edges.shape[0],
    )
    return world


def _assemble(
    cfg: WorldConfig,
    seed: int,
    rng: np.random.Generator,
    content: dict[tuple[int, int], _BlockContent],
    alias_blocks: set[tuple[int, int]],
    copy_of: dict[tuple[int, int], tuple[int, int]],
    block_size: tuple[float, float],
    nodes: FloatArray,
    edges: IntArray,
    walkway: BoolArray,
    field: tuple[int, int, int, int] | None,
) -> World:
    bx, by = block_size
    starts, vecs, heights, bidx, is_alias, offsets = [], [], [], [], [], []
    tex_off, tex_w, tex_h = [], [], []
    atlas_parts: list[NDArray[np.float32]] = []
    shared: dict[int, tuple[int, int, int]] = {}  # id(texture) → (offset, w, h)
    total = 0
    buildings: list[FloatArray] = []
    trees: list[FloatArray] = []
    poles: list[FloatArray] = []
    twin_of = {**copy_of, **{v: k for k, v in copy_of.items()}}
    for b in sorted(content):
        c = content[b]
        origin = np.array([b[0] * bx, b[1] * by])
        twin = twin_of.get(b)
        off = np.zeros(2) if twin is None else np.array([twin[0] * bx, twin[1] * by]) - origin
        for poly, height, faces in zip(c.polygons, c.heights, c.textures, strict=True):
            world_poly = poly + origin
            buildings.append(world_poly)
            for k in range(poly.shape[0]):
                starts.append(world_poly[k])
                vecs.append(world_poly[(k + 1) % poly.shape[0]] - world_poly[k])
                heights.append(height)
                bidx.append(len(buildings) - 1)
                is_alias.append(b in alias_blocks)
                offsets.append(off)
                tex = faces[k]
                key = id(tex)
                if key not in shared:
                    shared[key] = (total, tex.shape[1], tex.shape[0])
                    atlas_parts.append(tex.reshape(-1, 3))
                    total += tex.shape[0] * tex.shape[1]
                o, w, h = shared[key]
                tex_off.append(o)
                tex_w.append(w)
                tex_h.append(h)
        if c.trees.shape[0]:
            trees.append(c.trees + np.array([origin[0], origin[1], 0.0, 0.0, 0.0]))
        if c.poles.shape[0]:
            poles.append(c.poles + np.array([origin[0], origin[1], 0.0]))
    fv = np.array(vecs)
    length = np.linalg.norm(fv, axis=1)
    normal = np.column_stack([fv[:, 1], -fv[:, 0]]) / length[:, None]
    tree_arr = np.concatenate(trees) if trees else np.zeros((0, 5))
    pole_arr = np.concatenate(poles) if poles else np.zeros((0, 3))
    objects = _objects(tree_arr, pole_arr)
    gclass, gnoise = ground_raster(cfg, seed, nodes, edges, walkway, buildings)
    copy_block_ground(gclass, gnoise, copy_of, block_size, cfg.ground_resolution_m)
    field_rect = None
    if field is not None:
        fi, fj, fr, fc = field
        field_rect = (fi * bx, (fi + fr) * bx, fj * by, (fj + fc) * by)
    home = int(np.argmin(np.linalg.norm(nodes - np.array([0.5 * cfg.extent_x_m, 0.0]), axis=1)))
    return World(
        config=cfg,
        seed=seed,
        facade_start=np.array(starts),
        facade_vector=fv,
        facade_normal=normal,
        facade_length=length,
        facade_height=np.array(heights),
        facade_building=np.array(bidx, dtype=np.int64),
        facade_alias=np.array(is_alias, dtype=bool),
        facade_alias_offset=np.array(offsets),
        texture_offset=np.array(tex_off, dtype=np.int64),
        texture_width=np.array(tex_w, dtype=np.int64),
        texture_height=np.array(tex_h, dtype=np.int64),
        atlas=np.concatenate(atlas_parts).astype(np.float32),
        buildings=tuple(buildings),
        object_xy=objects[0],
        object_radius=objects[1],
        object_z=objects[2],
        object_kind=objects[3],
        object_colour=objects[4],
        nodes=nodes,
        edges=edges,
        edge_walkway=walkway,
        home_node=home,
        ground_class=gclass,
        ground_noise=gnoise,
        field_rect=field_rect,
    )


def _objects(
    trees: FloatArray, poles: FloatArray
) -> tuple[FloatArray, FloatArray, FloatArray, IntArray, NDArray[np.float32]]:
    """Billboards: each tree is a trunk and a crown; each pole carries a lamp on top."""
    xy: list[tuple[float, float]] = []
    rad: list[float] = []
    z: list[tuple[float, float]] = []
    kind: list[int] = []
    col: list[tuple[float, float, float]] = []
    for x, y, r, h_trunk, h_top in trees:
        xy += [(x, y), (x, y)]
        rad += [0.25, r]
        z += [(0.0, h_trunk + 0.5), (h_trunk, h_top)]
        kind += [OBJ_TRUNK, OBJ_CROWN]
        col += [(0.33, 0.24, 0.16), (0.18, 0.42, 0.16)]
    for x, y, height in poles:
        xy += [(x, y), (x, y)]
        rad += [0.12, 0.35]
        z += [(0.0, height), (height, height + 0.5)]
        kind += [OBJ_POLE, OBJ_LAMP]
        col += [(0.35, 0.36, 0.38), (0.9, 0.88, 0.7)]
    if not xy:
        return (
            np.zeros((0, 2)),
            np.zeros(0),
            np.zeros((0, 2)),
            np.zeros(0, np.int64),
            np.zeros((0, 3), np.float32),
        )
    return (
        np.array(xy),
        np.array(rad),
        np.array(z),
        np.array(kind, dtype=np.int64),
        np.array(col, dtype=np.float32),
    )
