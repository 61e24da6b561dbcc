"""The flight log's channels, their JSON schemas and message builders.

Every channel is JSON-encoded with a JSON schema (MCAP ``jsonschema`` encoding), so Foxglove
opens the log without plugins; images and evidence maps use the ``foxglove.CompressedImage``
shape (``data`` base64), so they show in Foxglove's Image panel.

| channel | schema | written by | content |
|---|---|---|---|
| ``/meta/config`` | companion.RunConfig | service, once at start | the run's whole configuration |
| ``/camera/image`` | foxglove.CompressedImage | service | JPEG frames, ``seq``, ``t_capture_s`` |
| ``/evidence/map`` | foxglove.CompressedImage | service | evidence maps as 8-bit PNG |
| ``/neural/activity`` | companion.Array | service | neural state n (raw float32) |
| ``/control/step`` | companion.ControlStep | service | one per controller update |
| ``/decision/event`` | companion.DecisionEvent | service | commitments and other decisions |
| ``/command/setpoint`` | companion.Setpoint | service | the command sent to the vehicle |
| ``/telemetry`` | companion.Telemetry | service | position NED, velocity, yaw, mode |
| ``/latency`` | companion.Latency | service | per-stage latencies |
| ``/recorder/stats`` | companion.RecorderStats | recorder | drop counters, once per segment |
| ``/tf`` | foxglove.FrameTransform | vehicle_pose_messages | world -> base_link (3D panel) |
| ``/vehicle/pose`` | foxglove.PoseInFrame | vehicle_pose_messages | the vehicle in ``world`` |
| ``/vehicle/location`` | foxglove.LocationFix | location_fix_message | GPS fix (Map panel) |
| ``/log`` | foxglove.Log | log_message | log records (Log panel) |

Any other channel name is accepted with a permissive schema (``{"type": "object"}``).

Foxglove's standard schemas are used wherever one exists (checked field by field against
Foxglove's own schema definitions by ``tests/io/test_log_foxglove.py``): their JSON form has
``timestamp`` as ``{sec, nsec}``, bytes as base64 strings, enums as integers. Frames for the 3D
panel: ``world`` is east-north-up (x east, y north, z up; origin at the autopilot's local NED
origin), ``base_link`` is the vehicle's forward-left-up body frame, as ROS (REP 103) has them.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Mapping
from typing import Any

from companion.types import ControllerOutput

CONFIG = "/meta/config"
IMAGE = "/camera/image"
EVIDENCE = "/evidence/map"
ACTIVITY = "/neural/activity"
CONTROL_STEP = "/control/step"
DECISION = "/decision/event"
SETPOINT = "/command/setpoint"
TELEMETRY = "/telemetry"
LATENCY = "/latency"
RECORDER_STATS = "/recorder/stats"
TRANSFORM = "/tf"
POSE = "/vehicle/pose"
LOCATION = "/vehicle/location"
LOG = "/log"

WORLD_FRAME = "world"
BODY_FRAME = "base_link"

_TIME = {
    "type": "object",
    "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}},
}

COMPRESSED_IMAGE_SCHEMA: dict[str, Any] = {
    "title": "foxglove.CompressedImage",
    "type": "object",
    "properties": {
        "timestamp": _TIME,
        "frame_id": {"type": "string"},
        "data": {"type": "string", "contentEncoding": "base64"},
        "format": {"type": "string"},
        "seq": {"type": "integer"},
        "t_capture_s": {"type": "number"},
        "value_max": {"type": "number", "description": "PNG maps: 255 stands for this value"},
    },
}

ARRAY_SCHEMA: dict[str, Any] = {
    "title": "companion.Array",
    "type": "object",
    "properties": {
        "shape": {"type": "array", "items": {"type": "integer"}},
        "dtype": {"type": "string"},
        "data": {"type": "string", "contentEncoding": "base64"},
    },
}


def _obj(title: str, **props: Any) -> dict[str, Any]:
    return {"title": title, "type": "object", "properties": props}


_NUM = {"type": "number"}
_INT = {"type": "integer"}
_STR = {"type": "string"}
_VEC3 = {"type": "array", "items": _NUM, "minItems": 3, "maxItems": 3}
_VECTOR3 = _obj("foxglove.Vector3", x=_NUM, y=_NUM, z=_NUM)
_QUATERNION = _obj("foxglove.Quaternion", x=_NUM, y=_NUM, z=_NUM, w=_NUM)
_POSE = _obj("foxglove.Pose", position=_VECTOR3, orientation=_QUATERNION)

FRAME_TRANSFORM_SCHEMA = _obj(
    "foxglove.FrameTransform", timestamp=_TIME, parent_frame_id=_STR, child_frame_id=_STR,
    translation=_VECTOR3, rotation=_QUATERNION,
)
POSE_IN_FRAME_SCHEMA = _obj("foxglove.PoseInFrame", timestamp=_TIME, frame_id=_STR, pose=_POSE)
LOCATION_FIX_SCHEMA = _obj(
    "foxglove.LocationFix", timestamp=_TIME, frame_id=_STR,
    latitude=_NUM, longitude=_NUM, altitude=_NUM,
    position_covariance={"type": "array", "items": _NUM, "minItems": 9, "maxItems": 9},
    position_covariance_type={"type": "integer", "description": "0 unknown, 1 approximated, "
                              "2 diagonal known, 3 known"},
    heading=_NUM, velocity=_VECTOR3,
    color=_obj("foxglove.Color", r=_NUM, g=_NUM, b=_NUM, a=_NUM),
    metadata={"type": "array", "items": _obj("foxglove.KeyValuePair", key=_STR, value=_STR)},
)
LOG_SCHEMA = _obj(
    "foxglove.Log", timestamp=_TIME,
    level={"type": "integer", "description": "1 debug, 2 info, 3 warning, 4 error, 5 fatal"},
    message=_STR, name=_STR, file=_STR, line=_INT,
)

SCHEMAS: dict[str, tuple[str, dict[str, Any]]] = {
    CONFIG: ("companion.RunConfig", _obj("companion.RunConfig", config={"type": "object"})),
    IMAGE: ("foxglove.CompressedImage", COMPRESSED_IMAGE_SCHEMA),
    EVIDENCE: ("foxglove.CompressedImage", COMPRESSED_IMAGE_SCHEMA),
    ACTIVITY: ("companion.Array", ARRAY_SCHEMA),
    CONTROL_STEP: (
        "companion.ControlStep",
        _obj(
            "companion.ControlStep",
            seq={"type": "integer"}, t_capture_s=_NUM, dt_s=_NUM, phase={"type": "string"},
            eigenvalue_re=_NUM, eigenvalue_im=_NUM,
            direction_body={"type": ["array", "null"], "items": _NUM},
            target_share=_NUM, committed_now={"type": "boolean"},
            forward_m_s=_NUM, right_m_s=_NUM, down_m_s=_NUM, yawspeed_deg_s=_NUM,
        ),
    ),
    DECISION: (
        "companion.DecisionEvent",
        _obj(
            "companion.DecisionEvent", event={"type": "string"}, seq={"type": "integer"},
            direction_body={"type": ["array", "null"], "items": _NUM}, eigenvalue_re=_NUM,
        ),
    ),
    SETPOINT: (
        "companion.Setpoint",
        _obj(
            "companion.Setpoint", forward_m_s=_NUM, right_m_s=_NUM, down_m_s=_NUM,
            yawspeed_deg_s=_NUM, reason={"type": "string"},
        ),
    ),
    TELEMETRY: (
        "companion.Telemetry",
        _obj(
            "companion.Telemetry", position_ned_m=_VEC3, velocity_ned_m_s=_VEC3, yaw_deg=_NUM,
            flight_mode={"type": "string"}, armed={"type": "boolean"},
        ),
    ),
    LATENCY: ("companion.Latency", {"title": "companion.Latency", "type": "object"}),
    RECORDER_STATS: (
        "companion.RecorderStats",
        _obj(
            "companion.RecorderStats", written={"type": "integer"}, dropped={"type": "integer"},
            dropped_by_channel={"type": "object"},
        ),
    ),
    TRANSFORM: ("foxglove.FrameTransform", FRAME_TRANSFORM_SCHEMA),
    POSE: ("foxglove.PoseInFrame", POSE_IN_FRAME_SCHEMA),
    LOCATION: ("foxglove.LocationFix", LOCATION_FIX_SCHEMA),
    LOG: ("foxglove.Log", LOG_SCHEMA),
}

GENERIC_SCHEMA: tuple[str, dict[str, Any]] = ("companion.Any", {"type": "object"})


def schema_for(channel: str) -> tuple[str, dict[str, Any]]:
    """(schema name, JSON schema) of a channel; a permissive one for unknown channels."""
    return SCHEMAS.get(channel, GENERIC_SCHEMA)


def control_step_message(seq: int, dt_s: float, out: ControllerOutput,
                         t_capture_s: float | None = None) -> dict[str, Any]:
    """The ``/control/step`` message of one controller update on frame ``seq`` with step
    ``dt_s`` (and the frame's capture time, when given).

    Replay re-runs exactly these updates, so log one per ``controller.update`` call.
    """
    cmd = out.command
    eig = complex(out.eigenvalue)
    msg: dict[str, Any] = {
        "seq": int(seq),
        "dt_s": float(dt_s),
        "phase": out.phase.value,
        "eigenvalue_re": eig.real,
        "eigenvalue_im": eig.imag,
        "direction_body": list(out.direction_body) if out.direction_body is not None else None,
        "target_share": float(out.target_share),
        "committed_now": bool(out.committed_now),
        "forward_m_s": cmd.forward_m_s,
        "right_m_s": cmd.right_m_s,
        "down_m_s": cmd.down_m_s,
        "yawspeed_deg_s": cmd.yawspeed_deg_s,
    }
    if t_capture_s is not None:
        msg["t_capture_s"] = float(t_capture_s)
    return msg


def telemetry_message(position_ned_m: tuple[float, float, float],
                      velocity_ned_m_s: tuple[float, float, float], yaw_deg: float,
                      flight_mode: str = "", armed: bool = False) -> dict[str, Any]:
    """The ``/telemetry`` message (NED metres, yaw degrees clockwise from north)."""
    return {
        "position_ned_m": [float(v) for v in position_ned_m],
        "velocity_ned_m_s": [float(v) for v in velocity_ned_m_s],
        "yaw_deg": float(yaw_deg),
        "flight_mode": flight_mode,
        "armed": bool(armed),
    }


def config_message(config: Mapping[str, Any]) -> dict[str, Any]:
    """The ``/meta/config`` message. ``config`` should contain ``evidence`` and ``controller``
    sections (as plain dicts, e.g. ``model.model_dump(mode="json")``) for replay."""
    return {"config": dict(config)}


def _stamp(t_s: float) -> dict[str, int]:
    sec = math.floor(t_s)
    nsec = min(round((t_s - sec) * 1e9), 999_999_999)
    return {"sec": int(sec), "nsec": int(nsec)}


def vehicle_pose_messages(
    t_s: float, position_ned_m: tuple[float, float, float], yaw_deg: float
) -> tuple[dict[str, Any], dict[str, Any]]:
    """The ``/tf`` (``foxglove.FrameTransform`` world -> base_link) and ``/vehicle/pose``
    (``foxglove.PoseInFrame`` in world) messages of the vehicle at ``position_ned_m`` (north,
    east, down from the local origin, m) with heading ``yaw_deg`` (clockwise from north).

    ``world`` is ENU and ``base_link`` FLU (see the module docstring), so the translation is
    (east, north, -down) and the rotation a yaw of ``90 - yaw_deg`` degrees about z.
    """
    north, east, down = (float(v) for v in position_ned_m)
    yaw_enu_rad = math.radians(90.0 - float(yaw_deg))
    rotation = {"x": 0.0, "y": 0.0, "z": math.sin(yaw_enu_rad / 2), "w": math.cos(yaw_enu_rad / 2)}
    translation = {"x": east, "y": north, "z": -down}
    stamp = _stamp(t_s)
    transform = {"timestamp": stamp, "parent_frame_id": WORLD_FRAME,
                 "child_frame_id": BODY_FRAME, "translation": translation, "rotation": rotation}
    pose = {"timestamp": stamp, "frame_id": WORLD_FRAME,
            "pose": {"position": dict(translation), "orientation": dict(rotation)}}
    return transform, pose


def location_fix_message(t_s: float, latitude_deg: float, longitude_deg: float,
                         altitude_m: float) -> dict[str, Any] | None:
    """The ``/vehicle/location`` message (``foxglove.LocationFix``: WGS84 degrees, altitude m
    above the ellipsoid or MSL as the autopilot reports it), or None without a fix (a
    coordinate not finite, or latitude/longitude out of range): log nothing then."""
    values = (latitude_deg, longitude_deg, altitude_m)
    if not all(math.isfinite(v) for v in values) or abs(latitude_deg) > 90 or abs(
            longitude_deg) > 180:
        return None
    return {
        "timestamp": _stamp(t_s),
        "frame_id": BODY_FRAME,
        "latitude": float(latitude_deg),
        "longitude": float(longitude_deg),
        "altitude": float(altitude_m),
        "position_covariance": [0.0] * 9,
        "position_covariance_type": 0,  # unknown
    }


_LOG_LEVELS = ((logging.CRITICAL, 5), (logging.ERROR, 4), (logging.WARNING, 3),
               (logging.INFO, 2), (logging.DEBUG, 1))


def log_level(levelno: int) -> int:
    """Foxglove's ``Log.Level`` (1 debug .. 5 fatal) of a Python logging level."""
    for python_level, foxglove_level in _LOG_LEVELS:
        if levelno >= python_level:
            return foxglove_level
    return 1


def log_message(t_s: float, levelno: int, message: str, name: str = "", file: str = "",
                line: int = 0) -> dict[str, Any]:
    """The ``/log`` message (``foxglove.Log``) of one log record (``levelno``: Python's)."""
    return {"timestamp": _stamp(t_s), "level": log_level(levelno), "message": str(message),
            "name": str(name), "file": str(file), "line": int(line)}


def log_record_message(record: logging.LogRecord) -> dict[str, Any]:
    """The ``/log`` message of a Python ``logging.LogRecord`` (for a logging handler)."""
    return log_message(record.created, record.levelno, record.getMessage(), record.name,
                       record.pathname, record.lineno)


def jpeg_image_message(t_s: float, jpeg: bytes, *, seq: int | None = None,
                       t_capture_s: float | None = None,
                       frame_id: str = "camera") -> dict[str, Any]:
    """A ``/camera/image`` message (``foxglove.CompressedImage``) that keeps a camera's JPEG
    bytes as they came (an MJPEG part): no decode, no re-encode, no quality loss."""
    import base64

    if not jpeg.startswith(b"\xff\xd8"):
        raise ValueError("jpeg_image_message: the bytes are not a JPEG (no SOI marker)")
    msg: dict[str, Any] = {"timestamp": _stamp(t_s), "frame_id": frame_id, "format": "jpeg",
                           "data": base64.b64encode(jpeg).decode("ascii")}
    if seq is not None:
        msg["seq"] = int(seq)
    if t_capture_s is not None:
        msg["t_capture_s"] = float(t_capture_s)
    return msg
