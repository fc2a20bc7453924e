"""The ray-cast camera: frames, determinism, and the NED / camera-ring azimuth convention."""

from __future__ import annotations

import numpy as np

from relocalize.synth.config import CameraConfig
from relocalize.synth.render import Conditions, Renderer, camera_azimuth_rad
from relocalize.synth.world import World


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
