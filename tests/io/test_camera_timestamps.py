"""Capture times of the V4L2 (OpenCV) and picamera2 sources against a known injected delay.

No camera hardware here: stand-ins from :mod:`tests.io.camera_fakes` (a V4L2
``cv2.VideoCapture`` with ``CLOCK_MONOTONIC`` buffer timestamps, a ``picamera2`` module in
``sys.modules`` with ``SensorTimestamp`` metadata).
"""

from __future__ import annotations

import sys
import time
from typing import Any

import pytest

from companion.camera import CaptureTimeSource, open_camera
from companion.config import FreshnessConfig
from companion.errors import CameraOpenError
from companion.flight import Escalation, FreshnessMonitor
from tests.io.camera_fakes import DELAY_S


def judged(t_capture_s: float) -> Escalation:
    return FreshnessMonitor(FreshnessConfig(deadline_s=0.3)).update(time.time(), t_capture_s, 0.0)


async def device_frame(**cfg: Any) -> tuple[float, float, CaptureTimeSource]:
    async with open_camera({"kind": "device", "device": 0, "stall_timeout_s": 5.0,
                            **cfg}) as source:
        await source.recv()
        frame = await source.recv()
        return frame.t_capture_s, time.time(), source.capture_time_source


async def test_v4l2_buffer_timestamp_is_the_capture_time(fake_v4l2):
    t_capture_s, now, method = await device_frame()
    assert method is CaptureTimeSource.DRIVER
    assert DELAY_S <= now - t_capture_s < DELAY_S + 1.0
    assert judged(t_capture_s) is Escalation.ZERO_VELOCITY


async def test_v4l2_driver_on_the_realtime_clock_is_understood(fake_v4l2):
    fake_v4l2.clock = "realtime"
    t_capture_s, now, method = await device_frame()
    assert method is CaptureTimeSource.DRIVER
    assert DELAY_S <= now - t_capture_s < DELAY_S + 1.0


async def test_v4l2_unusable_stamps_fall_back_to_the_read_time_and_say_so(fake_v4l2, caplog):
    fake_v4l2.clock = "bogus"
    t_capture_s, now, method = await device_frame()
    assert method is CaptureTimeSource.ARRIVAL
    assert 0 <= now - t_capture_s < DELAY_S
    assert "no usable driver timestamp" in caplog.text


async def test_v4l2_capture_time_arrival_is_the_read_time(fake_v4l2):
    t_capture_s, now, method = await device_frame(capture_time="arrival")
    assert method is CaptureTimeSource.ARRIVAL
    assert 0 <= now - t_capture_s < DELAY_S
    assert judged(t_capture_s) is Escalation.FRESH


# -- picamera2 ---------------------------------------------------------------------------------


async def test_picamera2_sensor_timestamp_is_the_capture_time(fake_picamera2):
    async with open_camera({"kind": "picamera2", "width_px": 64, "height_px": 48, "fps_hz": 30,
                            "stall_timeout_s": 5.0}) as source:
        await source.recv()
        frame = await source.recv()
        now = time.time()
        assert source.capture_time_source is CaptureTimeSource.SENSOR
    camera = fake_picamera2.instances[0]
    assert camera.configured is not None
    assert camera.configured["main"] == {"size": (64, 48), "format": "RGB888"}
    assert camera.configured["controls"]["FrameDurationLimits"] == (33333, 33333)
    assert camera.closed
    assert all(r.released for r in camera.requests)  # libcamera gets every buffer back
    assert frame.image_bgr.shape == (48, 64, 3)
    assert DELAY_S <= now - frame.t_capture_s < DELAY_S + 1.0
    assert judged(frame.t_capture_s) is Escalation.ZERO_VELOCITY


async def test_picamera2_without_sensor_timestamp_falls_back_and_says_so(fake_picamera2, caplog):
    fake_picamera2.with_timestamp = False
    async with open_camera({"kind": "picamera2", "stall_timeout_s": 5.0}) as source:
        frame = await source.recv()
        assert source.capture_time_source is CaptureTimeSource.ARRIVAL
    assert frame.image_bgr.shape == (480, 640, 3)
    assert "no usable SensorTimestamp" in caplog.text


async def test_picamera2_missing_says_how_to_install(monkeypatch: pytest.MonkeyPatch):
    monkeypatch.setitem(sys.modules, "picamera2", None)  # import fails
    source = open_camera({"kind": "picamera2"})
    with pytest.raises(CameraOpenError, match="picamera2 0.*apt install python3-picamera2"):
        await source.open()
    await source.close()


def test_picamera2_is_imported_only_when_a_picamera2_source_opens():
    assert "picamera2" not in sys.modules  # (a Pi would have it installed, but not imported)
    source = open_camera({"kind": "picamera2"})
    assert "picamera2" not in sys.modules
    assert source.capture_time_source is CaptureTimeSource.SENSOR
