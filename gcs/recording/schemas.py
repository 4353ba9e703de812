"""JSON Schemas of the Foxglove well-known messages a recording uses, and JSON builders for them.

Foxglove recognises a channel by its schema *name* (``foxglove.PointCloud``...) with
``jsonschema`` schema encoding and ``json`` message encoding; the schema body describes the
fields so other tools can validate the messages. The bodies here are written for the fields
this project fills (times as ``{sec, nsec}``, bytes as base64 strings, enums as integers),
following Foxglove's published message definitions.
"""

from __future__ import annotations

import json
import math
from typing import Any

LOG_LEVEL = {"info": 2, "warning": 3, "critical": 4}
"""Event severity -> ``foxglove.LogLevel`` (INFO, WARNING, ERROR)."""

FLOAT32 = 7
"""``foxglove.NumericType.FLOAT32``."""

LINE_LIST = 2
"""``foxglove.LinePrimitive`` type: pairs of points, one segment each."""

UNUSED_PRIMITIVES = ("arrows", "cubes", "cylinders", "triangles", "models")
"""``foxglove.SceneEntity`` primitive arrays a recording leaves empty."""


def _obj(title: str, props: dict[str, Any], required: list[str] | None = None) -> dict[str, Any]:
    return {"title": title, "type": "object", "properties": props, "required": required or list(props)}


_NUM = {"type": "number"}
_STR = {"type": "string"}
_TIME = _obj("time", {"sec": {"type": "integer", "minimum": 0}, "nsec": {"type": "integer", "minimum": 0}})
_DURATION = _obj("duration", {"sec": {"type": "integer"}, "nsec": {"type": "integer", "minimum": 0}})
_VEC3 = _obj("foxglove.Vector3", {"x": _NUM, "y": _NUM, "z": _NUM})
_POINT3 = _obj("foxglove.Point3", {"x": _NUM, "y": _NUM, "z": _NUM})
_QUAT = _obj("foxglove.Quaternion", {"x": _NUM, "y": _NUM, "z": _NUM, "w": _NUM})
_POSE = _obj("foxglove.Pose", {"position": _VEC3, "orientation": _QUAT})
_COLOR = _obj("foxglove.Color", {"r": _NUM, "g": _NUM, "b": _NUM, "a": _NUM})
_FIELD = _obj(
    "foxglove.PackedElementField",
    {"name": _STR, "offset": {"type": "integer", "minimum": 0}, "type": {"type": "integer", "minimum": 0}},
)
_SPHERE = _obj("foxglove.SpherePrimitive", {"pose": _POSE, "size": _VEC3, "color": _COLOR})
_LINE = _obj(
    "foxglove.LinePrimitive",
    {
        "type": {"type": "integer", "minimum": 0, "maximum": 2},
        "pose": _POSE,
        "thickness": _NUM,
        "scale_invariant": {"type": "boolean"},
        "points": {"type": "array", "items": _POINT3},
        "color": _COLOR,
        "colors": {"type": "array", "items": _COLOR},
        "indices": {"type": "array", "items": {"type": "integer", "minimum": 0}},
    },
)
_TEXT = _obj(
    "foxglove.TextPrimitive",
    {
        "pose": _POSE,
        "billboard": {"type": "boolean"},
        "font_size": _NUM,
        "scale_invariant": {"type": "boolean"},
        "color": _COLOR,
        "text": _STR,
    },
)
_KV = _obj("foxglove.KeyValuePair", {"key": _STR, "value": _STR})
_ENTITY = _obj(
    "foxglove.SceneEntity",
    {
        "timestamp": _TIME,
        "frame_id": _STR,
        "id": _STR,
        "lifetime": _DURATION,
        "frame_locked": {"type": "boolean"},
        "metadata": {"type": "array", "items": _KV},
        "spheres": {"type": "array", "items": _SPHERE},
        "lines": {"type": "array", "items": _LINE},
        "texts": {"type": "array", "items": _TEXT},
        # primitives a recording does not use (always empty; every array is present for viewers)
        **{k: {"type": "array", "items": {"type": "object"}} for k in UNUSED_PRIMITIVES},
    },
    required=["timestamp", "frame_id", "id"],
)

SCHEMAS: dict[str, dict[str, Any]] = {
    "foxglove.Log": _obj(
        "foxglove.Log",
        {
            "timestamp": _TIME,
            "level": {"type": "integer", "minimum": 0, "maximum": 5},
            "message": _STR,
            "name": _STR,
            "file": _STR,
            "line": {"type": "integer", "minimum": 0},
        },
    ),
    "foxglove.PoseInFrame": _obj("foxglove.PoseInFrame", {"timestamp": _TIME, "frame_id": _STR, "pose": _POSE}),
    "foxglove.PosesInFrame": _obj(
        "foxglove.PosesInFrame", {"timestamp": _TIME, "frame_id": _STR, "poses": {"type": "array", "items": _POSE}}
    ),
    "foxglove.FrameTransform": _obj(
        "foxglove.FrameTransform",
        {"timestamp": _TIME, "parent_frame_id": _STR, "child_frame_id": _STR, "translation": _VEC3, "rotation": _QUAT},
    ),
    "foxglove.PointCloud": _obj(
        "foxglove.PointCloud",
        {
            "timestamp": _TIME,
            "frame_id": _STR,
            "pose": _POSE,
            "point_stride": {"type": "integer", "minimum": 0},
            "fields": {"type": "array", "items": _FIELD},
            "data": {"type": "string", "contentEncoding": "base64"},
        },
    ),
    "foxglove.SceneUpdate": _obj(
        "foxglove.SceneUpdate",
        {
            "deletions": {
                "type": "array",
                "items": _obj(
                    "foxglove.SceneEntityDeletion",
                    {"timestamp": _TIME, "type": {"type": "integer", "minimum": 0, "maximum": 1}, "id": _STR},
                ),
            },
            "entities": {"type": "array", "items": _ENTITY},
        },
    ),
    "coopsar.TelemetrySummary": _obj(
        "coopsar.TelemetrySummary",
        {
            "uav_id": _STR,
            "source": _STR,
            "count": {"type": "integer", "minimum": 0},
            "first_t": {"type": ["number", "null"]},
            "last_t": {"type": ["number", "null"]},
            "last_position": {"type": ["array", "null"], "items": _NUM},
            "min_battery": {"type": ["number", "null"]},
            "max_speed": _NUM,
            "distance": _NUM,
        },
    ),
}
"""Schema name -> JSON Schema, for every channel a recording can have."""


def schema_bytes(name: str) -> bytes:
    """The schema body of ``name`` as stored in the MCAP file."""
    return json.dumps(SCHEMAS[name], separators=(",", ":")).encode()


def stamp(t: float) -> dict[str, int]:
    """Seconds since the epoch as a Foxglove ``time``."""
    ns = to_ns(t)
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def to_ns(t: float) -> int:
    """Seconds -> integer nanoseconds (negative times clamp to 0: MCAP times are unsigned)."""
    return max(0, round(t * 1e9))


def vec3(x: float, y: float, z: float) -> dict[str, float]:
    return {"x": float(x), "y": float(y), "z": float(z)}


def yaw_quat(yaw: float) -> dict[str, float]:
    """A rotation about +z (ENU yaw, CCW from +x) as a quaternion."""
    return {"x": 0.0, "y": 0.0, "z": math.sin(yaw / 2.0), "w": math.cos(yaw / 2.0)}


def pose(x: float, y: float, z: float, yaw: float = 0.0) -> dict[str, Any]:
    return {"position": vec3(x, y, z), "orientation": yaw_quat(yaw)}


def color(r: float, g: float, b: float, a: float = 1.0) -> dict[str, float]:
    return {"r": r, "g": g, "b": b, "a": a}
