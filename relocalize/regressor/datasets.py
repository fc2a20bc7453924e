"""Image + pose datasets: NCLT-layout sessions (real or synthetic), Cambridge Landmarks and 7-Scenes.

Every reader returns a :class:`PoseImageSet`: a lazy image loader (upright (H, W, 3) uint8 RGB frames)
and the planar pose (x, y, θ) of each frame in the dataset's planar world frame. Cambridge Landmarks and
7-Scenes are 6-DoF and not gravity-aligned; they are reduced to a plane fitted to the camera positions
(:func:`fit_ground_plane`) and keep their 6-DoF poses for benchmark tables.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from numpy.typing import NDArray

from relocalize.errors import DataError, InputFormatError, MissingInputError
from relocalize.evaluation.overlap import covered_by_training
from relocalize.io.nclt import NcltReadConfig, read_session
from relocalize.types import FloatArray, IntArray, Session, interpolate_poses

logger = logging.getLogger(__name__)

ImageLoader = Callable[[int], NDArray[np.uint8]]


@dataclass(frozen=True, eq=False)
class PlaneFrame:
    """A planar frame fitted to 6-DoF camera positions.

    Attributes:
        origin: (3,) centroid of the fitted positions, metres, in the dataset's 3-D frame.
        axes: (3, 3) rows e1, e2, n: the plane's x axis (first principal direction), y axis (n × e1) and
            its normal (pointing to the cameras' mean "up"); a right-handed frame.
    """

    origin: FloatArray
    axes: FloatArray

    def project(self, position: FloatArray, forward: FloatArray) -> FloatArray:
        """(N, 3) positions and (N, 3) camera forward axes → (N, 3) planar poses (x, y, θ)."""
        local = (position - self.origin) @ self.axes.T
        f = forward @ self.axes.T
        theta = np.arctan2(f[:, 1], f[:, 0])
        return np.column_stack([local[:, 0], local[:, 1], theta])


@dataclass(frozen=True, eq=False)
class PoseImageSet:
    """Frames and their ground-truth poses.

    Attributes:
        name: where the frames come from (session name, scene and split).
        loader: ``loader(i)`` returns frame i upright as (H, W, 3) uint8 RGB.
        pose: (N, 3) planar world_T_camera-body (x, y, θ), metres and radians.
        utime: (N,) int64 µs of each frame, or None (Cambridge, 7-Scenes).
        position_3d: (N, 3) 6-DoF camera centres (metres), or None for planar sources.
        quaternion_3d: (N, 4) camera-to-world rotations (w, x, y, z), or None.
        skipped: frames the reader dropped by policy (e.g. outside ground-truth coverage).
    """

    name: str
    loader: ImageLoader
    pose: FloatArray
    utime: IntArray | None = None
    position_3d: FloatArray | None = None
    quaternion_3d: FloatArray | None = None
    plane: PlaneFrame | None = None
    skipped: int = 0

    def __post_init__(self) -> None:
        pose = np.asarray(self.pose, dtype=np.float64)
        object.__setattr__(self, "pose", pose)
        if pose.ndim != 2 or pose.shape[1] != 3:
            raise DataError(f"{self.name}: pose must have shape (N, 3), got {pose.shape}")
        if not np.all(np.isfinite(pose)):
            raise DataError(f"{self.name}: poses must be finite")
        if self.utime is not None and self.utime.shape != (pose.shape[0],):
            raise DataError(f"{self.name}: {self.utime.shape[0]} utimes for {pose.shape[0]} poses")

    def __len__(self) -> int:
        return int(self.pose.shape[0])

    def subset(self, index: IntArray) -> PoseImageSet:
        """The frames ``index`` (0-based rows of this set), same loader."""
        idx = np.asarray(index, dtype=np.int64)
        base = self.loader
        return PoseImageSet(
            name=self.name,
            loader=lambda i: base(int(idx[i])),
            pose=self.pose[idx],
            utime=None if self.utime is None else self.utime[idx],
            position_3d=None if self.position_3d is None else self.position_3d[idx],
            quaternion_3d=None if self.quaternion_3d is None else self.quaternion_3d[idx],
            plane=self.plane,
            skipped=self.skipped,
        )


def concatenate(sets: Sequence[PoseImageSet], name: str | None = None) -> PoseImageSet:
    """One set holding the frames of ``sets`` in order (poses must share one world frame)."""
    if not sets:
        raise DataError("concatenate: no datasets given")
    if len(sets) == 1:
        return sets[0]
    offsets = np.cumsum([0] + [len(s) for s in sets])

    def load(i: int) -> NDArray[np.uint8]:
        k = int(np.searchsorted(offsets, i, side="right") - 1)
        return sets[k].loader(i - int(offsets[k]))

    return PoseImageSet(
        name=name or "+".join(s.name for s in sets),
        loader=load,
        pose=np.concatenate([s.pose for s in sets]),
        utime=None,
        skipped=sum(s.skipped for s in sets),
    )


# --------------------------------------------------------------------------------------- NCLT layout


def from_session(
    session: Session,
    *,
    camera: int = 5,
    frame_stride: int = 1,
    max_frames: int | None = None,
    max_gap_us: int | None = 1_000_000,
) -> PoseImageSet:
    """Frames of one camera with ground truth interpolated at each image utime.

    Frames outside the ground truth's time coverage, or inside a gap of more than ``max_gap_us`` between
    ground-truth rows, are skipped and counted (``skipped``), never extrapolated.

    Args:
        session: an NCLT-layout session (real or synthetic); ``session.images[camera]`` yields upright frames.
        camera: Ladybug3 camera index (5 faces forward).
        frame_stride: keep every k-th frame.
        max_frames: keep at most this many frames (after striding), evenly spread.
    """
    if camera not in session.images:
        raise MissingInputError(
            f"session {session.name}: no images of camera {camera}; have {sorted(session.images)}"
        )
    if session.groundtruth is None or len(session.groundtruth) == 0:
        raise MissingInputError(f"session {session.name}: ground truth is needed to train or evaluate")
    stream = session.images[camera]
    gt = session.groundtruth
    t = stream.utime
    inside = (t >= gt.utime[0]) & (t <= gt.utime[-1])
    if max_gap_us is not None and len(gt) > 1:
        hi = np.clip(np.searchsorted(gt.utime, t, side="left"), 1, len(gt) - 1)
        exact = gt.utime[np.minimum(np.searchsorted(gt.utime, t), len(gt) - 1)] == t
        gap = (gt.utime[hi] - gt.utime[hi - 1]) > max_gap_us
        inside &= exact | ~gap
    keep = np.flatnonzero(inside)
    skipped = int(t.shape[0] - keep.shape[0])
    if skipped:
        logger.info(
            "session %s camera %d: skipped %d of %d frames outside ground-truth coverage",
            session.name,
            camera,
            skipped,
            t.shape[0],
        )
    keep = keep[:: max(1, frame_stride)]
    if max_frames is not None and keep.shape[0] > max_frames:
        keep = keep[np.linspace(0, keep.shape[0] - 1, max_frames).round().astype(np.int64)]
    if keep.size == 0:
        raise DataError(f"session {session.name}: no camera-{camera} frame lies inside ground-truth coverage")
    pose = interpolate_poses(gt, t[keep])
    return PoseImageSet(
        name=f"{session.name}/Cam{camera}",
        loader=lambda i: stream.load(int(keep[i])),
        pose=pose,
        utime=t[keep],
        skipped=skipped,
    )


#: The frames of a test session whose place and view the training sessions saw (a training frame within
#: 5 m and 30°): :func:`relocalize.evaluation.covered_by_training`, under the name callers here know.
covered_by = covered_by_training


# ------------------------------------------------------------------------------------- 6-DoF datasets


def read_rgb(path: Path) -> NDArray[np.uint8]:
    """An image file as (H, W, 3) uint8 RGB; InputFormatError naming the file if unreadable."""
    image = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if image is None:
        raise InputFormatError(path, "not a readable image file")
    return np.ascontiguousarray(image[:, :, ::-1])


def quaternion_to_matrix(q: FloatArray) -> FloatArray:
    """(N, 4) unit quaternions (w, x, y, z) → (N, 3, 3) rotation matrices."""
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    w, x, y, z = q.T
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        axis=1,
    )


def matrix_to_quaternion(R: FloatArray) -> FloatArray:
    """(N, 3, 3) rotation matrices → (N, 4) unit quaternions (w, x, y, z) with w ≥ 0."""
    out = np.empty((R.shape[0], 4))
    for i, m in enumerate(R):
        # Shepperd's method: pick the largest diagonal combination for numerical stability.
        tr = np.trace(m)
        cands = [tr, m[0, 0], m[1, 1], m[2, 2]]
        k = int(np.argmax(cands))
        if k == 0:
            s = np.sqrt(1 + tr) * 2
            q = [s / 4, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s]
        elif k == 1:
            s = np.sqrt(1 + m[0, 0] - m[1, 1] - m[2, 2]) * 2
            q = [(m[2, 1] - m[1, 2]) / s, s / 4, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s]
        elif k == 2:
            s = np.sqrt(1 + m[1, 1] - m[0, 0] - m[2, 2]) * 2
            q = [(m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, s / 4, (m[1, 2] + m[2, 1]) / s]
        else:
            s = np.sqrt(1 + m[2, 2] - m[0, 0] - m[1, 1]) * 2
            q = [(m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, s / 4]
        out[i] = q
    out /= np.linalg.norm(out, axis=1, keepdims=True)
    out[out[:, 0] < 0] *= -1
    return out


def fit_ground_plane(position: FloatArray, up_hint: FloatArray | None = None) -> PlaneFrame:
    """Fit the ground plane to camera centres by PCA (SVD of the centred positions).

    The normal is the direction of least spread, signed to agree with ``up_hint`` (the cameras' mean up
    vector) when given. When the positions are nearly collinear (second and third singular values within
    a factor 2) the plane is ill-defined and ``up_hint`` is used as the normal instead.

    Args:
        position: (N, 3) camera centres, metres, N ≥ 3.
        up_hint: (3,) the cameras' mean up direction in the same frame, or None.
    """
    if position.shape[0] < 3:
        raise DataError(f"fit_ground_plane: need at least 3 camera positions, got {position.shape[0]}")
    origin = position.mean(axis=0)
    _, s, vt = np.linalg.svd(position - origin, full_matrices=False)
    normal = vt[2]
    if up_hint is not None and np.linalg.norm(up_hint) > 0:
        up = up_hint / np.linalg.norm(up_hint)
        if s[1] < 2.0 * s[2] + 1e-12:
            logger.info("camera positions nearly collinear; using the mean camera up vector as plane normal")
            normal = up
        elif normal @ up < 0:
            normal = -normal
    e1 = vt[0] - (vt[0] @ normal) * normal
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(normal, e1)
    return PlaneFrame(origin=origin, axes=np.stack([e1, e2, normal]))


def _reduce_to_plane(
    position: FloatArray, world_R_camera: FloatArray, plane: PlaneFrame | None
) -> tuple[FloatArray, PlaneFrame]:
    """Planar poses of cameras with OpenCV axes (x right, y down, z forward)."""
    forward = world_R_camera[:, :, 2]
    if plane is None:
        plane = fit_ground_plane(position, up_hint=-world_R_camera[:, :, 1].mean(axis=0))
    return plane.project(position, forward), plane


def _read_cambridge_file(path: Path) -> tuple[list[str], FloatArray, FloatArray]:
    if not path.is_file():
        raise MissingInputError(f"{path}: Cambridge Landmarks split file not found")
    names: list[str] = []
    rows: list[list[float]] = []
    with path.open(encoding="utf-8") as f:
        for lineno, line in enumerate(f, start=1):
            if lineno <= 3 or not line.strip():
                continue
            parts = line.split()
            if len(parts) != 8:
                raise InputFormatError(
                    path, f"expected 'path X Y Z W P Q R' (8 fields), got {len(parts)}", line=lineno
                )
            try:
                rows.append([float(v) for v in parts[1:]])
            except ValueError:
                raise InputFormatError(path, "pose fields must be numbers", line=lineno) from None
            names.append(parts[0])
    if not rows:
        raise InputFormatError(path, "no frames after the 3 header lines")
    arr = np.asarray(rows)
    return names, arr[:, :3], arr[:, 3:]


def read_cambridge(scene_dir: str | Path, split: str = "train") -> PoseImageSet:
    """A Cambridge Landmarks scene (``dataset_train.txt`` / ``dataset_test.txt``).

    Each row is ``path X Y Z W P Q R``: the camera centre and the quaternion (w, x, y, z) of VisualSFM's
    world→camera rotation. The ground plane is fitted to the **training** camera centres so both splits
    share one planar frame.
    """
    root = Path(scene_dir)
    if split not in ("train", "test"):
        raise DataError(f"Cambridge split must be 'train' or 'test', got {split!r}")
    _, train_pos, train_q = _read_cambridge_file(root / "dataset_train.txt")
    names, pos, q = _read_cambridge_file(root / f"dataset_{split}.txt")
    world_R_camera_train = np.transpose(quaternion_to_matrix(train_q), (0, 2, 1))
    _, plane = _reduce_to_plane(train_pos, world_R_camera_train, None)
    world_R_camera = np.transpose(quaternion_to_matrix(q), (0, 2, 1))
    pose, _ = _reduce_to_plane(pos, world_R_camera, plane)
    files = [root / n for n in names]
    return PoseImageSet(
        name=f"{root.name}/{split}",
        loader=lambda i: read_rgb(files[i]),
        pose=pose,
        position_3d=pos,
        quaternion_3d=matrix_to_quaternion(world_R_camera),
        plane=plane,
    )


def _seven_scenes_sequences(root: Path, split: str) -> list[Path]:
    path = root / ("TrainSplit.txt" if split == "train" else "TestSplit.txt")
    if not path.is_file():
        raise MissingInputError(f"{path}: 7-Scenes split file not found")
    out: list[Path] = []
    for lineno, line in enumerate(path.read_text(encoding="utf-8").splitlines(), start=1):
        text = line.strip()
        if not text:
            continue
        if not text.lower().startswith("sequence") or not text[8:].isdigit():
            raise InputFormatError(path, f"expected 'sequenceN', got {text!r}", line=lineno)
        out.append(root / f"seq-{int(text[8:]):02d}")
    return out


def _read_seven_scenes_split(root: Path, split: str) -> tuple[list[Path], FloatArray]:
    files: list[Path] = []
    mats: list[FloatArray] = []
    for seq in _seven_scenes_sequences(root, split):
        if not seq.is_dir():
            raise MissingInputError(f"{seq}: 7-Scenes sequence folder not found")
        for img in sorted(seq.glob("frame-*.color.png")):
            pose_path = img.with_name(img.name.replace(".color.png", ".pose.txt"))
            try:
                m = np.loadtxt(pose_path, dtype=np.float64)
            except (OSError, ValueError) as e:
                raise InputFormatError(pose_path, f"expected a 4×4 matrix of numbers ({e})") from None
            if m.shape != (4, 4) or not np.all(np.isfinite(m)):
                raise InputFormatError(pose_path, f"expected a finite 4×4 camera-to-world, got {m.shape}")
            files.append(img)
            mats.append(m)
    if not files:
        raise MissingInputError(f"{root}: no frame-*.color.png in the {split} sequences")
    return files, np.stack(mats)


def read_seven_scenes(scene_dir: str | Path, split: str = "train") -> PoseImageSet:
    """A 7-Scenes scene: ``seq-XX/frame-NNNNNN.color.png`` with ``.pose.txt`` 4×4 camera-to-world
    matrices, the sequences of ``TrainSplit.txt`` / ``TestSplit.txt``. The ground plane is fitted to the
    training camera centres."""
    root = Path(scene_dir)
    if split not in ("train", "test"):
        raise DataError(f"7-Scenes split must be 'train' or 'test', got {split!r}")
    _, train_m = _read_seven_scenes_split(root, "train")
    _, plane = _reduce_to_plane(train_m[:, :3, 3], train_m[:, :3, :3], None)
    files, m = _read_seven_scenes_split(root, split)
    pose, _ = _reduce_to_plane(m[:, :3, 3], m[:, :3, :3], plane)
    return PoseImageSet(
        name=f"{root.name}/{split}",
        loader=lambda i: read_rgb(files[i]),
        pose=pose,
        position_3d=m[:, :3, 3].copy(),
        quaternion_3d=matrix_to_quaternion(m[:, :3, :3]),
        plane=plane,
    )


def six_dof_errors(
    position: FloatArray, quaternion: FloatArray, true_position: FloatArray, true_quaternion: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """Per-frame 6-DoF errors for benchmark tables.

    Args:
        position, true_position: (N, 3) metres.
        quaternion, true_quaternion: (N, 4) (w, x, y, z), any sign.

    Returns:
        (N,) position error in metres and (N,) rotation error in degrees (2·acos|⟨q, q̂⟩|).
    """
    p = np.linalg.norm(position - true_position, axis=1)
    qa = quaternion / np.linalg.norm(quaternion, axis=1, keepdims=True)
    qb = true_quaternion / np.linalg.norm(true_quaternion, axis=1, keepdims=True)
    d = np.clip(np.abs(np.sum(qa * qb, axis=1)), 0.0, 1.0)
    return p, np.degrees(2.0 * np.arccos(d))


DatasetKind = str
DATASET_KINDS: tuple[str, ...] = ("nclt", "cambridge", "7scenes")


def open_dataset(
    kind: DatasetKind,
    root: str | Path,
    sessions: Sequence[str] = (),
    *,
    split: str = "train",
    camera: int = 5,
    frame_stride: int = 1,
    max_frames: int | None = None,
) -> PoseImageSet:
    """Frames with ground truth from a dataset on disk.

    Args:
        kind: ``nclt`` (NCLT layout, real or synthetic: one or more ``sessions``), ``cambridge`` or
            ``7scenes`` (``root`` is one scene; ``split`` is ``train`` or ``test``).
        frame_stride, max_frames: subsampling (applied per session).
    """
    if kind == "nclt":
        if not sessions:
            raise DataError("an NCLT-layout dataset needs at least one session date")
        config = NcltReadConfig(cameras=(camera,))
        sets = [
            from_session(
                read_session(root, d, config=config),
                camera=camera,
                frame_stride=frame_stride,
                max_frames=max_frames,
            )
            for d in sessions
        ]
        return concatenate(sets)
    if kind == "cambridge":
        data = read_cambridge(root, split)
    elif kind == "7scenes":
        data = read_seven_scenes(root, split)
    else:
        raise DataError(f"dataset kind must be one of {DATASET_KINDS}, got {kind!r}")
    idx = np.arange(0, len(data), max(1, frame_stride))
    if max_frames is not None and idx.size > max_frames:
        idx = idx[np.linspace(0, idx.size - 1, max_frames).round().astype(np.int64)]
    return data if idx.size == len(data) else data.subset(idx)
