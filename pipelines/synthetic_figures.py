"""Figures and measured numbers of the synthetic world (docs/synthetic.md).

Writes into ``--out`` (default docs/figures): ``synthetic_map.png`` (campus, regions, routes, teleports),
``synthetic_textures.png`` (facade textures, a look-alike pair), ``synthetic_frames.png`` (one strip of
frames per session condition, and the five ring cameras at one pose), ``synthetic_errors.png`` (measurement
errors along a route, odometry drift against distance); and prints the numbers of docs/synthetic.md
(nearest-neighbour place recognition, ANEES of the simulated measurements and odometry) as markdown.

    .venv/bin/python pipelines/synthetic_figures.py [--out docs/figures] [--duration-s 600]
        [--place-duration-s 1200] [--quick | --skip-place]
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from dataclasses import dataclass, fields, replace
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.axes import Axes
from scipy.stats import chi2

from relocalize.config import from_dict, to_dict
from relocalize.geometry import between, wrap_angle
from relocalize.provenance import write_run_record
from relocalize.synth.config import (
    CameraConfig,
    KidnapConfig,
    RegressorSimConfig,
    RouteConfig,
    SynthConfig,
    white_odometry,
    white_regressor,
)
from relocalize.synth.odometry_model import simulate_odometry, window_nees
from relocalize.synth.place import nearest_neighbour_poses, session_descriptors
from relocalize.synth.regressor_sim import simulate_measurements
from relocalize.synth.render import Renderer, camera_azimuth_rad
from relocalize.synth.session import make_session, session_conditions
from relocalize.synth.world import ALIASED, FEATURELESS, ORDINARY, REGION_NAMES, World, make_world
from relocalize.types import Session, interpolate_poses

TRAIN = ("2012-01-08", "2012-03-17", "2012-05-26", "2012-08-04", "2012-10-28")
TEST = "2012-11-17"
# place recognition: ten training sessions over all seasons and lights; the first test session is the
# date outside them with the most look-alike frames (its route also crosses the field), the others are
# reported beside it
PLACE_TRAIN = (
    *TRAIN,
    "2012-01-22",
    "2012-02-02",
    "2012-04-29",
    "2012-05-11",
    "2012-11-04",
)
PLACE_TESTS = ("2012-12-01", "2012-09-28", "2012-06-15")
CONDITION_DATES = ("2012-01-08", "2012-04-29", "2012-08-04", "2012-10-28", "2012-11-17")
REGION_COLOURS = {ORDINARY: "tab:gray", FEATURELESS: "tab:orange", ALIASED: "tab:purple"}


# --------------------------------------------------------------------------------------------------
# Drawing (each on a given ax; x north is drawn up, y east to the right)


def draw_map(ax: Axes, world: World, sessions: Sequence[Session]) -> None:
    pts = world.path_points(1.0)
    labels = world.region_labels(pts)
    for k, colour in REGION_COLOURS.items():
        m = labels == k
        ax.scatter(pts[m, 1], pts[m, 0], s=14, c=colour, alpha=0.35, lw=0, label=f"path: {REGION_NAMES[k]}")
    for b, poly in enumerate(world.buildings):
        alias = bool(np.any(world.facade_alias[world.facade_building == b]))
        ax.fill(poly[:, 1], poly[:, 0], fc="tab:purple" if alias else "0.55", ec="k", lw=0.5, alpha=0.8)
    trees = world.object_kind == 1
    ax.scatter(world.object_xy[trees, 1], world.object_xy[trees, 0], s=6, c="tab:green", lw=0)
    for s in sessions:
        assert s.groundtruth is not None
        p = s.groundtruth.pose
        jumps = np.flatnonzero(np.linalg.norm(np.diff(p[:, :2], axis=0), axis=1) > 1.0) + 1
        for seg in np.split(np.arange(p.shape[0]), jumps):
            ax.plot(p[seg, 1], p[seg, 0], lw=1.0, label=s.name if seg[0] == 0 else None)
        if s.events is not None and len(s.events):
            ax.plot(
                np.c_[s.events.pose_from[:, 1], s.events.pose_to[:, 1]].T,
                np.c_[s.events.pose_from[:, 0], s.events.pose_to[:, 0]].T,
                "r:",
                lw=1.2,
            )
    ax.set_aspect("equal")
    ax.set_xlabel("east y (m)")
    ax.set_ylabel("north x (m)")
    ax.legend(loc="upper left", fontsize=6, ncol=2, framealpha=0.8)


def draw_textures(fig: plt.Figure, world: World) -> None:
    alias = np.flatnonzero(world.facade_alias)
    plain = np.flatnonzero(~world.facade_alias)
    order = np.argsort(-world.facade_length[plain])
    picks = [int(i) for i in plain[order[::7][:6]]]
    if alias.size:
        twin = world.facade_start[alias[0]] + world.facade_alias_offset[alias[0]]
        j = int(np.argmin(np.linalg.norm(world.facade_start - twin, axis=1)))
        picks += [int(alias[0]), j]
    axes = fig.subplots(len(picks) // 2, 2)
    for ax, i in zip(axes.ravel(), picks, strict=False):
        o, w, h = int(world.texture_offset[i]), int(world.texture_width[i]), int(world.texture_height[i])
        ax.imshow(world.atlas[o : o + w * h].reshape(h, w, 3), interpolation="nearest")
        start = world.facade_start[i]
        what = "look-alike" if world.facade_alias[i] else "facade"
        ax.set_title(f"{what} {i} at ({start[0]:.0f}, {start[1]:.0f}) m", fontsize=7)
        ax.axis("off")


def frame_strip(world: World, poses: np.ndarray, date: str, seed: int, cam: CameraConfig) -> np.ndarray:
    r = Renderer(world, cam, session_conditions(date, seed))
    frames = r.render(poses, 0.0, None, np.random.default_rng(0))
    return np.concatenate(list(frames), axis=1)


# --------------------------------------------------------------------------------------------------
# Numbers


def place_recognition(world: World, cfg: SynthConfig, seed: int) -> dict[str, dict[str, float]]:
    """Nearest-neighbour lookup of each of PLACE_TESTS against PLACE_TRAIN: share within 5 m, by region."""
    descriptors, poses = [], []
    for date in PLACE_TRAIN:
        d, truth = session_descriptors(make_session(world, date, cfg, seed, measurements=False))
        descriptors.append(d)
        poses.append(truth)
    train_d, train = np.concatenate(descriptors), np.concatenate(poses)
    return {
        test: _lookup_numbers(
            world,
            train_d,
            train,
            *session_descriptors(make_session(world, test, cfg, seed, measurements=False)),
        )
        for test in PLACE_TESTS
    }


def _lookup_numbers(
    world: World, train_d: np.ndarray, train: np.ndarray, test_d: np.ndarray, truth: np.ndarray
) -> dict[str, float]:
    found = nearest_neighbour_poses(train_d, train, test_d)
    within = np.linalg.norm(found[:, :2] - truth[:, :2], axis=1) < 5.0
    labels = world.region_labels(truth[:, :2])
    covered = np.zeros(truth.shape[0], dtype=bool)
    for k in range(truth.shape[0]):  # a training frame within 5 m and 30° exists
        near = np.linalg.norm(train[:, :2] - truth[k, :2], axis=1) < 5.0
        covered[k] = bool(np.any(near & (np.abs(wrap_angle(train[:, 2] - truth[k, 2])) < np.deg2rad(30))))
    out = {
        "overall": float(within.mean()),
        "frames": float(within.size),
        "covered": float(covered.mean()),
        "within_covered": float(within[covered].mean()) if np.any(covered) else float("nan"),
    }
    for k, name in enumerate(REGION_NAMES):
        m = labels == k
        out[name] = float(within[m].mean()) if np.any(m) else float("nan")
        out[f"{name}_frames"] = float(m.sum())
    return out


def measurement_numbers(world: World, session: Session, seeds: int) -> dict[str, float]:
    assert session.groundtruth is not None
    truth = interpolate_poses(session.groundtruth, session.images[5].utime)
    labels = world.region_labels(truth[:, :2])

    def nees(cfg: RegressorSimConfig, seed: int) -> np.ndarray:
        m = simulate_measurements(world, session, cfg, seed)
        e = m.pose - truth
        e[:, 2] = wrap_angle(e[:, 2])
        return np.einsum("ni,ni->n", e, np.linalg.solve(m.covariance, e[..., None])[..., 0])

    white = np.concatenate([nees(white_regressor(RegressorSimConfig()), s) for s in range(seeds)])
    real = np.stack([nees(RegressorSimConfig(), s) for s in range(seeds)])
    lo, hi = chi2.ppf([0.025, 0.975], 3 * white.size) / white.size
    out = {"white_anees": float(white.mean()), "white_lo": float(lo), "white_hi": float(hi)}
    for k, name in enumerate(REGION_NAMES):
        v = real[:, labels == k]
        out[f"real_anees_{name}"] = float(v.mean()) if v.size else float("nan")
        out[f"real_median_{name}"] = float(np.median(v)) if v.size else float("nan")
        out[f"real_p99_{name}"] = float(np.mean(v > chi2.ppf(0.99, 3))) if v.size else float("nan")
    return out


def odometry_numbers(session: Session, cfg: SynthConfig, seeds: int) -> dict[str, float]:
    assert session.groundtruth is not None
    odo0 = session.odometry["odometry_100hz"]
    truth = interpolate_poses(session.groundtruth, odo0.utime)
    step = np.linalg.norm(np.diff(truth[:, :2], axis=0), axis=1)
    dist = np.concatenate([[0.0], np.cumsum(step)])
    out: dict[str, float] = {}
    white_cfg = white_odometry(cfg.odometry)
    length = 1000
    starts = np.arange(0, truth.shape[0] - length - 1, 3 * length)
    white = np.concatenate(
        [
            window_nees(truth, o.pose, o.step_covariance, starts, length)
            for o in (
                simulate_odometry(truth, odo0.utime, white_cfg, np.random.default_rng(s))[0]
                for s in range(seeds)
            )
            if o.step_covariance is not None
        ]
    )
    lo, hi = chi2.ppf([0.025, 0.975], 3 * white.size) / white.size
    out.update(
        white_anees=float(white.mean()), white_lo=float(lo), white_hi=float(hi), white_windows=white.size
    )
    for seconds in (5, 20, 60):
        n = seconds * 100
        st = np.arange(0, truth.shape[0] - n - 1, n)
        vals = []
        for s in range(seeds):
            o, _ = simulate_odometry(truth, odo0.utime, cfg.odometry, np.random.default_rng(s))
            assert o.step_covariance is not None
            vals.append(window_nees(truth, o.pose, o.step_covariance, st, n))
        out[f"real_anees_{seconds}s"] = float(np.mean(np.concatenate(vals)))
    # drift against distance: relative position error over windows of D metres
    for d_m in (25.0, 100.0, 200.0):
        errs = []
        for s in range(seeds):
            o, _ = simulate_odometry(truth, odo0.utime, cfg.odometry, np.random.default_rng(s))
            st = np.searchsorted(dist, np.arange(0.0, dist[-1] - d_m, d_m))
            en = np.searchsorted(dist, dist[st] + d_m)
            rel_t, rel_o = between(truth[st], truth[en]), between(o.pose[st], o.pose[en])
            errs.append(np.linalg.norm(rel_t[:, :2] - rel_o[:, :2], axis=1) / d_m)
        out[f"drift_{int(d_m)}m_percent"] = 100.0 * float(np.sqrt(np.mean(np.concatenate(errs) ** 2)))
    out["route_m"] = float(dist[-1])
    return out


def _region_frames(world: World, session: Session) -> int:
    """min(featureless frames, look-alike frames) of a session's camera frames."""
    assert session.groundtruth is not None
    labels = world.region_labels(interpolate_poses(session.groundtruth, session.images[5].utime)[:, :2])
    return int(min(np.sum(labels == FEATURELESS), np.sum(labels == ALIASED)))


def draw_errors(ax_m: Axes, ax_o: Axes, world: World, session: Session, cfg: SynthConfig) -> None:
    assert session.groundtruth is not None
    utime = session.images[5].utime
    truth = interpolate_poses(session.groundtruth, utime)
    t = (utime - utime[0]) / 1e6
    labels = world.region_labels(truth[:, :2])
    real = simulate_measurements(world, session, RegressorSimConfig(), 0)
    white = simulate_measurements(world, session, white_regressor(RegressorSimConfig()), 0)
    ax_m.plot(
        t, np.linalg.norm(white.pose[:, :2] - truth[:, :2], axis=1), lw=0.6, c="0.6", label="white only"
    )
    err = np.linalg.norm(real.pose[:, :2] - truth[:, :2], axis=1)
    for k, colour in REGION_COLOURS.items():
        m = labels == k
        ax_m.scatter(t[m], err[m], s=3, c=colour, label=f"realistic, {REGION_NAMES[k]}")
    ax_m.set_yscale("log")
    ax_m.set_xlabel("time (s)")
    ax_m.set_ylabel("position error (m)")
    ax_m.legend(fontsize=6)
    odo0 = session.odometry["odometry_100hz"]
    truth_o = interpolate_poses(session.groundtruth, odo0.utime)
    dist = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(truth_o[:, :2], axis=0), axis=1))])
    for s in range(8):
        o, _ = simulate_odometry(truth_o, odo0.utime, cfg.odometry, np.random.default_rng(s))
        rel = between(truth_o[0], truth_o)
        ax_o.plot(dist, np.linalg.norm(rel[:, :2] - o.pose[:, :2], axis=1), lw=0.7)
        sigma = np.sqrt(np.cumsum(np.trace(o.step_covariance[:, :2, :2], axis1=1, axis2=2)))  # type: ignore[index]
    ax_o.plot(dist, sigma, "k--", lw=1.0, label="white-noise σ (stated)")
    ax_o.set_xlabel("distance travelled (m)")
    ax_o.set_ylabel("odometry position error (m)")
    ax_o.legend(fontsize=6)


@dataclass(frozen=True)
class SyntheticFiguresConfig:
    """The figures' settings (the flags; saved as ``OUT/config.toml``).

    Attributes:
        out: output folder of the figures.
        duration_s: length of the sessions drawn (s).
        seeds: seeds of the simulated-error consistency numbers.
        place_duration_s: length of the place-recognition test's sessions (s).
        seed: world and route seed.
        quick: short sessions, no place-recognition run.
        skip_place: no place-recognition run.
    """

    out: str = "docs/figures"
    duration_s: float = 600.0
    seeds: int = 30
    place_duration_s: float = 1200.0
    seed: int = 0
    quick: bool = False
    skip_place: bool = False


def run(args: SyntheticFiguresConfig) -> Path:
    """Every figure of docs/synthetic.md and its numbers (printed); returns the output folder."""
    out = Path(args.out)
    write_run_record(out, to_dict(args))
    duration = 120.0 if args.quick else args.duration_s
    cfg = SynthConfig(route=RouteConfig(duration_s=duration))
    world = make_world(cfg.world, args.seed)
    kid = replace(cfg, kidnap=KidnapConfig(count=2))
    sessions = [
        make_session(world, d, kid if d == TEST else cfg, args.seed, measurements=False)
        for d in (*TRAIN, TEST)
    ]

    fig, ax = plt.subplots(figsize=(11, 6.2))
    draw_map(ax, world, sessions)
    ax.set_title(
        f"synthetic campus (seed {args.seed}): buildings (look-alike group purple), path regions, "
        f"routes; red dotted: teleports",
        fontsize=9,
    )
    fig.tight_layout()
    fig.savefig(out / "synthetic_map.png", dpi=130)
    plt.close(fig)

    fig = plt.figure(figsize=(10, 6))
    draw_textures(fig, world)
    fig.tight_layout()
    fig.savefig(out / "synthetic_textures.png", dpi=130)
    plt.close(fig)

    route = sessions[-1]
    assert route.groundtruth is not None
    pick = np.linspace(200, len(route.groundtruth) - 200, 4).astype(int)
    poses = route.groundtruth.pose[pick]
    cam = CameraConfig()
    rows = [frame_strip(world, poses, d, args.seed, cam) for d in CONDITION_DATES]
    ring = np.concatenate(
        [
            Renderer(world, cam, session_conditions(CONDITION_DATES[2], args.seed)).render(
                poses[:1], camera_azimuth_rad(cam, k)
            )[0]
            for k in (1, 5, 4, 3, 2)
        ],
        axis=1,
    )
    fig, axes = plt.subplots(len(rows) + 1, 1, figsize=(12, 1.6 * (len(rows) + 1)))
    for ax, row, date in zip(axes, rows, CONDITION_DATES, strict=False):
        ax.imshow(row)
        c = session_conditions(date, args.seed)
        ax.set_title(f"{date}: {c.season}, overcast {c.overcast:.1f}", fontsize=8)
        ax.axis("off")
    axes[-1].imshow(ring)
    axes[-1].set_title(
        "one pose, the ring: Cam1 (−71°), Cam5 (forward), Cam4 (+73°), Cam3 (+145°), Cam2 (−143°)", fontsize=8
    )
    axes[-1].axis("off")
    fig.tight_layout()
    fig.savefig(out / "synthetic_frames.png", dpi=130)
    plt.close(fig)

    # the session that spends most time in both the field and the look-alike blocks
    showcase = max(sessions[:-1], key=lambda s: _region_frames(world, s))
    fig, (ax_m, ax_o) = plt.subplots(1, 2, figsize=(11, 3.8))
    draw_errors(ax_m, ax_o, world, showcase, cfg)
    fig.tight_layout()
    fig.savefig(out / "synthetic_errors.png", dpi=130)
    plt.close(fig)

    meas = measurement_numbers(world, showcase, args.seeds)
    odo = odometry_numbers(showcase, cfg, args.seeds)
    print(f"## measured numbers (session {showcase.name})\n")
    print(
        f"- regressor simulator, white only, {args.seeds} seeds: ANEES {meas['white_anees']:.3f} "
        f"(95 % bounds [{meas['white_lo']:.3f}, {meas['white_hi']:.3f}])"
    )
    for name in REGION_NAMES:
        print(
            f"- regressor simulator, realistic, {name}: ANEES {meas[f'real_anees_{name}']:.1f}, median NEES "
            f"{meas[f'real_median_{name}']:.2f}, "
            f"share of NEES > χ²₃(0.99) {100 * meas[f'real_p99_{name}']:.1f} %"
        )
    print(
        f"- odometry, white only, {args.seeds} seeds, {odo['white_windows']:.0f} windows of 10 s: ANEES "
        f"{odo['white_anees']:.3f} (95 % bounds [{odo['white_lo']:.3f}, {odo['white_hi']:.3f}])"
    )
    for s in (5, 20, 60):
        print(f"- odometry, realistic, windows of {s} s: ANEES {odo[f'real_anees_{s}s']:.1f}")
    for d in (25, 100, 200):
        print(
            f"- odometry, realistic: RMS relative position error over {d} m: "
            f"{odo[f'drift_{d}m_percent']:.2f} %"
        )
    if not args.quick and not args.skip_place:
        place = place_recognition(
            world, replace(cfg, route=RouteConfig(duration_s=args.place_duration_s)), args.seed
        )
        for test, pr in place.items():
            print(
                f"- place recognition (nearest neighbour, 16×64 grey patch-normalised), {test} against "
                f"{len(PLACE_TRAIN)} sessions of {args.place_duration_s:.0f} s: "
                f"{100 * pr['overall']:.1f} % of {pr['frames']:.0f} frames within 5 m"
            )
            print(
                f"  - {100 * pr['covered']:.1f} % of the test frames have a training frame within 5 m and "
                f"30°; of those, {100 * pr['within_covered']:.1f} % are found within 5 m"
            )
            for name in REGION_NAMES:
                print(f"  - {name}: {100 * pr[name]:.1f} % of {pr[f'{name}_frames']:.0f} frames")
    return out


def main(argv: Sequence[str] | None = None) -> int:
    d = SyntheticFiguresConfig()
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", help=f"output folder (default {d.out})")
    parser.add_argument("--duration-s", type=float, help=f"default {d.duration_s:g}")
    parser.add_argument("--seeds", type=int, help=f"default {d.seeds}")
    parser.add_argument("--place-duration-s", type=float, help="sessions of the place test")
    parser.add_argument("--seed", type=int, help=f"default {d.seed}")
    parser.add_argument(
        "--quick", action="store_true", default=None, help="short sessions, no place-recognition run"
    )
    parser.add_argument("--skip-place", action="store_true", default=None, help="no place-recognition run")
    args = parser.parse_args(argv)
    keys = {f.name for f in fields(SyntheticFiguresConfig)}
    run(
        from_dict(
            SyntheticFiguresConfig, {k: v for k, v in vars(args).items() if k in keys and v is not None}
        )
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
