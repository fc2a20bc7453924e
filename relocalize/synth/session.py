"""Synthetic NCLT-style sessions: a route, 100 Hz ground truth and odometry, 5 Hz camera frames.

:func:`make_session` builds one :class:`~relocalize.types.Session` in memory (frames are rendered lazily by
the image loaders); :func:`write_synthetic_root` writes several in the real NCLT layout through
:func:`relocalize.io.nclt.write_session`. Every random choice comes from ``np.random.default_rng`` streams
keyed by (seed, session date, purpose), so a session depends only on the seed, its date and the config.
"""

from __future__ import annotations

import dataclasses
import datetime as dt
import logging
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from relocalize.config import dumps_toml, to_dict
from relocalize.errors import ConfigError
from relocalize.synth.config import ConditionsConfig, SynthConfig
from relocalize.synth.kidnap import choose_target, teleport_kinds
from relocalize.synth.odometry_model import OdometryErrors, simulate_odometry
from relocalize.synth.regressor_sim import simulate_measurements
from relocalize.synth.render import Conditions, Occluders, Renderer, camera_azimuth_rad
from relocalize.synth.routes import drive, plan_goal_route, plan_route, route_waypoints, travelled_distance
from relocalize.synth.world import World, make_world
from relocalize.types import Events, ImageStream, PoseSeries, Session, interpolate_poses

logger = logging.getLogger(__name__)

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

NCLT_DATES: tuple[str, ...] = (
    "2012-01-08",
    "2012-01-15",
    "2012-01-22",
    "2012-02-02",
    "2012-02-04",
    "2012-02-05",
    "2012-02-12",
    "2012-02-18",
    "2012-02-19",
    "2012-03-17",
    "2012-03-25",
    "2012-03-31",
    "2012-04-29",
    "2012-05-11",
    "2012-05-26",
    "2012-06-15",
    "2012-08-04",
    "2012-08-20",
    "2012-09-28",
    "2012-10-28",
    "2012-11-04",
    "2012-11-16",
    "2012-11-17",
    "2012-12-01",
    "2013-01-10",
    "2013-02-23",
    "2013-04-05",
)
"""The 27 NCLT session dates, the default session names."""

_CHUNK = 16
_GT_NODE_SIGMAS = (0.03, 0.03, 0.003)


def _key(date: str) -> int:
    return int(date.replace("-", ""))


def _parse_date(date: str) -> dt.date:
    try:
        return dt.date.fromisoformat(date)
    except ValueError:
        raise ConfigError(f"synthetic session name {date!r} is not a date YYYY-MM-DD") from None


def session_dates(config: SynthConfig, sessions: int | Sequence[str] | None = None) -> tuple[str, ...]:
    """The session names to make: explicit names, else ``config.dates``, else the first NCLT dates.

    Args:
        config: the synthetic config.
        sessions: a count (the first NCLT dates, continued weekly after 2013-04-05), explicit dates, or
            None (``config.dates``, or 4 NCLT dates when empty).
    """
    if sessions is not None and not isinstance(sessions, int):
        dates = tuple(sessions)
    elif sessions is None and config.dates:
        dates = config.dates
    else:
        n = 4 if sessions is None else int(sessions)
        if n < 1:
            raise ConfigError(f"synthetic: --sessions must be at least 1, got {n}")
        extra = [
            (dt.date(2013, 4, 5) + dt.timedelta(days=7 * (k + 1))).isoformat() for k in range(max(0, n - 27))
        ]
        dates = (NCLT_DATES + tuple(extra))[:n]
    for d in dates:
        _parse_date(d)
    if len(set(dates)) != len(dates):
        raise ConfigError(f"synthetic: session dates repeat: {list(dates)}")
    return dates


def split_dates(config: SynthConfig, dates: Sequence[str]) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """(training dates, test dates): ``config.test_dates`` if set, else the last date is the test."""
    test = tuple(d for d in dates if d in config.test_dates) if config.test_dates else tuple(dates[-1:])
    return tuple(d for d in dates if d not in test), test


def session_conditions(date: str, seed: int, config: ConditionsConfig | None = None) -> Conditions:
    """Lighting and season of a session: season from the month, lighting drawn from (seed, date)."""
    month = _parse_date(date).month
    rng = np.random.default_rng([seed, _key(date), 20])
    if month in (12, 1, 2, 3):
        season = "winter"
        snow = month in (1, 2) or rng.random() < 0.5
        foliage, leaves = 0.0, (0.30, 0.24, 0.18)
        grass = (0.86, 0.88, 0.92) if snow else (0.45, 0.42, 0.30)
        elevation = rng.uniform(0.2, 0.45)
    elif month in (4, 5):
        season, foliage, leaves, grass = "spring", 0.6, (0.36, 0.60, 0.22), (0.30, 0.56, 0.22)
        elevation = rng.uniform(0.5, 0.9)
    elif month in (6, 7, 8):
        season, foliage, leaves, grass = "summer", 1.0, (0.18, 0.42, 0.16), (0.26, 0.48, 0.20)
        elevation = rng.uniform(0.7, 1.1)
    else:
        season, foliage, leaves, grass = "autumn", 0.7, (0.70, 0.40, 0.12), (0.42, 0.45, 0.22)
        elevation = rng.uniform(0.35, 0.7)
    overcast = float(
        rng.uniform(0.6, 1.0)
        if rng.random() < (config or ConditionsConfig()).overcast_probability
        else rng.uniform(0.0, 0.3)
    )
    tint = tuple(float(v) for v in 1.0 + rng.uniform(-0.06, 0.06, 3))
    return Conditions(
        sun_azimuth_rad=float(rng.uniform(-np.pi, np.pi)),
        sun_elevation_rad=float(elevation),
        overcast=overcast,
        brightness=float(rng.uniform(0.8, 1.15)),
        tint=(tint[0], tint[1], tint[2]),
        season=season,
        foliage=foliage,
        foliage_colour=leaves,
        grass_colour=grass,
        field_grass_seed=int(np.random.default_rng([seed, _key(date), 21]).integers(0, 2**31)),
    )


class OccluderModel:
    """Pedestrians and vehicles going back and forth along path edges (a session's moving occluders)."""

    def __init__(self, world: World, config: ConditionsConfig, rng: np.random.Generator) -> None:
        road = np.flatnonzero(~world.edge_walkway)
        n_p, n_v = config.pedestrians, config.vehicles if road.size else 0
        edges = np.concatenate(
            [rng.integers(0, world.edges.shape[0], n_p), road[rng.integers(0, max(road.size, 1), n_v)]]
        ).astype(np.int64)
        self.a = world.nodes[world.edges[edges, 0]]
        v = world.nodes[world.edges[edges, 1]] - self.a
        self.length = np.linalg.norm(v, axis=1)
        self.direction = v / self.length[:, None]
        half = world.config.road_width_m / 2.0
        self.offset = np.concatenate(
            [rng.uniform(-half + 0.4, half - 0.4, n_p), rng.choice([-1.7, 1.7], n_v)]
        )
        self.speed = np.concatenate([rng.uniform(0.8, 1.5, n_p), rng.uniform(3.0, 7.0, n_v)])
        self.phase = rng.uniform(0.0, 2.0 * self.length)
        self.radius = np.concatenate([np.full(n_p, 0.3), np.full(n_v, 1.1)])
        self.z = np.column_stack(
            [np.zeros(n_p + n_v), np.concatenate([rng.uniform(1.55, 1.9, n_p), rng.uniform(1.4, 1.9, n_v)])]
        )
        cars = np.array(
            [(0.7, 0.1, 0.1), (0.1, 0.2, 0.6), (0.85, 0.85, 0.85), (0.1, 0.1, 0.1), (0.6, 0.6, 0.62)]
        )
        self.colour = np.concatenate(
            [rng.uniform(0.05, 0.9, (n_p, 3)), cars[rng.integers(0, cars.shape[0], n_v)]]
        ).astype(np.float32)

    def at(self, t_s: FloatArray) -> Occluders:
        """Occluders at the times ``t_s`` (N,) seconds since the session start."""
        t = np.asarray(t_s, dtype=np.float64)[:, None]
        s = np.mod(self.phase[None] + self.speed[None] * t, 2.0 * self.length[None])
        s = np.minimum(s, 2.0 * self.length[None] - s)
        normal = np.column_stack([-self.direction[:, 1], self.direction[:, 0]])
        xy = self.a[None] + s[..., None] * self.direction[None] + (self.offset[:, None] * normal)[None]
        return Occluders(xy, self.radius, self.z, self.colour)


class FrameSource:
    """``loader(i)`` of an :class:`~relocalize.types.ImageStream`: renders frames in chunks, on demand.

    The sensor noise of chunk c comes from ``default_rng([seed, date, camera, c])``, so a frame is the
    same whatever order frames are asked in.
    """

    def __init__(
        self,
        renderer: Renderer,
        poses: FloatArray,
        t_s: FloatArray,
        azimuth_rad: float,
        occluders: OccluderModel | None,
        noise_key: tuple[int, int, int],
    ) -> None:
        self.renderer = renderer
        self.poses = np.array(poses, dtype=np.float64)
        self.t_s = np.array(t_s, dtype=np.float64)
        self.azimuth_rad = azimuth_rad
        self.occluders = occluders
        self.noise_key = noise_key
        self._chunk = -1
        self._frames: NDArray[np.uint8] | None = None

    def render_chunk(self, chunk: int) -> NDArray[np.uint8]:
        """Frames [chunk·16, chunk·16 + 16) as (n, H, W, 3) uint8."""
        lo, hi = chunk * _CHUNK, min((chunk + 1) * _CHUNK, self.poses.shape[0])
        occ = self.occluders.at(self.t_s[lo:hi]) if self.occluders is not None else None
        rng = np.random.default_rng([*self.noise_key, chunk])
        return self.renderer.render(self.poses[lo:hi], self.azimuth_rad, occ, rng)

    def __call__(self, i: int) -> NDArray[np.uint8]:
        if not 0 <= i < self.poses.shape[0]:
            raise IndexError(f"frame {i} out of range 0..{self.poses.shape[0] - 1}")
        chunk = i // _CHUNK
        if chunk != self._chunk or self._frames is None:
            self._frames = self.render_chunk(chunk)
            self._chunk = chunk
        return self._frames[i - chunk * _CHUNK].copy()


def _start_utime(date: str, rng: np.random.Generator) -> int:
    day = _parse_date(date)
    start = dt.datetime(day.year, day.month, day.day, 14, 0, tzinfo=dt.UTC)
    return int(start.timestamp()) * 1_000_000 + int(rng.integers(0, 3 * 3600)) * 1_000_000


def _drive_pieces(
    world: World, config: SynthConfig, date: str, seed: int
) -> tuple[FloatArray, list[int], list[str]]:
    """True poses at the nominal 100 Hz steps, the first row after each teleport, the teleport kinds."""
    rc, kc = config.route, config.kidnap
    rng = np.random.default_rng([seed, _key(date), 10])
    kinds = teleport_kinds(rng, kc.count, kc.featureless_fraction)
    pieces = len(kinds) + 1
    piece_s = rc.duration_s / pieces
    offset = float(rng.uniform(*rc.lateral_offset_m))
    still = round(kc.stationary_s * rc.gt_rate_hz)
    out: list[FloatArray] = []
    jumps: list[int] = []
    real_kinds: list[str] = []
    start_xy = world.nodes[world.home_node]
    node = world.home_node
    first: int | None = None
    heading: float | None = None
    length = piece_s * rc.speed_m_s[1] * 1.2 + 50.0
    for k in range(pieces):
        planner = plan_goal_route if rc.planner == "goals" else plan_route
        route = planner(world, rng, node, length, first_node=first)
        pts = world.nodes[route]
        if first is not None:
            pts = np.vstack([start_xy, pts[1:]])
        wps = route_waypoints(pts, offset)[1:]
        if heading is None:
            d = wps[0] - start_xy
            heading = float(np.arctan2(d[1], d[0]))
        start = np.array([start_xy[0], start_xy[1], heading])
        last = k == pieces - 1
        poses = drive(wps, start, piece_s, rc, rng, stop_at_end_s=0.0 if last else kc.stationary_s + 3.5)
        if k > 0:
            poses = np.vstack([np.repeat(poses[:1], still, axis=0), poses])
        if out:
            jumps.append(sum(p.shape[0] for p in out))
        out.append(poses)
        if not last:
            target = choose_target(world, rng, kinds[k], poses[-1, :2], kc.min_distance_m)
            real_kinds.append(target.kind)
            start_xy, heading, first = target.pose[:2], float(target.pose[2]), target.next_node
            _, edge, _ = world.nearest_path_point(start_xy[None])
            a, b = (int(v) for v in world.edges[int(edge[0])])
            node = a if target.next_node == b else b
    return np.concatenate(out), jumps, real_kinds


def _held_interpolation(gt_utime: IntArray, gt_pose: FloatArray, jumps: list[int], q: IntArray) -> FloatArray:
    """Poses at query times between ground-truth rows; across a teleport the earlier row is held."""
    series = PoseSeries(gt_utime, gt_pose)
    out = interpolate_poses(series, q)
    hi = np.searchsorted(gt_utime, q, side="right")
    for j in jumps:
        held = hi == j
        out[held] = gt_pose[j - 1]
    return out


def validate_config(config: SynthConfig) -> None:
    """Refuse values that cannot make a session (one clear error naming the key)."""
    checks = [
        ("route.duration_s", config.route.duration_s > 0),
        ("route.gt_rate_hz", config.route.gt_rate_hz > 0),
        ("route.speed_m_s", 0 < config.route.speed_m_s[0] <= config.route.speed_m_s[1]),
        ("camera.rate_hz", 0 < config.camera.rate_hz < config.route.gt_rate_hz),
        ("camera.height_px", config.camera.height_px > 1),
        ("camera.width_px", config.camera.width_px > 1),
        ("camera.hfov_deg", 0 < config.camera.hfov_deg < 180),
        ("camera.drop_probability", 0 <= config.camera.drop_probability < 1),
        ("kidnap.count", config.kidnap.count >= 0),
        ("world.extent_x_m", config.world.extent_x_m >= 2 * config.world.block_m),
        ("world.extent_y_m", config.world.extent_y_m >= 2 * config.world.block_m),
    ]
    for key, ok in checks:
        if not ok:
            raise ConfigError(f"synthetic config: {key} is out of range")
    for cam in config.camera.cameras:
        if cam not in (1, 2, 3, 4, 5):
            raise ConfigError(f"synthetic config: camera.cameras holds {cam}; the ring has cameras 1..5")


def make_session(
    world: World,
    date: str,
    config: SynthConfig | None = None,
    seed: int = 0,
    *,
    measurements: bool | None = None,
) -> Session:
    """One synthetic session in memory.

    Args:
        world: the campus (see :func:`~relocalize.synth.world.make_world`).
        date: the session name ``YYYY-MM-DD`` (sets the season and the utime epoch).
        config: the synthetic config.
        seed: the seed (the same one the world was made with, by convention).
        measurements: simulate measurements (default ``config.measurements``).

    Returns:
        A Session (world frame NED) with ground truth and its 8 m nodes, an ``odometry_100hz`` absolute
        stream with per-step covariances, lazily rendered camera streams, events (teleports) and notes.
    """
    cfg = config or SynthConfig()
    validate_config(cfg)
    _parse_date(date)
    rc, cc = cfg.route, cfg.camera
    truth, jumps, kinds = _drive_pieces(world, cfg, date, seed)
    rng = np.random.default_rng([seed, _key(date), 11])
    t0 = _start_utime(date, rng)
    n = truth.shape[0]
    period = round(1e6 / rc.gt_rate_hz)
    gt_utime = (
        t0 + np.arange(n, dtype=np.int64) * period + rng.integers(-rc.gt_jitter_us, rc.gt_jitter_us + 1, n)
    )
    gt = PoseSeries(gt_utime, truth, name=f"groundtruth {date}")
    odo_utime = (
        gt_utime[:-1] + rc.odometry_offset_us + rng.integers(-rc.gt_jitter_us, rc.gt_jitter_us + 1, n - 1)
    )
    odo_truth = _held_interpolation(gt_utime, truth, jumps, odo_utime)
    carried = np.zeros(n - 1, dtype=bool)
    for j in jumps:
        carried[j] = True
    odometry, errors = simulate_odometry(
        odo_truth, odo_utime, cfg.odometry, np.random.default_rng([seed, _key(date), 12]), carried
    )
    frame_utime = _frame_times(gt_utime, jumps, cfg, np.random.default_rng([seed, _key(date), 13]))
    frame_pose = _held_interpolation(gt_utime, truth, jumps, frame_utime)
    conditions = session_conditions(date, seed, cfg.conditions)
    renderer = Renderer(world, cc, conditions)
    occ = OccluderModel(world, cfg.conditions, np.random.default_rng([seed, _key(date), 14]))
    t_s = (frame_utime - t0) / 1e6
    images = {
        cam: ImageStream(
            frame_utime,
            cam,
            FrameSource(renderer, frame_pose, t_s, camera_azimuth_rad(cc, cam), occ, (seed, _key(date), cam)),
            source=f"synthetic {date} Cam{cam}",
        )
        for cam in cc.cameras
    }
    dist = travelled_distance(truth, jumps)
    nodes = np.unique(np.searchsorted(dist, np.arange(0.0, dist[-1], rc.gt_node_spacing_m)))
    node_cov = np.broadcast_to(np.diag(np.square(_GT_NODE_SIGMAS)), (nodes.size, 3, 3)).copy()
    events = Events(
        gt_utime[jumps] if jumps else np.zeros(0, np.int64),
        tuple(kinds),
        truth[[j - 1 for j in jumps]] if jumps else np.zeros((0, 3)),
        truth[jumps] if jumps else np.zeros((0, 3)),
    )
    session = Session(
        name=date,
        world_frame="NED",
        odometry={"odometry_100hz": odometry},
        groundtruth=gt,
        groundtruth_node_utimes=gt_utime[nodes],
        groundtruth_node_covariance=node_cov,
        events=events,
        images=images,
        notes=_notes(world, seed, conditions, errors, dist[-1], len(frame_utime), jumps, kinds),
    )
    if cfg.measurements if measurements is None else measurements:
        session = dataclasses.replace(
            session, measurements=simulate_measurements(world, session, cfg.regressor, seed)
        )
    return session


def _frame_times(
    gt_utime: IntArray, jumps: list[int], cfg: SynthConfig, rng: np.random.Generator
) -> IntArray:
    cc = cfg.camera
    period = 1e6 / cc.rate_hz
    lo, hi = int(gt_utime[0]) + 100_000, int(gt_utime[-1]) - 10_000
    nominal = lo + np.round(np.arange(int((hi - lo) / period) + 1) * period).astype(np.int64)
    jitter = rng.integers(-cc.jitter_us, cc.jitter_us + 1, nominal.size)
    keep = rng.random(nominal.size) >= cc.drop_probability
    t = nominal + jitter
    for j in jumps:
        keep &= ~((t >= gt_utime[j - 1]) & (t <= gt_utime[j]))
    t = t[keep & (t > gt_utime[0]) & (t < gt_utime[-1])]
    return np.asarray(t, dtype=np.int64)


def _notes(
    world: World,
    seed: int,
    c: Conditions,
    e: OdometryErrors,
    distance_m: float,
    frames: int,
    jumps: list[int],
    kinds: list[str],
) -> tuple[str, ...]:
    return (
        f"synthetic world seed {seed}: {len(world.buildings)} buildings, "
        f"{world.facade_start.shape[0]} facades",
        f"conditions: {c.season}, overcast {c.overcast:.2f}, "
        f"sun elevation {np.rad2deg(c.sun_elevation_rad):.0f}°, "
        f"brightness {c.brightness:.2f}",
        f"route: {distance_m:.0f} m, {frames} camera frames, "
        f"{len(jumps)} teleports ({', '.join(kinds) or 'none'})",
        f"odometry systematic errors: scale {e.scale_bias:+.4f}, turn scale {e.turn_scale_bias:+.4f}, "
        f"gyro bias {e.gyro_bias_rad_s:+.2e} rad/s, {e.slip_count} slips",
    )


def write_synthetic_root(
    root: str | Path,
    config: SynthConfig | None = None,
    sessions: int | Sequence[str] | None = None,
    seed: int = 0,
    *,
    progress: bool = False,
    mcap: bool = False,
) -> list[str]:
    """Write synthetic sessions in the NCLT layout under ``root`` (plus measurements, and MCAP copies).

    Also writes ``ROOT/synthetic.toml``: the resolved config and the seed, so the root can be remade.

    Args:
        root: output folder.
        config: the synthetic config.
        sessions: how many sessions or which dates (see :func:`session_dates`).
        seed: the world and session seed.
        progress: tqdm progress bars while rendering.
        mcap: also write ``ROOT/<date>.mcap`` for each session.

    Returns:
        The dates written.
    """
    from relocalize.io.atomic import write_text_atomic
    from relocalize.io.nclt import write_session

    cfg = config or SynthConfig()
    validate_config(cfg)
    dates = session_dates(cfg, sessions)
    base = Path(root)
    world = make_world(cfg.world, seed)
    train, test = split_dates(cfg, dates)
    record = {"seed": seed, "train_dates": list(train), "test_dates": list(test), **to_dict(cfg)}
    write_text_atomic(base / "synthetic.toml", dumps_toml(record))
    for date in dates:
        session = make_session(world, date, cfg, seed)
        logger.info("synthetic session %s: %s", date, "; ".join(session.notes[1:3]))
        write_session(base, session, progress=progress)
        if mcap:
            from relocalize.io.mcap_write import write_mcap

            write_mcap(base / f"{date}.mcap", session, progress=progress)
    return list(dates)
