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

Any other channel name is accepted with a permissive schema (``{"type": "object"}``).
"""

from __future__ import annotations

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
_VEC3 = {"type": "array", "items": _NUM, "minItems": 3, "maxItems": 3}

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
