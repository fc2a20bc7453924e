"""Foxglove well-known schemas and message builders, for viewing a session in Foxglove.

Only the display side lives here: the exact schema names Foxglove recognises (``foxglove.PoseInFrame``,
``foxglove.PosesInFrame``, ``foxglove.FrameTransform``, ``foxglove.CompressedImage``,
``foxglove.SceneUpdate``, ``foxglove.Log``), functions that turn planar poses and covariances into
message dictionaries, and the two encodings of those dictionaries (:func:`encode`): ``protobuf`` (the
classes and file descriptors of the ``foxglove-schemas-protobuf`` package; compact, the writer's default)
and ``json`` (the JSON Schema text below). Every pose handed to these builders is already in the display
frame (ENU, z up); :func:`ned_to_enu` is the one conversion, applied by the MCAP writer at its edge
(docs/formats.md, "MCAP"):

    (E, N, U) = (y, x, −z),  yaw_enu = π/2 − yaw_ned,  Σ_enu = J Σ_ned Jᵀ with J = [[0,1,0],[1,0,0],[0,0,−1]].
"""

from __future__ import annotations

import base64
import functools
import importlib
import json
import math
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from relocalize.geometry import wrap_angle

FloatArray = NDArray[np.float64]

#: J of the planar NED → ENU map on (x, y, θ): x' = y, y' = x, θ' = π/2 − θ.
NED_TO_ENU_JACOBIAN: FloatArray = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])

#: Quaternion (x, y, z, w) of the fixed map_enu → world_ned rotation (spec §1.6).
ENU_T_NED_QUATERNION: tuple[float, float, float, float] = (float(np.sqrt(0.5)), float(np.sqrt(0.5)), 0.0, 0.0)

#: Positions drawn by poses, paths and lines are rounded to a multiple of this (2⁻¹⁰ m ≈ 1 mm): invisible
#: in a viewer, and a double with a short mantissa compresses to about half. Transforms are not rounded
#: (they compose), nor is anything in the project's own streams (they are exact).
DISPLAY_RESOLUTION_M = 2.0**-10

#: How many σ the drawn covariance ellipses and heading wedges span.
ELLIPSE_SIGMAS = 2.0
ELLIPSE_POINTS = 32

_TIME = {
    "type": "object",
    "title": "time",
    "properties": {
        "sec": {"type": "integer", "minimum": 0},
        "nsec": {"type": "integer", "minimum": 0, "maximum": 999999999},
    },
    "required": ["sec", "nsec"],
}
_DURATION = {
    "type": "object",
    "title": "duration",
    "properties": {
        "sec": {"type": "integer"},
        "nsec": {"type": "integer", "minimum": 0, "maximum": 999999999},
    },
    "required": ["sec", "nsec"],
}
_XYZ = {
    "type": "object",
    "properties": {"x": {"type": "number"}, "y": {"type": "number"}, "z": {"type": "number"}},
    "required": ["x", "y", "z"],
}
_QUATERNION = {
    "type": "object",
    "title": "foxglove.Quaternion",
    "properties": {k: {"type": "number"} for k in ("x", "y", "z", "w")},
    "required": ["x", "y", "z", "w"],
}
_POSE = {
    "type": "object",
    "title": "foxglove.Pose",
    "properties": {"position": {**_XYZ, "title": "foxglove.Vector3"}, "orientation": _QUATERNION},
    "required": ["position", "orientation"],
}
_COLOR = {
    "type": "object",
    "title": "foxglove.Color",
    "properties": {k: {"type": "number", "minimum": 0, "maximum": 1} for k in ("r", "g", "b", "a")},
    "required": ["r", "g", "b", "a"],
}
_LINE = {
    "type": "object",
    "title": "foxglove.LinePrimitive",
    "properties": {
        "type": {"type": "integer", "description": "0 LINE_STRIP, 1 LINE_LOOP, 2 LINE_LIST"},
        "pose": _POSE,
        "thickness": {"type": "number"},
        "scale_invariant": {"type": "boolean"},
        "points": {"type": "array", "items": {**_XYZ, "title": "foxglove.Point3"}},
        "color": _COLOR,
        "colors": {"type": "array", "items": _COLOR},
        "indices": {"type": "array", "items": {"type": "integer", "minimum": 0}},
    },
    "required": ["type", "pose", "thickness", "scale_invariant", "points", "color", "colors", "indices"],
}
_TEXT = {
    "type": "object",
    "title": "foxglove.TextPrimitive",
    "properties": {
        "pose": _POSE,
        "billboard": {"type": "boolean"},
        "font_size": {"type": "number"},
        "scale_invariant": {"type": "boolean"},
        "color": _COLOR,
        "text": {"type": "string"},
    },
    "required": ["pose", "billboard", "font_size", "scale_invariant", "color", "text"],
}
_ENTITY = {
    "type": "object",
    "title": "foxglove.SceneEntity",
    "properties": {
        "timestamp": _TIME,
        "frame_id": {"type": "string"},
        "id": {"type": "string"},
        "lifetime": _DURATION,
        "frame_locked": {"type": "boolean"},
        "metadata": {
            "type": "array",
            "items": {
                "type": "object",
                "properties": {"key": {"type": "string"}, "value": {"type": "string"}},
                "required": ["key", "value"],
            },
        },
        "arrows": {"type": "array"},
        "cubes": {"type": "array"},
        "spheres": {"type": "array"},
        "cylinders": {"type": "array"},
        "lines": {"type": "array", "items": _LINE},
        "triangles": {"type": "array"},
        "texts": {"type": "array", "items": _TEXT},
        "models": {"type": "array"},
    },
    "required": ["timestamp", "frame_id", "id", "lifetime", "frame_locked", "metadata", "lines", "texts"],
}

#: JSON Schemas by exact Foxglove schema name (schema encoding ``jsonschema``, message encoding ``json``).
SCHEMAS: dict[str, dict[str, Any]] = {
    "foxglove.PoseInFrame": {
        "type": "object",
        "properties": {"timestamp": _TIME, "frame_id": {"type": "string"}, "pose": _POSE},
        "required": ["timestamp", "frame_id", "pose"],
    },
    "foxglove.PosesInFrame": {
        "type": "object",
        "properties": {
            "timestamp": _TIME,
            "frame_id": {"type": "string"},
            "poses": {"type": "array", "items": _POSE},
        },
        "required": ["timestamp", "frame_id", "poses"],
    },
    "foxglove.FrameTransform": {
        "type": "object",
        "properties": {
            "timestamp": _TIME,
            "parent_frame_id": {"type": "string"},
            "child_frame_id": {"type": "string"},
            "translation": {**_XYZ, "title": "foxglove.Vector3"},
            "rotation": _QUATERNION,
        },
        "required": ["timestamp", "parent_frame_id", "child_frame_id", "translation", "rotation"],
    },
    "foxglove.CompressedImage": {
        "type": "object",
        "properties": {
            "timestamp": _TIME,
            "frame_id": {"type": "string"},
            "data": {"type": "string", "contentEncoding": "base64"},
            "format": {"type": "string", "description": "png or jpeg"},
        },
        "required": ["timestamp", "frame_id", "data", "format"],
    },
    "foxglove.SceneUpdate": {
        "type": "object",
        "properties": {
            "deletions": {
                "type": "array",
                "items": {
                    "type": "object",
                    "properties": {"timestamp": _TIME, "type": {"type": "integer"}, "id": {"type": "string"}},
                    "required": ["timestamp", "type", "id"],
                },
            },
            "entities": {"type": "array", "items": _ENTITY},
        },
        "required": ["deletions", "entities"],
    },
    "foxglove.Log": {
        "type": "object",
        "properties": {
            "timestamp": _TIME,
            "level": {"type": "integer", "minimum": 0, "maximum": 5},
            "message": {"type": "string"},
            "name": {"type": "string"},
            "file": {"type": "string"},
            "line": {"type": "integer", "minimum": 0},
        },
        "required": ["timestamp", "level", "message", "name", "file", "line"],
    },
}
for _name, _schema in SCHEMAS.items():
    _schema["title"] = _name
    _schema["$schema"] = "https://json-schema.org/draft/2020-12/schema"


Encoding = Literal["protobuf", "json"]

#: MCAP (schema encoding, message encoding) of each Foxglove encoding the writer offers.
ENCODINGS: dict[str, tuple[str, str]] = {"protobuf": ("protobuf", "protobuf"), "json": ("jsonschema", "json")}

_WELL_KNOWN_TIMES = frozenset({"google.protobuf.Timestamp", "google.protobuf.Duration"})


def schema_bytes(name: str, encoding: Encoding = "json") -> bytes:
    """The schema data of a Foxglove schema for ``Writer.register_schema``: the UTF-8 JSON Schema text
    (``json``) or the serialized ``FileDescriptorSet`` of its .proto file and every file it imports
    (``protobuf``, dependencies first)."""
    if encoding == "json":
        return json.dumps(SCHEMAS[name], sort_keys=True).encode()
    from google.protobuf.descriptor_pb2 import FileDescriptorSet

    files = FileDescriptorSet()
    seen: set[str] = set()

    def add(fd: Any) -> None:
        if fd.name in seen:
            return
        seen.add(fd.name)
        for dep in fd.dependencies:
            add(dep)
        fd.CopyToProto(files.file.add())

    add(protobuf_class(name).DESCRIPTOR.file)
    return bytes(files.SerializeToString())


@functools.cache
def protobuf_class(name: str) -> Any:
    """The ``foxglove_schemas_protobuf`` message class of a schema name (``foxglove.PoseInFrame`` →
    ``foxglove_schemas_protobuf.PoseInFrame_pb2.PoseInFrame``)."""
    short = name.removeprefix("foxglove.")
    if short == name or name not in SCHEMAS:
        raise KeyError(f"not a Foxglove schema this writer uses: {name!r}")
    return getattr(importlib.import_module(f"foxglove_schemas_protobuf.{short}_pb2"), short)


def _fill(msg: Any, fields: dict[str, Any]) -> Any:
    """Set a protobuf message from a message dictionary as the builders below make it ({sec, nsec}
    times become Timestamp / Duration; lists of dictionaries become repeated messages)."""
    for key, value in fields.items():
        if isinstance(value, dict):
            sub = getattr(msg, key)
            if sub.DESCRIPTOR.full_name in _WELL_KNOWN_TIMES:
                sub.seconds, sub.nanos = value["sec"], value["nsec"]
            else:
                _fill(sub, value)
        elif isinstance(value, list):
            repeated = getattr(msg, key)
            if value and isinstance(value[0], dict):
                for item in value:
                    _fill(repeated.add(), item)
            else:
                repeated.extend(value)
        else:
            setattr(msg, key, value)
    return msg


def _json_bytes(value: Any) -> str:
    if isinstance(value, bytes):
        return base64.b64encode(value).decode("ascii")
    raise TypeError(f"{type(value).__name__} is not JSON serializable")


def encode(name: str, message: dict[str, Any], encoding: Encoding) -> bytes:
    """The payload of a message dictionary of schema ``name``: protobuf wire bytes, or compact JSON
    (bytes fields as base64; a NaN or infinite number is a ValueError, as JSON has none)."""
    if encoding == "json":
        return json.dumps(message, separators=(",", ":"), allow_nan=False, default=_json_bytes).encode()
    return bytes(_fill(protobuf_class(name)(), message).SerializeToString())


def compressed_image_data(payload: bytes, message_encoding: str) -> bytes:
    """The image bytes (PNG or JPEG) of a foxglove.CompressedImage payload in either encoding.

    Raises:
        ValueError: the payload does not decode as such a message.
    """
    if message_encoding == "protobuf":
        from google.protobuf.message import DecodeError

        msg = protobuf_class("foxglove.CompressedImage")()
        try:
            msg.ParseFromString(payload)
        except DecodeError as e:
            raise ValueError(f"not a protobuf foxglove.CompressedImage ({e})") from None
        return bytes(msg.data)
    if message_encoding != "json":
        raise ValueError(f"message encoding {message_encoding!r} is neither json nor protobuf")
    try:
        return base64.b64decode(json.loads(payload)["data"], validate=True)
    except (ValueError, KeyError, TypeError) as e:
        raise ValueError(f"not a JSON foxglove.CompressedImage ({e!r})") from None


def timestamp(utime: int) -> dict[str, int]:
    """Foxglove time {sec, nsec} of an int µs time (≥ 0)."""
    return {"sec": int(utime // 1_000_000), "nsec": int(utime % 1_000_000) * 1000}


def ned_to_enu(
    pose: FloatArray, covariance: FloatArray | None = None
) -> tuple[FloatArray, FloatArray | None]:
    """Planar NED poses (N, 3) and covariances (N, 3, 3) → ENU: (x, y, θ) ↦ (y, x, π/2 − θ), Σ ↦ J Σ Jᵀ.

    NaN headings stay NaN (position-only rows); NaN covariance entries stay NaN.
    """
    p = np.asarray(pose, dtype=np.float64)
    out = np.stack([p[:, 1], p[:, 0], wrap_angle(np.pi / 2.0 - p[:, 2])], axis=-1)
    if covariance is None:
        return out, None
    c = np.asarray(covariance, dtype=np.float64)
    # J is a signed permutation, so J Σ Jᵀ is applied by indexing: a matrix product would spread the NaN
    # entries of a position-only row (0 · NaN = NaN) into the position block.
    perm = np.argmax(np.abs(NED_TO_ENU_JACOBIAN), axis=1)
    sign = NED_TO_ENU_JACOBIAN[np.arange(3), perm]
    c_enu = c[:, perm][:, :, perm] * sign[None, :, None] * sign[None, None, :]
    return out, c_enu


def _display_m(v: float) -> float:
    """A coordinate (m) rounded to DISPLAY_RESOLUTION_M (exact: the resolution is a power of two); a
    non-finite one is left as it is, for the encoder to refuse (JSON) or carry (protobuf)."""
    v = float(v)
    return round(v / DISPLAY_RESOLUTION_M) * DISPLAY_RESOLUTION_M if math.isfinite(v) else v


def pose_dict(x: float, y: float, theta: float) -> dict[str, Any]:
    """A foxglove.Pose at z = 0 rotated by θ about z (θ NaN → identity orientation).

    The position is rounded to DISPLAY_RESOLUTION_M. Scalar maths on purpose: this runs once per displayed
    pose, where numpy's per-call cost dominates.
    """
    half = 0.0 if not math.isfinite(theta) else 0.5 * float(theta)
    return {
        "position": {"x": _display_m(x), "y": _display_m(y), "z": 0.0},
        "orientation": {"x": 0.0, "y": 0.0, "z": math.sin(half), "w": math.cos(half)},
    }


def pose_in_frame(utime: int, frame_id: str, pose: FloatArray) -> dict[str, Any]:
    """foxglove.PoseInFrame of one planar pose (3,) in the display frame."""
    return {"timestamp": timestamp(utime), "frame_id": frame_id, "pose": pose_dict(*pose)}


def poses_in_frame(utime: int, frame_id: str, poses: FloatArray) -> dict[str, Any]:
    """foxglove.PosesInFrame of planar poses (M, 3) in the display frame."""
    return {
        "timestamp": timestamp(utime),
        "frame_id": frame_id,
        "poses": [pose_dict(*p) for p in np.asarray(poses, dtype=np.float64).tolist()],
    }


def frame_transform(
    utime: int, parent: str, child: str, translation: tuple[float, float, float], rotation: tuple[float, ...]
) -> dict[str, Any]:
    """foxglove.FrameTransform parent_T_child; rotation as (x, y, z, w)."""
    return {
        "timestamp": timestamp(utime),
        "parent_frame_id": parent,
        "child_frame_id": child,
        "translation": dict(zip("xyz", map(float, translation), strict=True)),
        "rotation": dict(zip("xyzw", map(float, rotation), strict=True)),
    }


def compressed_image(utime: int, frame_id: str, data: bytes, image_format: str) -> dict[str, Any]:
    """foxglove.CompressedImage; ``image_format`` is ``png`` or ``jpeg``. ``data`` stays bytes here
    (:func:`encode` writes it as base64 in JSON)."""
    return {"timestamp": timestamp(utime), "frame_id": frame_id, "data": data, "format": image_format}


def log_message(utime: int, text: str, name: str, level: int = 2) -> dict[str, Any]:
    """foxglove.Log (level 2 = INFO, 3 = WARNING)."""
    return {
        "timestamp": timestamp(utime),
        "level": level,
        "message": text,
        "name": name,
        "file": "",
        "line": 0,
    }


def _color(rgba: tuple[float, float, float, float]) -> dict[str, float]:
    return dict(zip("rgba", rgba, strict=True))


def _line(kind: int, points: FloatArray, rgba: tuple[float, float, float, float]) -> dict[str, Any]:
    return {
        "type": kind,
        "pose": pose_dict(0.0, 0.0, 0.0),
        "thickness": 2.0,
        "scale_invariant": True,
        "points": [{"x": _display_m(p[0]), "y": _display_m(p[1]), "z": 0.0} for p in points],
        "color": _color(rgba),
        "colors": [],
        "indices": [],
    }


def ellipse_points(
    center: FloatArray, covariance_xy: FloatArray, sigmas: float = ELLIPSE_SIGMAS
) -> FloatArray:
    """(ELLIPSE_POINTS, 2) points of the ``sigmas``-σ ellipse of a 2×2 position covariance around (2,) center.

    The axes are ``sigmas``·√λᵢ along the eigenvectors of the (symmetrised) covariance; negative
    eigenvalues (a non-PSD input) are drawn as zero-length axes.
    """
    c = 0.5 * (covariance_xy + covariance_xy.T)
    w, v = np.linalg.eigh(c)
    axes = sigmas * np.sqrt(np.maximum(w, 0.0))
    t = np.linspace(0.0, 2.0 * np.pi, ELLIPSE_POINTS, endpoint=False)
    unit = np.stack([np.cos(t), np.sin(t)], axis=0)  # (2, P)
    return np.asarray(center[None, :] + (v @ (axes[:, None] * unit)).T)


def covariance_entity(
    utime: int,
    frame_id: str,
    entity_id: str,
    pose: FloatArray,
    covariance: FloatArray,
    rgba: tuple[float, float, float, float],
    label: str = "",
) -> dict[str, Any]:
    """A SceneEntity drawing the 2σ position ellipse (LINE_LOOP) and, when θ is known, the ±2σ heading
    wedge (LINE_LIST) of one planar pose (3,) with covariance (3, 3), both in the display frame."""
    lines = [_line(1, ellipse_points(pose[:2], covariance[:2, :2]), rgba)]
    if np.isfinite(pose[2]) and np.isfinite(covariance[2, 2]):
        radius = max(float(np.sqrt(max(np.trace(covariance[:2, :2]), 0.0))), 0.5)
        half = ELLIPSE_SIGMAS * float(np.sqrt(max(covariance[2, 2], 0.0)))
        rays = []
        for a in (pose[2] - half, pose[2], pose[2] + half):
            rays += [pose[:2], pose[:2] + radius * np.array([np.cos(a), np.sin(a)])]
        lines.append(_line(2, np.asarray(rays), rgba))
    texts = []
    if label:
        texts.append(
            {
                "pose": pose_dict(pose[0], pose[1], 0.0),
                "billboard": True,
                "font_size": 12.0,
                "scale_invariant": True,
                "color": _color(rgba),
                "text": label,
            }
        )
    return {
        "timestamp": timestamp(utime),
        "frame_id": frame_id,
        "id": entity_id,
        "lifetime": {"sec": 0, "nsec": 0},
        "frame_locked": False,
        "metadata": [],
        "arrows": [],
        "cubes": [],
        "spheres": [],
        "cylinders": [],
        "lines": lines,
        "triangles": [],
        "texts": texts,
        "models": [],
    }


def segment_entity(
    utime: int, frame_id: str, entity_id: str, start: FloatArray, end: FloatArray, label: str
) -> dict[str, Any]:
    """A SceneEntity with a line from ``start`` to ``end`` (planar poses (3,)) and a text label."""
    entity = covariance_entity(utime, frame_id, entity_id, end, np.zeros((3, 3)), (1.0, 0.2, 0.2, 1.0), label)
    entity["lines"] = [_line(0, np.array([start[:2], end[:2]]), (1.0, 0.2, 0.2, 1.0))]
    return entity


def scene_update(entities: list[dict[str, Any]]) -> dict[str, Any]:
    """foxglove.SceneUpdate adding or replacing ``entities`` (no deletions)."""
    return {"deletions": [], "entities": entities}


#: The least opacity of a drawn mode, so that a light mode stays visible (weight w: max(w, this)).
MODE_MIN_ALPHA = 0.15


def modes_update(
    utime: int,
    frame_id: str,
    poses: FloatArray,
    covariances: FloatArray,
    weights: FloatArray,
    rgb: tuple[float, float, float],
) -> dict[str, Any]:
    """foxglove.SceneUpdate showing one measurement's modes: every entity shown before on the topic is
    deleted, then each mode k (poses (K, 3), covariances (K, 3, 3) in the display frame) is drawn as a
    covariance entity ``mode_k`` with opacity max(weight, MODE_MIN_ALPHA), labelled with its weight."""
    entities = [
        covariance_entity(
            utime, frame_id, f"mode_{k}", poses[k], covariances[k],
            (*rgb, max(float(weights[k]), MODE_MIN_ALPHA)), label=f"{float(weights[k]):.2f}",
        )
        for k in range(len(weights))
    ]  # fmt: skip
    return {"deletions": [{"timestamp": timestamp(utime), "type": 1, "id": ""}], "entities": entities}
