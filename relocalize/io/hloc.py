"""hloc / COLMAP-style camera pose files, projected to planar base_link measurements.

A pose file holds one localized image per line, ``name qw qx qy qz tx ty tz`` (whitespace-separated,
as hloc's ``localize_sfm`` writes its results): the **world-to-camera** transform of the image, with
``q`` a Hamilton unit quaternion (scalar first) of ``cam_R_model`` and ``t`` = ``cam_t_model``, in the
frame of the SfM model the image was localized in. The camera centre in the model is c = −Rᵀt.

Turning one into the project's measurements takes four things the file does not say, all given by the
user: each image's utime (a name → utime file, or NCLT image names ``<utime>.tiff``); the similarity
``world_S_model`` (scale, rotation, translation) from the model into the log's world frame, or an up
axis; the camera's mounting ``base_T_camera`` on the robot; and the measurement covariance. Each base_link
pose is then projected to the plane of the log's world frame: (x, y) of its position and θ = the azimuth
of its x axis (docs/conventions.md).

The pure maths (:func:`rotation_from_quaternion`, :func:`rotation_from_rpy`, :func:`planar_base_poses`)
takes arrays and returns arrays; the readers name the file and line of every problem.
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike, NDArray

from relocalize.errors import ConfigError, InputFormatError
from relocalize.io.textio import parse_number, read_text, split_lines
from relocalize.types import Measurements

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

POSE_FIELDS: tuple[str, ...] = ("name", "qw", "qx", "qy", "qz", "tx", "ty", "tz")
#: Largest |‖q‖ − 1| accepted for a quaternion of the file (it is normalized after the check).
QUATERNION_NORM_TOLERANCE = 1e-6
#: Largest deviation of RᵀR from the identity accepted for a rotation given as a matrix.
ROTATION_TOLERANCE = 1e-6
#: base_link's x axis must leave the vertical by at least this much (its horizontal length, sin of the
#: angle) for its azimuth to be a heading.
MIN_HORIZONTAL_X_AXIS = 1e-3
#: Image names that carry their utime: NCLT's ``<utime>.tiff`` (any folders before it).
_UTIME_NAME = re.compile(r"(\d{1,18})\.(?:tiff?|png|jpe?g)", re.IGNORECASE)
_INTEGER = re.compile(r"[+-]?\d{1,18}")
_AXES = {"x": 0, "y": 1, "z": 2}


# ---------------------------------------------------------------------------------------------------------
# Transforms


@dataclass(frozen=True)
class Rigid3:
    """A rigid transform a_T_b: a point p_b in frame b is ``rotation @ p_b + translation`` in frame a.

    Attributes:
        rotation: (3, 3) a_R_b, a proper rotation.
        translation: (3,) the origin of b in a (m).
    """

    rotation: FloatArray = field(default_factory=lambda: np.eye(3))
    translation: FloatArray = field(default_factory=lambda: np.zeros(3))

    def inverse(self) -> Rigid3:
        """b_T_a."""
        rt = self.rotation.T
        return Rigid3(rt, -rt @ self.translation)


@dataclass(frozen=True)
class Similarity3:
    """A similarity a_S_b: a point p_b is ``scale * rotation @ p_b + translation`` in frame a.

    Attributes:
        scale: metres of frame a per unit of frame b (> 0).
        rotation: (3, 3) a_R_b, a proper rotation.
        translation: (3,) the origin of b in a (m of frame a).
    """

    scale: float = 1.0
    rotation: FloatArray = field(default_factory=lambda: np.eye(3))
    translation: FloatArray = field(default_factory=lambda: np.zeros(3))


def rotation_from_quaternion(q_wxyz: ArrayLike) -> FloatArray:
    """(..., 3, 3) rotation matrices of Hamilton quaternions (..., 4) stored (w, x, y, z), normalized."""
    q = np.asarray(q_wxyz, dtype=np.float64)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    rows = [
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ]
    return np.stack([np.stack(r, axis=-1) for r in rows], axis=-2)


def rotation_from_rpy(roll_rad: float, pitch_rad: float, yaw_rad: float) -> FloatArray:
    """(3, 3) R = Rz(yaw)·Ry(pitch)·Rx(roll), the convention of NCLT and ROS (radians)."""
    cr, sr = np.cos(roll_rad), np.sin(roll_rad)
    cp, sp = np.cos(pitch_rad), np.sin(pitch_rad)
    cy, sy = np.cos(yaw_rad), np.sin(yaw_rad)
    rz = np.array([[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]])
    ry = np.array([[cp, 0.0, sp], [0.0, 1.0, 0.0], [-sp, 0.0, cp]])
    rx = np.array([[1.0, 0.0, 0.0], [0.0, cr, -sr], [0.0, sr, cr]])
    return np.asarray(rz @ ry @ rx, dtype=np.float64)


def similarity_from_up_axis(up_axis: str, world_frame: str) -> Similarity3:
    """The rotation that takes the model's up axis onto the log's up direction, scale 1, no translation.

    Args:
        up_axis: the model's up direction, ``+x``, ``-x``, ``+y``, ``-y``, ``+z`` or ``-z``.
        world_frame: the log's world frame, ``"ENU"`` (up = +z) or ``"NED"`` (up = −z).

    Only the vertical is fixed: the rotation is the smallest one that does it (a quarter turn about the
    axis perpendicular to both, or a half turn about x when they are opposite), so the model's heading
    and origin are kept; a full alignment needs a :class:`Similarity3`.

    Raises:
        ConfigError: an unknown axis or frame.
    """
    if len(up_axis) != 2 or up_axis[0] not in "+-" or up_axis[1] not in _AXES:
        raise ConfigError(f"up axis: expected one of +x, -x, +y, -y, +z, -z, found {up_axis!r}")
    if world_frame not in ("ENU", "NED"):
        raise ConfigError(f"world frame: expected ENU or NED, found {world_frame!r}")
    a = np.zeros(3)
    a[_AXES[up_axis[1]]] = 1.0 if up_axis[0] == "+" else -1.0
    b = np.array([0.0, 0.0, 1.0 if world_frame == "ENU" else -1.0])
    c = float(a @ b)
    if c == 1.0:
        rotation = np.eye(3)
    elif c == -1.0:
        rotation = np.diag([1.0, -1.0, -1.0])  # a half turn about x
    else:
        # Rodrigues for a quarter turn about k = a × b (unit, since a ⟂ b): R = I + K + K²·(1 − 0).
        k = np.cross(a, b)
        kx = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
        rotation = np.eye(3) + kx + kx @ kx
    return Similarity3(1.0, rotation, np.zeros(3))


def check_rotation(rotation: ArrayLike, where: str) -> FloatArray:
    """``rotation`` as a (3, 3) proper rotation, else a :class:`ConfigError` naming ``where``."""
    r = np.asarray(rotation, dtype=np.float64)
    if r.shape != (3, 3) or not np.all(np.isfinite(r)):
        raise ConfigError(f"{where}: expected a finite 3×3 rotation, found shape {r.shape}")
    deviation = float(np.max(np.abs(r.T @ r - np.eye(3))))
    if deviation > ROTATION_TOLERANCE or np.linalg.det(r) < 0:
        raise ConfigError(
            f"{where}: not a proper rotation (max |RᵀR − I| = {deviation:.3g}, det {np.linalg.det(r):.3g})"
        )
    return r


def planar_base_poses(
    cam_R_model: ArrayLike,
    cam_t_model: ArrayLike,
    world_S_model: Similarity3,
    base_T_camera: Rigid3,
) -> tuple[FloatArray, FloatArray]:
    """Planar base_link poses in the log's world frame from world-to-camera poses in the model.

    Args:
        cam_R_model: (N, 3, 3) rotations model → camera (as in the file).
        cam_t_model: (N, 3) translations of the file (model units).
        world_S_model: the model's frame in the log's world frame.
        base_T_camera: the camera's pose on base_link (metres of the log).

    Returns:
        (N, 3) world_T_base as (x, y, θ): the position's x, y (m) and θ = atan2 of base_link's x axis
        projected onto the plane (rad, wrapped to (−π, π]); and (N,) the horizontal length of that axis
        (1 for a level robot; see :data:`MIN_HORIZONTAL_X_AXIS`).
    """
    r = np.asarray(cam_R_model, dtype=np.float64)
    t = np.asarray(cam_t_model, dtype=np.float64)
    model_R_cam = np.swapaxes(r, -1, -2)
    centre_model = -np.einsum("nij,nj->ni", model_R_cam, t)
    s = world_S_model
    world_R_cam = np.einsum("ij,njk->nik", s.rotation, model_R_cam)
    centre_world = s.scale * centre_model @ s.rotation.T + s.translation
    camera_T_base = base_T_camera.inverse()
    world_R_base = world_R_cam @ camera_T_base.rotation
    base_world = centre_world + world_R_cam @ camera_T_base.translation
    x_axis = world_R_base[:, :, 0]
    theta = np.arctan2(x_axis[:, 1], x_axis[:, 0])
    pose = np.column_stack([base_world[:, 0], base_world[:, 1], theta])
    return pose, np.asarray(np.hypot(x_axis[:, 0], x_axis[:, 1]))


# ---------------------------------------------------------------------------------------------------------
# Files


@dataclass(frozen=True)
class CameraPoses:
    """The lines of a pose file, in file order.

    Attributes:
        path: the file.
        names: (N,) image names as written.
        lines: (N,) 1-based line numbers of the poses.
        cam_R_model: (N, 3, 3) world(model)-to-camera rotations.
        cam_t_model: (N, 3) world(model)-to-camera translations (model units).
    """

    path: Path
    names: tuple[str, ...]
    lines: IntArray
    cam_R_model: FloatArray  # noqa: N815 (frames in the name, docs/conventions.md)
    cam_t_model: FloatArray

    def __len__(self) -> int:
        return len(self.names)


def looks_like_pose_file(path: str | Path) -> bool:
    """Whether the first data line of ``path`` has the shape ``name qw qx qy qz tx ty tz`` (no commas)."""
    for line in split_lines(read_text(path, "pose file")):
        text = line.strip()
        if text and not text.startswith("#"):
            return "," not in text and len(text.split()) == len(POSE_FIELDS)
    return False


def read_pose_file(path: str | Path) -> CameraPoses:
    """Read ``name qw qx qy qz tx ty tz`` lines; blank lines and lines starting with ``#`` are skipped.

    Raises:
        MissingInputError: the file is absent.
        InputFormatError: naming the line: a wrong field count, a field that is not a finite number, a
            quaternion whose norm is not 1, the same image twice; or a file without any pose.
    """
    p = Path(path)
    names: list[str] = []
    lines: list[int] = []
    values: list[list[float]] = []
    seen: dict[str, int] = {}
    for number, line in enumerate(split_lines(read_text(p, "pose file")), start=1):
        text = line.strip()
        if not text or text.startswith("#"):
            continue
        fields = text.split()
        if len(fields) != len(POSE_FIELDS):
            raise InputFormatError(
                p,
                f"expected {len(POSE_FIELDS)} whitespace-separated fields ({' '.join(POSE_FIELDS)}), "
                f"found {len(fields)}",
                line=number,
            )
        row = [parse_number(p, f, number, c) for f, c in zip(fields[1:], POSE_FIELDS[1:], strict=True)]
        bad = [c for v, c in zip(row, POSE_FIELDS[1:], strict=True) if not np.isfinite(v)]
        if bad:
            raise InputFormatError(p, f"column {bad[0]}: expected a finite number", line=number)
        norm = float(np.linalg.norm(row[:4]))
        if abs(norm - 1.0) > QUATERNION_NORM_TOLERANCE:
            raise InputFormatError(
                p, f"the quaternion qw qx qy qz has norm {norm:.9g}; expected a unit quaternion", line=number
            )
        if fields[0] in seen:
            raise InputFormatError(
                p, f"image {fields[0]!r} again (first on line {seen[fields[0]]})", line=number
            )
        seen[fields[0]] = number
        names.append(fields[0])
        lines.append(number)
        values.append(row)
    if not names:
        raise InputFormatError(p, "no pose in the file; expected lines 'name qw qx qy qz tx ty tz'", line=1)
    table = np.asarray(values, dtype=np.float64)
    return CameraPoses(
        p,
        tuple(names),
        np.asarray(lines, dtype=np.int64),
        rotation_from_quaternion(table[:, :4]),
        table[:, 4:],
    )


def read_image_times(path: str | Path) -> dict[str, int]:
    """A name → utime file: lines ``name,utime`` or ``name utime`` (µs); an optional header
    ``name,utime``; blank lines and lines starting with ``#`` skipped.

    Raises:
        MissingInputError: the file is absent.
        InputFormatError: naming the line: not two fields, a utime that is not an integer, a name twice.
    """
    p = Path(path)
    out: dict[str, int] = {}
    first_line: dict[str, int] = {}
    for number, line in enumerate(split_lines(read_text(p, "image times file")), start=1):
        text = line.strip()
        if not text or text.startswith("#"):
            continue
        fields = [f.strip() for f in text.split(",")] if "," in text else text.split()
        if number == 1 and fields == ["name", "utime"]:
            continue
        if len(fields) != 2:
            raise InputFormatError(p, f"expected 2 fields (name,utime), found {len(fields)}", line=number)
        name, utime = fields
        if _INTEGER.fullmatch(utime) is None:
            raise InputFormatError(
                p, f"column utime: expected an integer count of microseconds, found {utime!r}", line=number
            )
        if name in out:
            raise InputFormatError(p, f"image {name!r} again (first on line {first_line[name]})", line=number)
        out[name] = int(utime)
        first_line[name] = number
    return out


def utime_from_image_name(name: str) -> int | None:
    """The utime an NCLT-style image name carries (``…/<utime>.tiff``, also .tif/.png/.jpg), or None."""
    m = _UTIME_NAME.fullmatch(name.replace("\\", "/").rsplit("/", 1)[-1])
    return int(m.group(1)) if m else None


def image_utimes(poses: CameraPoses, image_times: Mapping[str, int] | None = None) -> IntArray:
    """(N,) utime of each pose: from ``image_times`` (exact names), or else from the names themselves.

    Raises:
        InputFormatError: naming the pose file's line of an image without a utime.
    """
    out = np.empty(len(poses), dtype=np.int64)
    for i, (name, line) in enumerate(zip(poses.names, poses.lines, strict=True)):
        if image_times is not None:
            if name not in image_times:
                raise InputFormatError(
                    poses.path, f"image {name!r} is not in the image times file", line=int(line)
                )
            out[i] = image_times[name]
            continue
        utime = utime_from_image_name(name)
        if utime is None:
            raise InputFormatError(
                poses.path,
                f"image {name!r} carries no utime (expected <utime>.tiff); give a file of image times",
                line=int(line),
            )
        out[i] = utime
    return out


def read_matrix4(path: str | Path) -> FloatArray:
    """A 4×4 matrix written as 4 lines of 4 numbers (whitespace- or comma-separated); ``#`` lines skipped.

    Raises:
        InputFormatError: naming the line: not 4 numbers, not 4 rows, or a last row other than 0 0 0 1.
    """
    p = Path(path)
    rows: list[list[float]] = []
    last_line = 1
    for number, line in enumerate(split_lines(read_text(p, "4×4 matrix file")), start=1):
        text = line.strip()
        if not text or text.startswith("#"):
            continue
        fields = text.replace(",", " ").split()
        if len(fields) != 4 or len(rows) == 4:
            found = f"{len(fields)} numbers" if len(rows) < 4 else "a fifth row"
            raise InputFormatError(
                p, f"expected 4 rows of 4 numbers (a 4×4 matrix), found {found}", line=number
            )
        rows.append([parse_number(p, f, number, f"column {j + 1}") for j, f in enumerate(fields)])
        last_line = number
    if len(rows) != 4:
        raise InputFormatError(p, f"expected 4 rows of 4 numbers (a 4×4 matrix), found {len(rows)} rows")
    m = np.asarray(rows, dtype=np.float64)
    if not np.all(np.isfinite(m)):
        raise InputFormatError(p, "expected finite numbers in the 4×4 matrix")
    if not np.array_equal(m[3], [0.0, 0.0, 0.0, 1.0]):
        raise InputFormatError(p, f"expected the last row 0 0 0 1, found {m[3].tolist()}", line=last_line)
    return m


def rigid_from_matrix(m: ArrayLike, where: str) -> Rigid3:
    """A 4×4 [R t; 0 1] as a :class:`Rigid3` (R checked a proper rotation)."""
    a = np.asarray(m, dtype=np.float64)
    return Rigid3(check_rotation(a[:3, :3], where), a[:3, 3].copy())


def similarity_from_matrix(m: ArrayLike, where: str) -> Similarity3:
    """A 4×4 [sR t; 0 1] as a :class:`Similarity3`: s = det(sR)^(1/3) > 0, R checked a proper rotation."""
    a = np.asarray(m, dtype=np.float64)
    det = float(np.linalg.det(a[:3, :3]))
    if not det > 0:
        raise ConfigError(f"{where}: the 3×3 block has determinant {det:.3g}; expected s³ with a scale s > 0")
    scale = det ** (1.0 / 3.0)
    return Similarity3(scale, check_rotation(a[:3, :3] / scale, where), a[:3, 3].copy())


# ---------------------------------------------------------------------------------------------------------
# The import


def measurements_from_pose_file(
    path: str | Path,
    *,
    position_sigma_m: float,
    heading_sigma_rad: float,
    image_times: Mapping[str, int] | None = None,
    world_S_model: Similarity3 | None = None,
    base_T_camera: Rigid3 | None = None,
) -> Measurements:
    """The poses of a pose file as planar full-pose measurements of base_link, sorted by utime.

    Args:
        path: the pose file (``name qw qx qy qz tx ty tz``, world-to-camera).
        position_sigma_m: σ of x and of y (m); the covariance is diag(σ², σ², σθ²) in world axes.
        heading_sigma_rad: σθ (rad).
        image_times: name → utime (µs); None reads the utime from NCLT image names.
        world_S_model: the model's frame in the log's world frame (None: the identity, the model is in
            the log's frame).
        base_T_camera: the camera's pose on base_link (None: the identity, the camera is base_link).

    Raises:
        ConfigError: a sigma that is not a positive finite number.
        InputFormatError: from the readers; an image without a utime; two images with the same utime;
            a base_link whose x axis is (nearly) vertical, where no heading exists — each naming the line.
    """
    for name, sigma in (("position_sigma_m", position_sigma_m), ("heading_sigma_rad", heading_sigma_rad)):
        if not (np.isfinite(sigma) and sigma > 0):
            raise ConfigError(f"{name} must be a positive number, got {sigma!r}")
    poses = read_pose_file(path)
    utime = image_utimes(poses, image_times)
    planar, horizontal = planar_base_poses(
        poses.cam_R_model, poses.cam_t_model, world_S_model or Similarity3(), base_T_camera or Rigid3()
    )
    vertical = np.flatnonzero(horizontal < MIN_HORIZONTAL_X_AXIS)
    if vertical.size:
        i = int(vertical[0])
        raise InputFormatError(
            poses.path,
            f"image {poses.names[i]!r}: base_link's x axis is vertical in the world frame (horizontal "
            f"length {horizontal[i]:.3g}), so it has no heading; check the camera-to-base extrinsic and "
            "the model's up axis",
            line=int(poses.lines[i]),
        )
    order = np.argsort(utime, kind="stable")
    same = np.flatnonzero(np.diff(utime[order]) == 0)
    if same.size:
        a, b = int(order[same[0]]), int(order[same[0] + 1])
        raise InputFormatError(
            poses.path,
            f"images {poses.names[a]!r} (line {int(poses.lines[a])}) and {poses.names[b]!r} have the same "
            f"utime {int(utime[a])}; give the poses of one camera per file",
            line=int(poses.lines[b]),
        )
    n = len(poses)
    cov = np.zeros((n, 3, 3))
    cov[:, 0, 0] = cov[:, 1, 1] = position_sigma_m**2
    cov[:, 2, 2] = heading_sigma_rad**2
    return Measurements(utime[order], planar[order], cov, name=poses.path.name)
