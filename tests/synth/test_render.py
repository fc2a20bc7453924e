"""The ray-cast camera: frames, determinism, and the NED / camera-ring azimuth convention."""

from __future__ import annotations

import dataclasses

import numpy as np

from relocalize.synth.config import CameraConfig
from relocalize.synth.render import Conditions, Renderer, camera_azimuth_rad, haze_visibility
from relocalize.synth.world import FEATURELESS, World


def _facing_pose(world: World, normal: tuple[float, float], distance_m: float) -> tuple[np.ndarray, int]:
    """A point ``distance_m`` in front of the middle of the longest facade with that outward normal."""
    ok = np.flatnonzero(np.all(np.isclose(world.facade_normal, normal, atol=1e-6), axis=1))
    i = int(ok[np.argmax(world.facade_length[ok])])
    mid = world.facade_start[i] + 0.5 * world.facade_vector[i]
    return mid + distance_m * np.asarray(normal), i


def test_frames_are_upright_rgb_and_deterministic(small_world: World) -> None:
    cam = CameraConfig(height_px=32, width_px=128)
    r = Renderer(small_world, cam, Conditions())
    poses = np.column_stack([small_world.path_points(5.0)[:10], np.linspace(-3, 3, 10)])
    a = r.render(poses, noise_rng=np.random.default_rng(1))
    b = r.render(poses, noise_rng=np.random.default_rng(1))
    assert a.shape == (10, 32, 128, 3) and a.dtype == np.uint8
    assert np.array_equal(a, b)
    # sky on top is brighter and bluer than the ground below
    assert a[:, 0, :, 2].mean() > a[:, -1, :, 2].mean()
    snow = Renderer(small_world, cam, Conditions(season="winter", grass_colour=(0.9, 0.9, 0.92), foliage=0.0))
    assert not np.array_equal(snow.render(poses), r.render(poses))


def test_image_right_is_body_right_in_ned(small_world: World) -> None:
    """Heading north (θ = 0) with a wall 6 m to the east (+y, the body's right): the right-looking
    camera (Cam4, +73°) meets it at 6 / sin 73° and sees it in its centre; the image's right half of the
    forward camera looks east."""
    cam = CameraConfig()
    r = Renderer(small_world, cam, Conditions())
    xy, _ = _facing_pose(small_world, (0.0, -1.0), 6.0)  # facade faces west; we stand west of it
    pose = np.array([[xy[0], xy[1], 0.0]])
    az4 = camera_azimuth_rad(cam, 4)
    phi = pose[:, 2:3] + az4 + r.col_angle[None, :]
    d, _, _ = r._cast_walls(pose[:, :2], np.cos(phi), np.sin(phi))
    centre = cam.width_px // 2
    assert abs(float(d[0, centre]) - 6.0 / np.cos(np.deg2rad(90 - 73) + r.col_angle[centre])) < 0.05
    assert r.col_angle[-1] > 0 and np.sin(r.col_angle[-1]) > 0  # right columns turn toward +y (east)
    assert np.isclose(camera_azimuth_rad(cam, 5), 0.0) and camera_azimuth_rad(cam, 1) < 0
    # mirrored convention (right = −y) would look west from the same spot and miss this wall
    phi_wrong = pose[:, 2:3] - az4 - r.col_angle[None, :]
    d_wrong, _, _ = r._cast_walls(pose[:, :2], np.cos(phi_wrong), np.sin(phi_wrong))
    assert not np.isclose(float(d_wrong[0, centre]), float(d[0, centre]), atol=0.5)


def test_haze_keeps_the_street_and_hides_the_far_buildings() -> None:
    cam = CameraConfig()
    vis = haze_visibility(np.array([6.0, 20.0, 35.0, 50.0, 80.0]), cam)
    assert vis[0] > 0.99 and vis[1] > 0.85 and vis[3] < 0.03 and np.all(np.diff(vis) < 0)
    assert np.isclose(vis[2], np.exp(-1.0), rtol=1e-5)  # 1/e at fog_distance_m
    beer = haze_visibility(np.array([90.0]), CameraConfig(fog_distance_m=90.0, fog_exponent=1.0))
    assert np.isclose(beer[0], np.exp(-1.0), rtol=1e-5)


def test_a_building_lost_in_the_haze_leaves_no_silhouette(small_world: World) -> None:
    """Every facade is ≥ 22 m from a featureless point; with a 5 m haze a frame there is the frame of a
    world without buildings (the haze fades a wall into the sky behind it, not into a flat colour)."""
    pts = small_world.path_points(4.0)
    pts = pts[small_world.region_labels(pts) == FEATURELESS][:6]
    poses = np.column_stack([pts, np.linspace(-np.pi, np.pi, pts.shape[0], endpoint=False)])
    bare = dataclasses.replace(small_world, facade_height=np.zeros_like(small_world.facade_height))
    short = CameraConfig(height_px=32, width_px=128, fog_distance_m=5.0)
    hazed = Renderer(small_world, short, Conditions()).render(poses).astype(int)
    assert np.abs(hazed - Renderer(bare, short, Conditions()).render(poses).astype(int)).max() <= 1
    clear = CameraConfig(height_px=32, width_px=128)  # the default haze: those buildings still show
    seen = Renderer(small_world, clear, Conditions()).render(poses).astype(int)
    assert np.abs(seen - Renderer(bare, clear, Conditions()).render(poses).astype(int)).max() > 20


def test_field_grass_changes_between_sessions_and_nothing_else(small_world: World) -> None:
    cam = CameraConfig(height_px=16, width_px=64)
    a, b, fixed = (
        Renderer(small_world, cam, Conditions(field_grass_seed=s)).ground_rgb for s in (1, 2, None)
    )
    assert small_world.field_rect is not None
    x0, x1, y0, y1 = small_world.field_rect
    res = small_world.config.ground_resolution_m
    nr, nc = small_world.ground_class.shape
    i, j = np.divmod(np.arange((nr + 2) * (nc + 2)), nc + 2)
    xc, yc = (i - 0.5) * res, (j - 0.5) * res  # cell centres (one padding cell all round)
    inside = (xc > x0) & (xc < x1) & (yc > y0) & (yc < y1)
    changed = np.any(a != b, axis=1)
    assert changed[inside].mean() > 0.5 and not changed[~inside].any()
    assert np.array_equal(a[~inside], fixed[~inside])
