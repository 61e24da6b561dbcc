"""The flight recorder: MCAP logs that Foxglove opens, written crash-safely.

::

    rec = FlightRecorder.open(path, RecorderConfig(...))
    rec.log(channels.TELEMETRY, t_s, telemetry_message(...))
    rec.log_image(channels.IMAGE, t_s, frame.image_bgr, seq=frame.seq, t_capture_s=...)
    rec.log_array(channels.EVIDENCE, t_s, evidence)
    rec.close()
    for channel, t_s, message in read_log(path): ...
"""

from __future__ import annotations

from companion.recorder import channels
from companion.recorder.config import RecorderConfig
from companion.recorder.reader import (
    LogReadError,
    LogRecord,
    decode_array,
    decode_image,
    log_segments,
    read_log,
)
from companion.recorder.writer import (
    FlightRecorder,
    RecorderError,
    RecorderStats,
    recorder_status,
)

__all__ = [
    "FlightRecorder",
    "LogReadError",
    "LogRecord",
    "RecorderConfig",
    "RecorderError",
    "RecorderStats",
    "channels",
    "decode_array",
    "decode_image",
    "log_segments",
    "read_log",
    "recorder_status",
]
