"""A ray-casting camera for the synthetic campus (2-D rays with height, vectorised over frames).

Each image column is one horizontal ray from the camera centre; the nearest facade the ray meets is drawn
as a wall whose image rows follow from its distance (pinhole projection: a point at height z and depth
ζ along the optical axis lands on row ``cy − f·(z − h_cam)/ζ``), with its texture sampled along the facade
and up the wall. Below the horizon the ground raster (grass, roads, walkways; snow in winter) is sampled
where each pixel's ray meets the ground; above it the sky has a gradient and a sun glow. Trees, poles and
moving occluders are camera-facing billboards drawn far to near in front of the walls. Lighting (sun
direction, overcast, brightness), season (foliage, snow, tint) and haze come from :class:`Conditions`.

Frames are upright (H, W, 3) uint8 **RGB**. Image column c looks at body azimuth
``camera azimuth + atan((c + ½ − W/2)/f)``, so the right of the image is the body's right (+y body), and
in the NED world frame a ray at heading φ points along (cos φ, sin φ) in (north, east).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from relocalize.synth.config import CameraConfig
from relocalize.synth.ground import GROUND_BUILDING, GROUND_GRASS, GROUND_ROAD, GROUND_WALKWAY
from relocalize.synth.textures import value_noise
from relocalize.synth.world import OBJ_CROWN, OBJ_LAMP, World

FloatArray = NDArray[np.float64]
F32 = NDArray[np.float32]

CAMERA_IDS: tuple[int, ...] = (1, 2, 3, 4, 5)
_MAX_LAYERS = 3


def camera_azimuth_rad(camera: CameraConfig, cam: int) -> float:
    """Body azimuth (rad, forward toward the right) of Ladybug3 camera ``cam`` (1..5)."""
    if cam not in CAMERA_IDS:
        raise ValueError(f"camera {cam} is not one of the horizontal ring {CAMERA_IDS}")
    return float(np.deg2rad(camera.azimuth_deg[cam - 1]))


def haze_visibility(distance_m: NDArray[np.floating], camera: CameraConfig) -> F32:
    """Share of a surface's own colour left at ``distance_m`` (any shape); the rest is haze colour.

    ``exp(−(d / fog_distance_m) ** fog_exponent)``: exponent 1 is Beer–Lambert haze; a larger exponent
    keeps the near surfaces clear and hides the far ones sooner (a visibility limit near fog_distance_m).
    """
    d = np.asarray(distance_m, dtype=np.float32) / np.float32(camera.fog_distance_m)
    if camera.fog_exponent != 1.0:
        d = d ** np.float32(camera.fog_exponent)
    return np.exp(-d).astype(np.float32)


@dataclass(frozen=True)
class Conditions:
    """Appearance of one session.

    Attributes:
        sun_azimuth_rad: world heading of the sun (NED, from north toward east).
        sun_elevation_rad: sun height above the horizon.
        overcast: 0 clear … 1 fully overcast (no direct light, grey sky, no glow).
        brightness: overall exposure factor.
        tint: (3,) RGB white-balance factor.
        season: "winter", "spring", "summer" or "autumn".
        foliage: fraction of a tree crown that is leaves (0 bare … 1 full).
        foliage_colour: (3,) RGB of the leaves.
        grass_colour: (3,) RGB of the grass (white-ish under snow).
        field_grass_seed: seed of this session's brightness pattern of the open field's grass and
            walkways (mown, trodden and wet differently on every visit, so it marks no place); None: the
            world's fixed ground pattern there too.
    """

    sun_azimuth_rad: float = 2.5
    sun_elevation_rad: float = 0.6
    overcast: float = 0.0
    brightness: float = 1.0
    tint: tuple[float, float, float] = (1.0, 1.0, 1.0)
    season: str = "summer"
    foliage: float = 1.0
    foliage_colour: tuple[float, float, float] = (0.18, 0.42, 0.16)
    grass_colour: tuple[float, float, float] = (0.26, 0.48, 0.2)
    field_grass_seed: int | None = None


@dataclass(frozen=True)
class Occluders:
    """Moving occluders seen in a batch of frames (pedestrians, vehicles) as billboards.

    Attributes:
        xy: (N, K, 2) position of each occluder at each frame's time, metres.
        radius: (K,) half width, metres.
        z: (K, 2) bottom and top height, metres.
        colour: (K, 3) RGB albedo.
    """

    xy: FloatArray
    radius: FloatArray
    z: FloatArray
    colour: F32


def _field_grass(world: World, seed: int | None) -> NDArray[np.float32]:
    """The world's ground brightness raster with the open field's grass and walkways redrawn from
    ``seed`` (same statistics as the world's pattern); the world's raster itself when there is no field
    or no seed."""
    if seed is None or world.field_rect is None:
        return world.ground_noise
    res = world.config.ground_resolution_m
    x0, x1, y0, y1 = world.field_rect
    rows = slice(round(x0 / res), round(x1 / res))
    cols = slice(round(y0 / res), round(y1 / res))
    out = world.ground_noise.copy()
    region = out[rows, cols]
    rng = np.random.default_rng(seed)
    nr, nc = region.shape
    pattern = 0.88 + 0.2 * value_noise(rng, (nr, nc), (max(nr // 8, 2), max(nc // 8, 2)))
    pattern += 0.04 * rng.random((nr, nc))
    soft = np.isin(world.ground_class[rows, cols], (GROUND_GRASS, GROUND_WALKWAY))
    region[soft] = pattern[soft]
    return out


class Renderer:
    """Renders frames of one world under one set of conditions with one camera configuration.

    Construction precomputes the per-condition shading of facades, the ground palette and the
    per-pixel ray geometry; :meth:`render` is then vectorised over a batch of poses.
    """

    def __init__(self, world: World, camera: CameraConfig, conditions: Conditions) -> None:
        self.world = world
        self.camera = camera
        self.conditions = conditions
        h, w = camera.height_px, camera.width_px
        self.focal_px = (w / 2.0) / np.tan(np.deg2rad(camera.hfov_deg) / 2.0)
        self.col_angle = np.arctan((np.arange(w) + 0.5 - w / 2.0) / self.focal_px)
        self.cos_col = np.cos(self.col_angle).astype(np.float32)
        self.tan_row = ((h / 2.0 - (np.arange(h) + 0.5)) / self.focal_px).astype(np.float32)
        self.horizon_row = int(np.searchsorted(-self.tan_row, 0.0))
        cond = conditions
        sun_h = np.array([np.cos(cond.sun_azimuth_rad), np.sin(cond.sun_azimuth_rad)])
        direct = (1.0 - cond.overcast) * np.cos(cond.sun_elevation_rad)
        ambient = 0.55 + 0.2 * cond.overcast
        self.facade_shade = (ambient + 0.55 * direct * np.maximum(world.facade_normal @ sun_h, 0.0)).astype(
            np.float32
        )
        self.ground_light = float(ambient + 0.5 * (1.0 - cond.overcast) * np.sin(cond.sun_elevation_rad))
        self.haze = np.array(
            (0.72, 0.76, 0.80) if cond.overcast > 0.5 else (0.70, 0.78, 0.88), dtype=np.float32
        )
        palette = np.zeros((4, 3), dtype=np.float32)
        palette[GROUND_GRASS] = cond.grass_colour
        palette[GROUND_ROAD] = (0.30, 0.30, 0.31) if cond.season != "winter" else (0.42, 0.42, 0.44)
        # a trodden path across the grass, barely darker than it: no landmark in the open field
        palette[GROUND_WALKWAY] = np.asarray(cond.grass_colour, dtype=np.float32) * np.float32(0.96)
        palette[GROUND_BUILDING] = (0.4, 0.4, 0.4)
        self.palette = palette * self.ground_light
        # ground colour raster with a one-cell grass border (for rays that leave the campus)
        cls = np.pad(world.ground_class, 1, constant_values=GROUND_GRASS)
        noise = np.pad(_field_grass(world, cond.field_grass_seed), 1, constant_values=1.0)
        self.ground_rgb = (self.palette[cls] * noise[..., None]).reshape(-1, 3).astype(np.float32)
        self._noise_bank: F32 | None = None
        self._ground_geometry()
        self.sky = self._sky_rows()
        self.object_colour = world.object_colour.copy()
        crown = world.object_kind == OBJ_CROWN
        self.object_colour[crown] = np.asarray(cond.foliage_colour, dtype=np.float32)
        self.object_colour = self.object_colour * np.float32(ambient + 0.35 * direct)
        self.object_colour[world.object_kind == OBJ_LAMP] = (0.95, 0.93, 0.8)

    def _ground_geometry(self) -> None:
        """Ground distance and haze of each pixel below the horizon (the same for every frame)."""
        tan_low = self.tan_row[self.horizon_row :]
        depth = self.camera.mount_height_m / np.maximum(-tan_low, 1e-6)
        self.ground_dist = (depth[:, None] / self.cos_col[None, :]).astype(np.float32)
        self.ground_fog = haze_visibility(self.ground_dist, self.camera)
        self.ground_haze = (self.haze[None, None, :] * (1.0 - self.ground_fog[..., None])).astype(np.float32)

    def _sky_rows(self) -> F32:
        """(horizon_row, 3) sky colour by elevation (without the sun glow)."""
        tan_up = self.tan_row[: self.horizon_row]
        el = np.arctan(tan_up)[:, None]
        c = self.conditions
        top = np.array((0.35, 0.55, 0.9)) if c.overcast < 0.5 else np.array((0.62, 0.64, 0.67))
        mix = np.clip(el / 0.6, 0.0, 1.0)
        return (self.haze[None, :] * (1 - mix) + top[None, :] * mix).astype(np.float32)

    def render(
        self,
        poses: FloatArray,
        azimuth_rad: float = 0.0,
        occluders: Occluders | None = None,
        noise_rng: np.random.Generator | None = None,
    ) -> NDArray[np.uint8]:
        """Render one frame per pose.

        Args:
            poses: (N, 3) world_T_body (x, y, θ) of the robot, metres and radians (NED).
            azimuth_rad: camera azimuth on the body (forward toward the right).
            occluders: moving occluders at each frame's time, or None.
            noise_rng: generator of the sensor noise; None: no noise.

        Returns:
            (N, H, W, 3) uint8 upright RGB frames.
        """
        p = np.asarray(poses, dtype=np.float64).reshape(-1, 3)
        n = p.shape[0]
        cam = self.camera
        phi = p[:, 2:3] + azimuth_rad + self.col_angle[None, :]
        rx, ry = np.cos(phi), np.sin(phi)
        o = p[:, :2]
        dwall, seg, t_hit = self._cast_walls(o, rx, ry)
        img = np.empty((n, cam.height_px, cam.width_px, 3), dtype=np.float32)
        self._sky_and_ground(img, o, rx, ry, phi)
        # the airlight above the horizon is the sky behind (with its glow): what haze fades a far
        # surface into, so a hidden building leaves no silhouette; below the horizon it is the haze colour
        air = img[:, : self.horizon_row].copy()
        self._walls(img, dwall, seg, t_hit, air)
        self._objects(img, o, rx, ry, dwall, occluders, air)
        c = self.conditions
        scale = np.asarray(c.tint, dtype=np.float32) * np.float32(255.0 * c.brightness)
        img *= scale
        if noise_rng is not None and cam.sensor_noise_dn > 0:
            img += self._noise(noise_rng, img.size).reshape(img.shape)
        img += np.float32(0.5)  # so that the truncation below rounds
        np.clip(img, 0.0, 255.0, out=img)
        return img.astype(np.uint8)

    def _noise(self, rng: np.random.Generator, size: int) -> F32:
        """``size`` Gaussian sensor-noise values: a random window into a fixed bank (fast and seeded)."""
        if self._noise_bank is None or self._noise_bank.size < 2 * size:
            bank = np.random.default_rng(12345).standard_normal(max(2 * size, 1 << 20), dtype=np.float32)
            self._noise_bank = bank * np.float32(self.camera.sensor_noise_dn)
        start = int(rng.integers(0, self._noise_bank.size - size))
        return self._noise_bank[start : start + size]

    # ----------------------------------------------------------------------------------------------

    def _cast_walls(
        self, o: FloatArray, rx: FloatArray, ry: FloatArray
    ) -> tuple[F32, NDArray[np.int64], F32]:
        """Nearest facade hit per ray: distance along the ray (inf if none), facade index, fraction."""
        w = self.world
        n, ncol = rx.shape
        rng_m = self.camera.max_range_m
        # keep the facades near some pose of the batch
        rel = w.facade_start[None, :, :] - o[:, None, :]
        seg_v = w.facade_vector
        s = np.clip(
            np.einsum("nsk,sk->ns", -rel, seg_v) / np.einsum("sk,sk->s", seg_v, seg_v)[None], 0.0, 1.0
        )
        near = np.linalg.norm(rel + s[..., None] * seg_v[None], axis=-1) < rng_m
        keep = np.flatnonzero(np.any(near, axis=0))
        if keep.size == 0:
            inf = np.full((n, ncol), np.inf, dtype=np.float32)
            return inf, np.zeros((n, ncol), np.int64), np.zeros((n, ncol), np.float32)
        wv = rel[:, keep, :]  # p − o
        qx, qy = seg_v[keep, 0], seg_v[keep, 1]
        facing = -(wv @ np.zeros(2) + np.einsum("nsk,sk->ns", wv, w.facade_normal[keep])) > 0
        wxq = wv[..., 0] * qy[None] - wv[..., 1] * qx[None]  # (n, s)
        rx3, ry3 = rx[:, :, None], ry[:, :, None]
        denom = rx3 * qy[None, None] - ry3 * qx[None, None]
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = 1.0 / denom
            d = wxq[:, None, :] * inv
            t = (wv[:, None, :, 0] * ry3 - wv[:, None, :, 1] * rx3) * inv
        ok = facing[:, None, :] & (d > 0.05) & (t >= 0.0) & (t <= 1.0)
        d = np.where(ok, d, np.inf)
        k = np.argmin(d, axis=2)
        dmin = np.take_along_axis(d, k[..., None], axis=2)[..., 0]
        tmin = np.take_along_axis(t, k[..., None], axis=2)[..., 0]
        dmin = np.where(dmin < rng_m, dmin, np.inf)
        return dmin.astype(np.float32), keep[k], np.nan_to_num(tmin).astype(np.float32)

    def _sky_and_ground(
        self, img: F32, o: FloatArray, rx: FloatArray, ry: FloatArray, phi: FloatArray
    ) -> None:
        w = self.world
        hr = self.horizon_row
        c = self.conditions
        img[:, :hr] = self.sky[None, :, None, :]
        if c.overcast < 0.9:
            el = np.arctan(self.tan_row[:hr]).astype(np.float64)
            cos_ang = np.cos(el)[None, :, None] * np.cos(c.sun_elevation_rad) * np.cos(
                phi - c.sun_azimuth_rad
            )[:, None, :] + np.sin(el)[None, :, None] * np.sin(c.sun_elevation_rad)
            x2 = np.square(np.maximum(cos_ang, 0.0).astype(np.float32))
            x8 = np.square(np.square(x2))
            glow = np.float32((1.0 - c.overcast) * 0.6) * x8 * np.square(x8)  # cos²⁴
            img[:, :hr] += glow[..., None]
        res = np.float32(w.config.ground_resolution_m)
        gd = self.ground_dist[None]
        nr, nc = w.ground_class.shape
        # one extra cell all round (grass) takes every ray that leaves the campus
        i = (
            np.floor((o[:, 0, None, None] + gd * rx[:, None, :].astype(np.float32)) / res).astype(np.int64)
            + 1
        )
        j = (
            np.floor((o[:, 1, None, None] + gd * ry[:, None, :].astype(np.float32)) / res).astype(np.int64)
            + 1
        )
        np.clip(i, 0, nr + 1, out=i)
        np.clip(j, 0, nc + 1, out=j)
        col = self.ground_rgb[i * (nc + 2) + j]
        col *= self.ground_fog[None, :, :, None]
        col += self.ground_haze[None]
        img[:, hr:] = col

    def _walls(self, img: F32, dwall: F32, seg: NDArray[np.int64], t_hit: F32, air: F32) -> None:
        w = self.world
        tpm = np.float32(w.config.texels_per_m)
        hit = np.isfinite(dwall)
        dsafe = np.where(hit, dwall, 0.0).astype(np.float32)
        depth = dsafe * self.cos_col[None, :]
        z = self.camera.mount_height_m + self.tan_row[None, :, None] * depth[:, None, :]
        height = w.facade_height[seg].astype(np.float32)
        mask = hit[:, None, :] & (z >= 0.0) & (z < height[:, None, :])
        tw = w.texture_width[seg]
        th = w.texture_height[seg]
        u = np.clip((t_hit * w.facade_length[seg].astype(np.float32) * tpm).astype(np.int64), 0, tw - 1)
        v = ((height[:, None, :] - z) * tpm).astype(np.int64)
        np.clip(v, 0, (th - 1)[:, None, :], out=v)
        idx = (w.texture_offset[seg] + u)[:, None, :] + v * tw[:, None, :]
        fog = haze_visibility(dsafe, self.camera)
        shade = self.facade_shade[seg] * fog
        col = w.atlas[idx] * shade[:, None, :, None]
        lost = (1.0 - fog)[:, None, :, None]
        hr = self.horizon_row
        col[:, :hr] += air * lost
        col[:, hr:] += self.haze * lost
        np.copyto(img, col, where=mask[..., None])

    def _objects(
        self,
        img: F32,
        o: FloatArray,
        rx: FloatArray,
        ry: FloatArray,
        dwall: F32,
        occ: Occluders | None,
        air: F32,
    ) -> None:
        w = self.world
        n = o.shape[0]
        xy = np.broadcast_to(w.object_xy[None], (n, *w.object_xy.shape))
        radius, z, colour = w.object_radius, w.object_z, self.object_colour
        kind = w.object_kind
        if occ is not None and occ.radius.size:
            xy = np.concatenate([xy, occ.xy], axis=1)
            radius = np.concatenate([radius, occ.radius])
            z = np.concatenate([z, occ.z])
            shade = np.float32(0.6 + 0.4 * (1.0 - self.conditions.overcast))
            colour = np.concatenate([colour, occ.colour * shade])
            kind = np.concatenate([kind, np.full(occ.radius.shape, -1, dtype=np.int64)])
        if radius.size == 0:
            return
        rel = xy - o[:, None, :]
        near = np.flatnonzero(np.any(np.linalg.norm(rel, axis=-1) < self.camera.max_range_m, axis=0))
        if near.size == 0:
            return
        rel = rel[:, near]
        relx, rely = rel[:, None, :, 0], rel[:, None, :, 1]
        rx3, ry3 = rx[:, :, None], ry[:, :, None]
        along = relx * rx3 + rely * ry3  # (n, w, m)
        lateral = rx3 * rely - ry3 * relx
        hit = (np.abs(lateral) < radius[near][None, None]) & (along > 0.3) & (along < dwall[..., None])
        used = np.flatnonzero(np.any(hit, axis=(0, 1)))
        if used.size == 0:
            return
        sel = near[used]
        along = np.where(hit[:, :, used], along[:, :, used], np.inf)
        lateral = lateral[:, :, used]
        k = min(_MAX_LAYERS, used.size)
        order = (
            np.argsort(along, axis=2)[:, :, :k]
            if used.size <= 8
            else np.argpartition(along, k - 1, axis=2)[:, :, :k]
        )
        a_k = np.take_along_axis(along, order, axis=2)
        rank = np.argsort(-a_k, axis=2)  # far to near
        order = np.take_along_axis(order, rank, axis=2)
        a_k = np.take_along_axis(a_k, rank, axis=2)
        b_k = np.take_along_axis(lateral, order, axis=2)
        for layer in range(k):
            self._paint_layer(
                img, air, a_k[..., layer], b_k[..., layer], sel[order[..., layer]], radius, z, colour, kind
            )

    def _paint_layer(
        self,
        img: F32,
        air: F32,
        along: FloatArray,
        lateral: FloatArray,
        obj: NDArray[np.int64],
        radius: FloatArray,
        z: FloatArray,
        colour: F32,
        kind: NDArray[np.int64],
    ) -> None:
        """Paint one billboard layer; work only on the (frame, column) pairs it covers."""
        fn, fw = np.nonzero(np.isfinite(along))
        if fn.size == 0:
            return
        a = along[fn, fw].astype(np.float32)
        b = lateral[fn, fw]
        ob = obj[fn, fw]
        depth = a * self.cos_col[fw]
        zp = self.camera.mount_height_m + depth[:, None] * self.tan_row[None, :]  # (P, H)
        z0 = z[ob, 0].astype(np.float32)[:, None]
        z1 = z[ob, 1].astype(np.float32)[:, None]
        rel = np.clip(np.abs(b) / radius[ob], 0.0, 1.0).astype(np.float32)
        kd = kind[ob]
        round_ = ((kd == OBJ_CROWN) | (kd == OBJ_LAMP))[:, None]
        centre, half = 0.5 * (z0 + z1), 0.5 * (z1 - z0)
        half_round = half * np.sqrt(1.0 - rel * rel)[:, None]
        inside = np.where(round_, np.abs(zp - centre) <= half_round, (zp >= z0) & (zp <= z1))
        crown = kd == OBJ_CROWN
        leaf = np.ones(zp.shape, dtype=np.float32)
        if np.any(crown):
            # leaves: a hash of the position on the crown; bare branches show what lies behind
            c = np.flatnonzero(crown)
            hsh = (
                np.sin(np.floor(b[c] * 5.0)[:, None] * 12.9898 + np.floor(zp[c] * 5.0) * 78.233) * 43758.5453
            )
            frac = (hsh - np.floor(hsh)).astype(np.float32)
            density = 0.25 + 0.75 * self.conditions.foliage
            inside[c] &= frac < density
            leaf[c] = 0.75 + 0.5 * frac
        fog = haze_visibility(a, self.camera)
        base = colour[ob] * ((1.0 - 0.35 * rel) * fog)[:, None]
        col = base[:, None, :] * leaf[..., None]
        lost = (1.0 - fog)[:, None, None]
        hr = self.horizon_row
        col[:, :hr] += air[fn, :, fw] * lost
        col[:, hr:] += self.haze * lost
        sub = img[fn, :, fw]  # (P, H, 3)
        np.copyto(sub, col.astype(np.float32), where=inside[..., None])
        img[fn, :, fw] = sub
