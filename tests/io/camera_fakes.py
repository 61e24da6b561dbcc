"""Stand-ins for camera hardware in unit tests: a V4L2 ``cv2.VideoCapture`` and the
``picamera2`` module (installed with the fixtures ``fake_v4l2`` / ``fake_picamera2``); and
:func:`free_udp_port_pair` for RTP receivers.

The V4L2 stand-in's ``CAP_PROP_POS_MSEC`` is a ``CLOCK_MONOTONIC`` buffer timestamp (what
OpenCV's V4L2 backend returns); picamera2's requests carry ``SensorTimestamp`` metadata
(nanoseconds, ``CLOCK_BOOTTIME``). Both produce a frame every ``PERIOD_S``, captured
``delay_s`` before it is read.
"""

from __future__ import annotations

import contextlib
import socket
import sys
import threading
import time
import types
from typing import Any

import cv2
import numpy as np
import pytest

from companion.camera.timing import BOOTTIME_CLOCK

DELAY_S = 0.5
PERIOD_S = 1 / 100


def free_udp_port_pair() -> int:
    """An even-odd pair of free UDP ports on loopback (RTP, RTCP); free when returned."""
    for _ in range(50):
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as a, \
                socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as b:
            a.bind(("127.0.0.1", 0))
            port = a.getsockname()[1]
            if port < 65535:
                with contextlib.suppress(OSError):
                    b.bind(("127.0.0.1", port + 1))
                    return port
    raise RuntimeError("no free UDP port pair")


class FakeV4L2Capture:
    """A stand-in for ``cv2.VideoCapture(index, cv2.CAP_V4L2)``: frames every 10 ms, each with a
    driver buffer timestamp ``delay_s`` before the read, on ``clock`` ("monotonic", "realtime"
    or "bogus")."""

    delay_s = DELAY_S
    clock = "monotonic"
    backend = "V4L2"
    width_px, height_px = 128, 72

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
        return True, np.zeros((self.height_px, self.width_px, 3), np.uint8)

    def get(self, prop: int) -> float:
        return self._stamp_ms if prop == cv2.CAP_PROP_POS_MSEC else 0.0

    def release(self) -> None:
        pass


@pytest.fixture
def fake_v4l2(monkeypatch: pytest.MonkeyPatch) -> type[FakeV4L2Capture]:
    cls = type("Capture", (FakeV4L2Capture,), {})
    monkeypatch.setattr(cv2, "VideoCapture", cls)
    return cls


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
        if camera_num > 0:
            raise IndexError("list index out of range")  # what picamera2 raises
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


