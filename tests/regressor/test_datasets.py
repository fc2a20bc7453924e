"""Dataset readers on small files of the real layouts, the plane reduction and the session adapter."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from relocalize.errors import InputFormatError, MissingInputError
from relocalize.geometry import wrap_angle
from relocalize.regressor.datasets import (
    fit_ground_plane,
    from_session,
    matrix_to_quaternion,
    open_dataset,
    quaternion_to_matrix,
    read_cambridge,
    read_seven_scenes,
    six_dof_errors,
)
from relocalize.types import ImageStream, Odometry, PoseSeries, Session


def _rot(axis: np.ndarray, angle: float) -> np.ndarray:
    axis = axis / np.linalg.norm(axis)
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K


def _tilted_cameras(n: int, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Cameras on a tilted ground plane, looking horizontally (in the plane) with known headings.

    Returns positions (n, 3), world_R_camera (n, 3, 3) with OpenCV axes, and the true planar x, y, θ in
    the untilted frame (n, 3), plus the tilt rotation.
    """
    rng = np.random.default_rng(seed)
    planar = np.column_stack(
        [rng.uniform(-30, 30, n), rng.uniform(-10, 10, n), rng.uniform(-np.pi, np.pi, n)]
    )
    tilt = _rot(np.array([1.0, 2.0, 0.5]), 0.6)
    pos = (tilt @ np.column_stack([planar[:, :2], np.full(n, 1.7)]).T).T + np.array([100.0, -50.0, 20.0])
    R = np.empty((n, 3, 3))
    for i, th in enumerate(planar[:, 2]):
        fwd = np.array([np.cos(th), np.sin(th), 0.0])
        up = np.array([0.0, 0.0, 1.0])
        right = np.cross(fwd, up)
        # OpenCV camera: x right, y down, z forward.
        R[i] = tilt @ np.column_stack([right, -up, fwd])
    return pos, R, planar, tilt


def _check_planar(pose: np.ndarray, truth: np.ndarray) -> None:
    """Planar poses equal the truth up to one rigid planar motion (the plane's own axes), maybe mirrored
    never: distances and relative headings must agree."""
    d_est = np.linalg.norm(pose[:, None, :2] - pose[None, :, :2], axis=-1)
    d_true = np.linalg.norm(truth[:, None, :2] - truth[None, :, :2], axis=-1)
    np.testing.assert_allclose(d_est, d_true, atol=1e-6)
    rel_est = wrap_angle(pose[:, 2] - pose[0, 2])
    rel_true = wrap_angle(truth[:, 2] - truth[0, 2])
    np.testing.assert_allclose(wrap_angle(rel_est - rel_true), 0.0, atol=1e-6)

    # Heading and position rotate together (not mirrored): the bearing from camera 0 to camera 1
    # relative to camera 0's heading is the same in both frames.
    def bearing(p: np.ndarray) -> float:
        v = p[1, :2] - p[0, :2]
        return float(wrap_angle(np.arctan2(v[1], v[0]) - p[0, 2]))

    assert abs(wrap_angle(bearing(pose) - bearing(truth))) < 1e-6


def test_ground_plane_recovers_a_tilted_plane() -> None:
    pos, R, _, tilt = _tilted_cameras(40, seed=3)
    plane = fit_ground_plane(pos, up_hint=-R[:, :, 1].mean(axis=0))
    np.testing.assert_allclose(plane.axes[2], tilt[:, 2], atol=1e-9)
    np.testing.assert_allclose(plane.axes @ plane.axes.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(plane.axes) > 0


def test_quaternion_round_trip() -> None:
    rng = np.random.default_rng(0)
    q = rng.standard_normal((50, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    q[q[:, 0] < 0] *= -1
    R = quaternion_to_matrix(q)
    np.testing.assert_allclose(
        np.transpose(R, (0, 2, 1)) @ R, np.broadcast_to(np.eye(3), R.shape), atol=1e-12
    )
    np.testing.assert_allclose(matrix_to_quaternion(R), q, atol=1e-9)


def _write_png(path: Path, value: int) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    img = np.full((12, 16, 3), value, np.uint8)
    img[..., 0] = 200  # blue in BGR: the reader must return RGB
    cv2.imwrite(str(path), img)


def _write_cambridge(root: Path, pos: np.ndarray, R: np.ndarray, split: np.ndarray) -> None:
    q = matrix_to_quaternion(np.transpose(R, (0, 2, 1)))  # VisualSFM stores world→camera
    for name, mask in (("train", ~split), ("test", split)):
        lines = ["Visual Landmark Dataset V1", "ImageFile, Camera Position [X Y Z W P Q R]", ""]
        for i in np.flatnonzero(mask):
            rel = f"seq{1 + i % 2}/frame{i:05d}.png"
            _write_png(root / rel, i)
            lines.append(rel + " " + " ".join(f"{v:.12f}" for v in [*pos[i], *q[i]]))
        (root / f"dataset_{name}.txt").write_text("\n".join(lines) + "\n")


def test_cambridge_reader_reduces_to_the_plane(tmp_path: Path) -> None:
    pos, R, truth, _ = _tilted_cameras(30, seed=5)
    split = np.arange(30) % 3 == 0
    _write_cambridge(tmp_path, pos, R, split)
    train = read_cambridge(tmp_path, "train")
    test = read_cambridge(tmp_path, "test")
    assert len(train) == 20 and len(test) == 10
    both = np.empty((30, 3))
    both[~split], both[split] = train.pose, test.pose
    _check_planar(both, truth)  # one planar frame shared by both splits
    img = train.loader(0)
    assert img.shape == (12, 16, 3) and img.dtype == np.uint8 and img[0, 0, 2] == 200
    assert test.position_3d is not None and test.quaternion_3d is not None
    p_err, r_err = six_dof_errors(
        test.position_3d, test.quaternion_3d, pos[split], matrix_to_quaternion(R[split])
    )
    assert np.max(p_err) < 1e-6 and np.max(r_err) < 1e-4


def test_cambridge_reader_names_the_bad_line(tmp_path: Path) -> None:
    (tmp_path / "dataset_train.txt").write_text("h1\nh2\nh3\nseq1/a.png 1 2 3 1 0 0\n")
    with pytest.raises(InputFormatError, match="line 4"):
        read_cambridge(tmp_path, "train")
    with pytest.raises(MissingInputError):
        read_cambridge(tmp_path / "nowhere", "train")


def _write_seven_scenes(root: Path, pos: np.ndarray, R: np.ndarray) -> None:
    for i in range(pos.shape[0]):
        seq = root / f"seq-{1 + (i >= 20):02d}"
        _write_png(seq / f"frame-{i:06d}.color.png", i)
        m = np.eye(4)
        m[:3, :3], m[:3, 3] = R[i], pos[i]
        np.savetxt(seq / f"frame-{i:06d}.pose.txt", m)
    (root / "TrainSplit.txt").write_text("sequence1\n")
    (root / "TestSplit.txt").write_text("sequence2\n")


def test_seven_scenes_reader(tmp_path: Path) -> None:
    pos, R, truth, _ = _tilted_cameras(28, seed=7)
    _write_seven_scenes(tmp_path, pos, R)
    train = read_seven_scenes(tmp_path, "train")
    test = read_seven_scenes(tmp_path, "test")
    assert len(train) == 20 and len(test) == 8
    _check_planar(np.concatenate([train.pose, test.pose]), truth)
    assert test.loader(3).shape == (12, 16, 3)
    sub = open_dataset("7scenes", tmp_path, split="train", frame_stride=2)
    np.testing.assert_allclose(sub.pose, train.pose[::2])


def test_seven_scenes_bad_split_and_pose(tmp_path: Path) -> None:
    pos, R, _, _ = _tilted_cameras(22, seed=8)
    _write_seven_scenes(tmp_path, pos, R)
    (tmp_path / "seq-01" / "frame-000003.pose.txt").write_text("1 2 3\n")
    with pytest.raises(InputFormatError, match=r"frame-000003\.pose\.txt"):
        read_seven_scenes(tmp_path, "train")
    np.savetxt(tmp_path / "seq-01" / "frame-000003.pose.txt", np.eye(4))
    (tmp_path / "TestSplit.txt").write_text("seq two\n")
    with pytest.raises(InputFormatError, match="line 1"):
        read_seven_scenes(tmp_path, "test")


def _session(frames_utime: np.ndarray, gt_utime: np.ndarray) -> Session:
    gt = PoseSeries(gt_utime, np.column_stack([gt_utime / 1e6, 2 * gt_utime / 1e6, np.zeros(len(gt_utime))]))
    images = ImageStream(frames_utime, 5, lambda i: np.full((4, 8, 3), i, np.uint8))
    odo = Odometry(gt_utime, np.zeros((len(gt_utime), 3)), "absolute")
    return Session("2012-01-08", "NED", {"odometry_100hz": odo}, groundtruth=gt, images={5: images})


def test_from_session_interpolates_and_counts_skipped_frames() -> None:
    gt_t = np.array([1_000_000, 2_000_000, 3_000_000, 6_000_000, 7_000_000], np.int64)
    frames = np.array([500_000, 1_500_000, 2_500_000, 4_000_000, 6_500_000, 8_000_000], np.int64)
    data = from_session(_session(frames, gt_t), camera=5, max_gap_us=1_000_000)
    # 0.5 s and 8 s are outside the coverage, 4 s lies in a 3 s gap.
    assert data.skipped == 3
    np.testing.assert_array_equal(data.utime, [1_500_000, 2_500_000, 6_500_000])
    np.testing.assert_allclose(data.pose[:, 0], [1.5, 2.5, 6.5])
    np.testing.assert_allclose(data.pose[:, 1], [3.0, 5.0, 13.0])
    assert data.loader(2)[0, 0, 0] == 4  # the frame index in the original stream
    with pytest.raises(MissingInputError, match="camera 1"):
        from_session(_session(frames, gt_t), camera=1)


def test_covered_by_needs_place_and_view() -> None:
    from relocalize.regressor.datasets import covered_by

    reference = np.array([[0.0, 0.0, 0.0], [100.0, 0.0, np.pi - 0.1]])
    query = np.array(
        [
            [3.0, 3.0, 0.4],  # 4.2 m away, 23° off: covered
            [3.0, 4.5, 0.0],  # 5.4 m away: not
            [0.0, 0.0, 0.7],  # same place, 40° off: not
            [101.0, 0.0, -np.pi + 0.1],  # across ±π, 11° off: covered
        ]
    )
    np.testing.assert_array_equal(covered_by(reference, query), [True, False, False, True])
    assert covered_by(reference[:0], query).sum() == 0
