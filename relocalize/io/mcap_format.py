"""The project's MCAP format: its topics, frames, schema names and JSON Schemas, and the session
metadata record's name, shared by the writer (:mod:`relocalize.io.mcap_write`) and the reader
(:mod:`relocalize.io.mcap_read`). The file's full description is in docs/formats.md, "MCAP".
"""

from __future__ import annotations

from typing import Any

FORMAT_NAME = "relocalize-mcap"
FORMAT_VERSION = "1"
SESSION_METADATA = "relocalize.session"

TOPIC_ODOMETRY = "/relocalize/odometry"
TOPIC_GROUND_TRUTH = "/relocalize/ground_truth"
TOPIC_GROUND_TRUTH_NODES = "/relocalize/ground_truth_nodes"
TOPIC_MEASUREMENTS = "/relocalize/measurements"
#: Where the Foxglove copy draws the measurements' modes (under FOXGLOVE_PREFIX); the exact modes ride
#: in the measurement messages' ``modes``.
TOPIC_MEASUREMENT_MODES = "/relocalize/measurement_modes"
TOPIC_ESTIMATE = "/relocalize/estimate"
TOPIC_SMOOTHED = "/relocalize/estimate_smoothed"
TOPIC_EVENTS = "/relocalize/events"
TOPIC_TF = "/foxglove/tf"
CAMERA_TOPIC_PREFIX = "/camera/"
FOXGLOVE_PREFIX = "/foxglove"

DISPLAY_FRAME = "map"
ODOM_FRAME = "odom"
BODY_FRAME = "base_link"
NED_FRAME = "world_ned"

SCHEMA_ODOMETRY = "relocalize.Odometry"
SCHEMA_POSE = "relocalize.PoseStamped"
SCHEMA_NODE = "relocalize.GroundTruthNode"
SCHEMA_MEASUREMENT = "relocalize.Measurement"
SCHEMA_ESTIMATE = "relocalize.Estimate"
SCHEMA_EVENT = "relocalize.Event"

_NUMBER_OR_NULL = {"type": ["number", "null"]}
_PLANAR = {
    "type": "object",
    "description": "planar pose in the session's world frame (metres, radians); theta null when unknown",
    "properties": {"x": _NUMBER_OR_NULL, "y": _NUMBER_OR_NULL, "theta": _NUMBER_OR_NULL},
    "required": ["x", "y", "theta"],
}
_COV9 = {
    "type": ["array", "null"],
    "description": "3x3 covariance, row-major, order (x, y, theta); null entries are unknown (NaN)",
    "items": _NUMBER_OR_NULL,
    "minItems": 9,
    "maxItems": 9,
}
_UTIME = {"type": "integer", "description": "microseconds; MCAP log_time = publish_time = utime * 1000"}

#: The project's own JSON Schemas, by schema name.
PROJECT_SCHEMAS: dict[str, dict[str, Any]] = {
    SCHEMA_ODOMETRY: {
        "description": "one odometry row; kind absolute: odom_T_body; relative: prev_T_curr. "
        "step_covariance is on the end pose's body axes, null when the log had none",
        "properties": {
            "utime": _UTIME,
            "kind": {"enum": ["absolute", "relative"]},
            "pose": _PLANAR,
            "step_covariance": _COV9,
        },
        "required": ["utime", "kind", "pose", "step_covariance"],
    },
    SCHEMA_POSE: {
        "description": "world_T_body with an optional covariance in world axes",
        "properties": {"utime": _UTIME, "pose": _PLANAR, "covariance": _COV9},
        "required": ["utime", "pose", "covariance"],
    },
    SCHEMA_NODE: {
        "description": "ground-truth graph node time with its planar covariance",
        "properties": {"utime": _UTIME, "covariance": _COV9},
        "required": ["utime", "covariance"],
    },
    SCHEMA_MEASUREMENT: {
        "description": "absolute pose measurement, covariance in world axes; "
        "position-only: theta null and the theta row/column null. modes (present when the measurements "
        "are multimodal): the measurement's weighted Gaussian modes, most probable first, weights "
        "summing to at most 1 (the rest the null component); [] for a measurement that is its own mode",
        "properties": {
            "utime": _UTIME,
            "pose": _PLANAR,
            "covariance": _COV9,
            "modes": {
                "type": "array",
                "maxItems": 8,
                "items": {
                    "type": "object",
                    "properties": {"weight": {"type": "number"}, "pose": _PLANAR, "covariance": _COV9},
                    "required": ["weight", "pose", "covariance"],
                },
            },
        },
        "required": ["utime", "pose", "covariance"],
    },
    SCHEMA_ESTIMATE: {
        "description": "online estimate and marginal covariance (world axes); "
        "status of the frame's measurement",
        "properties": {
            "utime": _UTIME,
            "pose": _PLANAR,
            "covariance": _COV9,
            "status": {"enum": ["used", "down-weighted", "rejected", "kidnap", "missing"]},
        },
        "required": ["utime", "pose", "covariance", "status"],
    },
    SCHEMA_EVENT: {
        "description": "an event of the session (teleport, declared kidnap), true poses before and after",
        "properties": {"utime": _UTIME, "kind": {"type": "string"}, "pose_from": _PLANAR, "pose_to": _PLANAR},
        "required": ["utime", "kind", "pose_from", "pose_to"],
    },
}
for _name, _schema in PROJECT_SCHEMAS.items():
    _schema.update(
        {"type": "object", "title": _name, "$schema": "https://json-schema.org/draft/2020-12/schema"}
    )
