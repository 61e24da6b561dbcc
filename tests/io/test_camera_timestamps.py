"""Capture times of the V4L2 (OpenCV) and picamera2 sources against a known injected delay.

No camera hardware here: the V4L2 driver is a stand-in ``cv2.VideoCapture`` whose
``CAP_PROP_POS_MSEC`` is a ``CLOCK_MONOTONIC`` buffer timestamp (what OpenCV's V4L2 backend
returns), and picamera2 is a stand-in module in ``sys.modules`` whose requests carry
``SensorTimestamp`` metadata (nanoseconds, ``CLOCK_BOOTTIME``).
"""

from __future__ import annotations

import sys
import threading
import time
import types
from typing import Any

import cv2
import numpy as np
import pytest

from companion.camera import CaptureTimeSource, open_camera
from companion.camera.timing import BOOTTIME_CLOCK
from companion.config import FreshnessConfig
from companion.errors import CameraOpenError
from companion.safety import Escalation, FreshnessMonitor

DELAY_S = 0.5
PERIOD_S = 1 / 100


def judged(t_capture_s: float) -> Escalation:
    return FreshnessMonitor(FreshnessConfig(deadline_s=0.3)).update(time.time(), t_capture_s, 0.0)


class FakeV4L2Capture:
    """A stand-in for ``cv2.VideoCapture(index, cv2.CAP_V4L2)``: frames every 10 ms, each with a
    driver buffer timestamp ``delay_s`` before the read, on ``clock`` ("monotonic", "realtime"
    or "bogus")."""

    delay_s = DELAY_S
    clock = "monotonic"
    backend = "V4L2"

    def __init__(self, index: Any, api: int | None = None, *args: Any) -> None:
        self._stamp_ms = 0.0
        self.props: dict[int, float] = {}

    def isOpened(self) -> bool:  # noqa: N802 - OpenCV's name
        return True

    def set(self, prop: int, value: float) -> bool:
        self.props[prop] = value
        return True

    def getBackendName(self) -> str:  # noqa: N802
        return self.backend

    def read(self) -> tuple[bool, np.ndarray]:
        time.sleep(PERIOD_S)
        if self.clock == "monotonic":
            self._stamp_ms = (time.monotonic() - self.delay_s) * 1000
        elif self.clock == "realtime":
            self._stamp_ms = (time.time() - self.delay_s) * 1000
        else:
            self._stamp_ms = 12345.0  # a driver clock we cannot map
        return True, np.zeros((48, 64, 3), np.uint8)

    def get(self, prop: int) -> float:
        return self._stamp_ms if prop == cv2.CAP_PROP_POS_MSEC else 0.0

    def release(self) -> None:
        pass


@pytest.fixture
def fake_v4l2(monkeypatch: pytest.MonkeyPatch) -> type[FakeV4L2Capture]:
    cls = type("Capture", (FakeV4L2Capture,), {})
    monkeypatch.setattr(cv2, "VideoCapture", cls)
    return cls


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


class FakeRequest:
    def __init__(self, image: np.ndarray, metadata: dict[str, Any]) -> None:
        self._image, self._metadata = image, metadata
        self.released = False

    def make_array(self, name: str) -> np.ndarray:
        assert name == "main"
        return self._image

    def get_metadata(self) -> dict[str, Any]:
        return self._metadata

    def release(self) -> None:
        self.released = True


class FakePicamera2:
    """The part of ``picamera2.Picamera2`` the source uses; frames every 10 ms whose exposure
    started ``delay_s`` before the request completed."""

    instances: list[FakePicamera2] = []
    delay_s = DELAY_S
    with_timestamp = True

    def __init__(self, camera_num: int = 0) -> None:
        self.camera_num = camera_num
        self.configured: dict[str, Any] | None = None
        self.started = self.closed = False
        self.requests: list[FakeRequest] = []
        self._lock = threading.Lock()
        type(self).instances.append(self)

    def create_video_configuration(self, **kw: Any) -> dict[str, Any]:
        return kw

    def configure(self, config: dict[str, Any]) -> None:
        self.configured = config

    def start(self) -> None:
        self.started = True

    def stop(self) -> None:
        self.started = False

    def close(self) -> None:
        self.closed = True

    def capture_request(self) -> FakeRequest:
        time.sleep(PERIOD_S)
        assert self.configured is not None
        width, height = self.configured["main"]["size"]
        metadata: dict[str, Any] = {"FrameDuration": 10000}
        if self.with_timestamp:
            stamp_s = time.clock_gettime(BOOTTIME_CLOCK) - self.delay_s
            metadata["SensorTimestamp"] = int(stamp_s * 1e9)
        request = FakeRequest(np.full((height, width, 3), 7, np.uint8), metadata)
        with self._lock:
            self.requests.append(request)
        return request


@pytest.fixture
def fake_picamera2(monkeypatch: pytest.MonkeyPatch) -> type[FakePicamera2]:
    cls = type("Picamera2", (FakePicamera2,), {"instances": []})
    module = types.ModuleType("picamera2")
    module.Picamera2 = cls  # type: ignore[attr-defined]
    monkeypatch.setitem(sys.modules, "picamera2", module)
    return cls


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
