"""The flight log's channels that claim a Foxglove schema match Foxglove's own definitions.

Foxglove publishes its schemas as protobuf (``foxglove-schemas-protobuf``); their JSON form has
the same field names, ``timestamp`` as ``{sec, nsec}``, bytes as base64 strings and enums as
integers. Checked both ways: each JSON schema against the protobuf message, and the messages
our builders make (written to and read back from a real MCAP log) against it too.
"""

from __future__ import annotations

import base64
import importlib
import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

pytest.importorskip("foxglove_schemas_protobuf",
                    reason="needs foxglove-schemas-protobuf (in the dev extra)")

from google.protobuf.descriptor import Descriptor, FieldDescriptor  # noqa: E402

from companion.recorder import FlightRecorder, RecorderConfig, channels  # noqa: E402

# Our documented additions to foxglove.CompressedImage (Foxglove ignores unknown fields).
EXTENSIONS = {"foxglove.CompressedImage": {"seq", "t_capture_s", "value_max"}}
NUMBER = {FieldDescriptor.TYPE_DOUBLE, FieldDescriptor.TYPE_FLOAT}
INTEGER = {FieldDescriptor.TYPE_INT32, FieldDescriptor.TYPE_INT64, FieldDescriptor.TYPE_UINT32,
           FieldDescriptor.TYPE_UINT64, FieldDescriptor.TYPE_FIXED32, FieldDescriptor.TYPE_ENUM,
           FieldDescriptor.TYPE_SINT32, FieldDescriptor.TYPE_SINT64}


def descriptor(schema_name: str) -> Descriptor:
    short = schema_name.removeprefix("foxglove.")
    module = importlib.import_module(f"foxglove_schemas_protobuf.{short}_pb2")
    return getattr(module, short).DESCRIPTOR


FOXGLOVE_CHANNELS = {ch: name for ch, (name, _) in channels.SCHEMAS.items()
                     if name.startswith("foxglove.")}


def _repeated(field: FieldDescriptor) -> bool:
    return bool(getattr(field, "is_repeated", False)) or getattr(field, "label", 0) == 3


def check_schema(schema: dict[str, Any], desc: Descriptor, path: str) -> None:
    assert schema.get("type") == "object", f"{path}: not an object schema"
    props = schema["properties"]
    fields = {f.name: f for f in desc.fields}
    missing = set(fields) - set(props)
    extra = set(props) - set(fields) - EXTENSIONS.get(desc.full_name, set())
    assert not missing, f"{path}: fields of {desc.full_name} missing: {sorted(missing)}"
    assert not extra, f"{path}: fields not in {desc.full_name}: {sorted(extra)}"
    for name, field in fields.items():
        prop = props[name]
        where = f"{path}.{name}"
        if _repeated(field):
            assert prop["type"] == "array", f"{where}: repeated field must be an array"
            prop = prop["items"]
        if field.type == FieldDescriptor.TYPE_MESSAGE:
            if field.message_type.full_name == "google.protobuf.Timestamp":
                assert set(prop["properties"]) == {"sec", "nsec"}, where
            else:
                check_schema(prop, field.message_type, where)
        elif field.type in NUMBER:
            assert prop["type"] == "number", where
        elif field.type in INTEGER:
            assert prop["type"] == "integer", where
        elif field.type == FieldDescriptor.TYPE_STRING:
            assert prop["type"] == "string", where
        elif field.type == FieldDescriptor.TYPE_BYTES:
            assert prop == {"type": "string", "contentEncoding": "base64"}, where
        elif field.type == FieldDescriptor.TYPE_BOOL:
            assert prop["type"] == "boolean", where


def check_message(message: Any, desc: Descriptor, path: str) -> None:
    assert isinstance(message, dict), f"{path}: not an object"
    fields = {f.name: f for f in desc.fields}
    unknown = set(message) - set(fields) - EXTENSIONS.get(desc.full_name, set())
    assert not unknown, f"{path}: not fields of {desc.full_name}: {sorted(unknown)}"
    for name, value in message.items():
        if name not in fields:
            continue
        field, where = fields[name], f"{path}.{name}"
        values = value if _repeated(field) else [value]
        assert isinstance(values, list), where
        for v in values:
            if field.type == FieldDescriptor.TYPE_MESSAGE:
                if field.message_type.full_name == "google.protobuf.Timestamp":
                    assert set(v) == {"sec", "nsec"} and isinstance(v["sec"], int), where
                    assert isinstance(v["nsec"], int) and 0 <= v["nsec"] < 10**9, where
                else:
                    check_message(v, field.message_type, where)
            elif field.type in NUMBER:
                assert isinstance(v, int | float) and math.isfinite(v), where
            elif field.type == FieldDescriptor.TYPE_ENUM:
                assert v in {e.number for e in field.enum_type.values}, where
            elif field.type in INTEGER:
                assert isinstance(v, int), where
            elif field.type == FieldDescriptor.TYPE_STRING:
                assert isinstance(v, str), where
            elif field.type == FieldDescriptor.TYPE_BYTES:
                base64.b64decode(v, validate=True)


def test_the_log_uses_foxglove_schemas_for_images_transforms_poses_fixes_and_logs():
    assert set(FOXGLOVE_CHANNELS.values()) >= {
        "foxglove.CompressedImage", "foxglove.FrameTransform", "foxglove.PoseInFrame",
        "foxglove.LocationFix", "foxglove.Log"}


@pytest.mark.parametrize("channel", sorted(FOXGLOVE_CHANNELS))
def test_channel_schema_matches_foxglove(channel: str):
    name, schema = channels.SCHEMAS[channel]
    assert schema["title"] == name
    check_schema(schema, descriptor(name), channel)


def test_vehicle_pose_is_enu_world_and_flu_body():
    tf, pose = channels.vehicle_pose_messages(12.5, (1.0, 2.0, -3.0), 0.0)  # north, 3 m up
    assert tf["parent_frame_id"] == "world" and tf["child_frame_id"] == "base_link"
    assert tf["translation"] == {"x": 2.0, "y": 1.0, "z": 3.0}
    # heading north = +y in ENU: a yaw of +90 deg about z
    assert tf["rotation"]["z"] == pytest.approx(math.sqrt(0.5))
    assert tf["rotation"]["w"] == pytest.approx(math.sqrt(0.5))
    assert pose["pose"]["position"] == tf["translation"]
    assert tf["timestamp"] == {"sec": 12, "nsec": 500_000_000}
    _, east = channels.vehicle_pose_messages(0.0, (0, 0, 0), 90.0)  # heading east = +x
    assert east["pose"]["orientation"]["w"] == pytest.approx(1.0)


def test_location_fix_only_with_a_fix():
    assert channels.location_fix_message(0.0, math.nan, 8.5, 400.0) is None
    assert channels.location_fix_message(0.0, 95.0, 8.5, 400.0) is None
    fix = channels.location_fix_message(0.0, 47.39, 8.54, 488.0)
    assert fix is not None and fix["latitude"] == 47.39


def test_jpeg_frames_keep_their_original_bytes():
    import cv2

    ok, buf = cv2.imencode(".jpg", np.full((8, 8, 3), 90, np.uint8))
    assert ok
    jpeg = buf.tobytes()
    msg = channels.jpeg_image_message(1.0, jpeg, seq=4, t_capture_s=0.9)
    assert base64.b64decode(msg["data"]) == jpeg and msg["format"] == "jpeg"
    with pytest.raises(ValueError, match="not a JPEG"):
        channels.jpeg_image_message(1.0, b"\x89PNG")


def test_messages_written_to_a_log_match_foxglove(tmp_path: Path):
    import logging

    from mcap.reader import make_reader

    t_s = 1_800_000_000.25
    tf, pose = channels.vehicle_pose_messages(t_s, (4.0, -2.0, -10.0), 33.0)
    fix = channels.location_fix_message(t_s, 47.39, 8.54, 488.0)
    record = logging.LogRecord("companion.test", logging.WARNING, "x.py", 7, "hello %s",
                               ("there",), None)
    rec = FlightRecorder.open(tmp_path / "log", RecorderConfig(flush_interval_s=0.05))
    rec.log(channels.TRANSFORM, t_s, tf)
    rec.log(channels.POSE, t_s, pose)
    assert fix is not None
    rec.log(channels.LOCATION, t_s, fix)
    rec.log(channels.LOG, t_s, channels.log_record_message(record))
    rec.log_image(channels.IMAGE, t_s, np.zeros((36, 64, 3), np.uint8), seq=1, t_capture_s=t_s)
    rec.log_array(channels.EVIDENCE, t_s, np.zeros((36, 64), np.float32))
    rec.close()
    seen: dict[str, str] = {}
    for path in sorted((tmp_path / "log").glob("*.mcap")):
        with path.open("rb") as f:
            for schema, channel, message in make_reader(f).iter_messages():
                if schema is None or not schema.name.startswith("foxglove."):
                    continue
                assert schema.encoding == "jsonschema"
                check_schema(json.loads(schema.data), descriptor(schema.name), channel.topic)
                check_message(json.loads(message.data), descriptor(schema.name), channel.topic)
                seen[channel.topic] = schema.name
    assert seen == {
        channels.TRANSFORM: "foxglove.FrameTransform", channels.POSE: "foxglove.PoseInFrame",
        channels.LOCATION: "foxglove.LocationFix", channels.LOG: "foxglove.Log",
        channels.IMAGE: "foxglove.CompressedImage", channels.EVIDENCE: "foxglove.CompressedImage",
    }
    assert channels.log_level(logging.WARNING) == 3


def test_log_records_reach_the_log_channel_as_foxglove_log(tmp_path: Path):
    import logging

    from companion.recorder import read_log
    from companion.recorder.loghandler import FlightLogHandler

    rec = FlightRecorder.open(tmp_path / "log", RecorderConfig(flush_interval_s=0.05))
    logger = logging.getLogger("companion.test_log_handler")
    handler = FlightLogHandler(rec, level=logging.INFO)
    logger.addHandler(handler)
    try:
        logger.debug("not logged")
        logger.warning("camera %s: stalled", "rtp")
    finally:
        logger.removeHandler(handler)
        rec.close()
    logged = [m for ch, _, m in read_log(tmp_path / "log") if ch == channels.LOG]
    assert [(m["level"], m["message"], m["name"]) for m in logged] == [
        (3, "camera rtp: stalled", "companion.test_log_handler")]
    check_message(logged[0], descriptor("foxglove.Log"), channels.LOG)
