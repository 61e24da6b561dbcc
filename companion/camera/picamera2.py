"""A Raspberry Pi camera module through picamera2 (libcamera).

``picamera2`` is imported only when this source opens (it is a system package on Raspberry Pi
OS: ``sudo apt install python3-picamera2``, and a venv created with
``--system-site-packages``). A capture thread takes completed requests
(``capture_request()``), copies the main stream (``RGB888``, which is B, G, R in memory: OpenCV's
order) and releases the request at once, so libcamera never runs out of buffers.

Capture time: the request's ``SensorTimestamp`` metadata, the start of exposure of the first
row in nanoseconds of ``CLOCK_BOOTTIME``, mapped to the wall clock (``SENSOR``). A request
without it (or with a stamp that cannot be a real frame's) falls back to the time the request
was taken (``ARRIVAL``), with one warning.
"""

from __future__ import annotations

import importlib
import logging
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from companion.camera.config import Picamera2CameraConfig
from companion.camera.threaded import ThreadedSource, fit_size
from companion.camera.timing import (
    BOOTTIME_CLOCK,
    CaptureTimeSource,
    monotonic_to_wall_s,
    plausible_age_s,
)
from companion.errors import CameraError, CameraOpenError
from companion.types import Frame

_log = logging.getLogger(__name__)

DEFAULT_SIZE = (640, 480)
MAX_SENSOR_AGE_S = 10.0
PICAMERA2_MISSING = (
    "picamera2 is not importable ({error}); on Raspberry Pi OS: `sudo apt install "
    "python3-picamera2` and a venv created with --system-site-packages (it cannot be installed "
    "from PyPI elsewhere)"
)


class Picamera2Source(ThreadedSource):
    """A Pi camera module (see the module docstring)."""

    def __init__(self, cfg: Picamera2CameraConfig) -> None:
        super().__init__(f"picamera2 {cfg.camera_index}", cfg.stall_timeout_s, cfg.open_timeout_s)
        self.config = cfg
        self._camera: Any = None
        self._seq = -1
        self._warned = False
        self.capture_time_source = CaptureTimeSource.SENSOR

    @property
    def size(self) -> tuple[int, int]:
        """The (width, height) requested from libcamera."""
        return self.config.expected_size or DEFAULT_SIZE

    def _start_blocking(self) -> None:
        try:
            module = importlib.import_module("picamera2")
        except ImportError as exc:
            raise CameraOpenError(
                f"camera {self.name}: " + PICAMERA2_MISSING.format(error=exc)
            ) from None
        cfg = self.config
        try:
            camera = module.Picamera2(camera_num=cfg.camera_index)
        except Exception as exc:  # libcamera raises IndexError/RuntimeError for a missing camera
            raise CameraOpenError(
                f"camera {self.name}: picamera2 could not open camera {cfg.camera_index}: {exc}; "
                "check `rpicam-hello --list-cameras` and the ribbon cable"
            ) from None
        try:
            controls: dict[str, Any] = {}
            if cfg.fps_hz:
                period_us = round(1e6 / cfg.fps_hz)
                controls["FrameDurationLimits"] = (period_us, period_us)
            config = camera.create_video_configuration(
                main={"size": self.size, "format": "RGB888"},
                buffer_count=cfg.buffer_count,
                controls=controls,
                queue=False,  # never hand out a frame captured before the request was made
            )
            camera.configure(config)
            camera.start()
        except Exception as exc:
            camera.close()
            raise CameraOpenError(
                f"camera {self.name}: picamera2 could not start {self.size[0]} x "
                f"{self.size[1]} RGB888: {exc}"
            ) from None
        if self._stop.is_set():
            camera.close()
            return
        self._camera = camera

    def _release_blocking(self) -> None:
        camera, self._camera = self._camera, None
        if camera is not None:
            try:
                camera.stop()
            finally:
                camera.close()

    def _produce(self, emit: Callable[[Frame], None], emit_wait: Callable[[Frame], bool]) -> None:
        camera = self._camera
        if camera is None:
            return
        while not self._stop.is_set():
            try:
                request = camera.capture_request()
            except Exception as exc:
                raise CameraError(f"camera {self.name}: capture failed: {exc}") from None
            try:
                t_taken_s = time.time()
                image = np.array(request.make_array("main"), copy=True)
                metadata = request.get_metadata() or {}
            finally:
                request.release()
            if image.ndim != 3 or image.shape[2] < 3:
                self._decode_failures += 1
                continue
            self._seq += 1
            t_capture_s = self._capture_time(metadata, t_taken_s)
            emit(Frame(self._seq, t_capture_s,
                       fit_size(np.ascontiguousarray(image[..., :3]), self.config.expected_size)))

    def _capture_time(self, metadata: dict[str, Any], t_taken_s: float) -> float:
        stamp_ns = metadata.get("SensorTimestamp")
        if isinstance(stamp_ns, int) and stamp_ns > 0:
            t_s = monotonic_to_wall_s(stamp_ns / 1e9, BOOTTIME_CLOCK)
            if plausible_age_s(t_taken_s - t_s, MAX_SENSOR_AGE_S):
                self._set_method(CaptureTimeSource.SENSOR)
                return t_s
        if not self._warned:
            self._warned = True
            _log.warning("camera %s: no usable SensorTimestamp (%r); using the time the frame "
                         "was taken, which hides latency in libcamera", self.name, stamp_ns)
        self._set_method(CaptureTimeSource.ARRIVAL)
        return t_taken_s

    def _set_method(self, method: CaptureTimeSource) -> None:
        if method is not self.capture_time_source:
            _log.info("camera %s: capture times now from %s", self.name, method.description)
            self.capture_time_source = method
