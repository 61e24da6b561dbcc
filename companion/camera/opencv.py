"""OpenCV capture: a V4L2 device, a GStreamer pipeline, an RTSP/HTTP URL (FFmpeg) or a video file.

``cv2.VideoCapture.read`` blocks, so a capture thread reads continuously and keeps only the
newest frame. A live source that fails (read error, end of a network stream) is released and
reopened with bounded exponential back-off; a file ends with ``EndOfStream`` (or loops).

Capture times (``capture_time_source``): a V4L2 device gives the driver's buffer timestamp.
OpenCV's V4L2 backend returns it as ``CAP_PROP_POS_MSEC`` (``1000 * tv_sec + tv_usec / 1000`` of
the dequeued ``v4l2_buffer``'s timestamp, 0 before the first frame), which drivers take from
``CLOCK_MONOTONIC`` (``V4L2_BUF_FLAG_TIMESTAMP_MONOTONIC``); it is mapped to the wall clock at
once. A stamp that cannot be a real frame's (in the future, over ``MAX_DRIVER_AGE_S`` old: a driver
on another clock) falls back to the read time, with one warning. Everything else (GStreamer,
URL, file) uses the time of the read: latency buffered upstream is not visible.
"""

from __future__ import annotations

import logging
import os
import sys
import time
from collections.abc import Callable
from functools import cache
from pathlib import Path

import cv2
import numpy as np

from companion.camera.config import (
    DeviceCameraConfig,
    FileCameraConfig,
    GStreamerCameraConfig,
    UrlCameraConfig,
)
from companion.camera.threaded import ThreadedSource, fit_size
from companion.camera.timing import CaptureTimeSource, monotonic_to_wall_s, plausible_age_s
from companion.errors import CameraError, CameraOpenError
from companion.types import Frame

OpenCVConfig = DeviceCameraConfig | GStreamerCameraConfig | UrlCameraConfig | FileCameraConfig

DEFAULT_FILE_FPS_HZ = 30.0
MAX_DRIVER_AGE_S = 10.0

_log = logging.getLogger(__name__)


@cache
def opencv_backend_status() -> dict[str, bool]:
    """Which video I/O backends this OpenCV build has (``GStreamer``, ``FFMPEG``, ``V4L/V4L2``),
    from ``cv2.getBuildInformation()``."""
    status: dict[str, bool] = {}
    in_video_io = False
    for line in cv2.getBuildInformation().splitlines():
        stripped = line.strip()
        if stripped.startswith("Video I/O:"):
            in_video_io = True
            continue
        if in_video_io:
            if not line.startswith("    ") and stripped:
                break
            if ":" in stripped:
                key, _, value = stripped.partition(":")
                status[key.strip()] = value.strip().upper().startswith("YES")
    return status


def gstreamer_available() -> bool:
    """True if this OpenCV was built with GStreamer support."""
    return opencv_backend_status().get("GStreamer", False)


GSTREAMER_MISSING = (
    "OpenCV {version} (from {path}) was built without GStreamer; the PyPI opencv-python wheels "
    "never include it. Use a system OpenCV built with GStreamer (e.g. Debian/Raspberry Pi OS: "
    "`apt install python3-opencv gstreamer1.0-plugins-good gstreamer1.0-libcamera` and a venv "
    "created with --system-site-packages, without opencv-python-headless), or use camera kind "
    "'device' (V4L2) or 'url' (FFmpeg) instead."
)


def _describe(cfg: OpenCVConfig) -> str:
    if isinstance(cfg, DeviceCameraConfig):
        return f"device {cfg.device}"
    if isinstance(cfg, GStreamerCameraConfig):
        return f"gstreamer '{cfg.pipeline}'"
    if isinstance(cfg, UrlCameraConfig):
        return f"url {cfg.url}"
    return f"file {cfg.path}"


class OpenCVSource(ThreadedSource):
    """A camera read with ``cv2.VideoCapture`` in a capture thread (see module docstring)."""

    def __init__(self, cfg: OpenCVConfig) -> None:
        open_timeout_s = getattr(cfg, "open_timeout_s", 10.0)
        super().__init__(_describe(cfg), cfg.stall_timeout_s, open_timeout_s)
        self.config = cfg
        self._cap: cv2.VideoCapture | None = None
        self._seq = -1
        self._driver_times = isinstance(cfg, DeviceCameraConfig) and cfg.capture_time == "driver"
        self._warned_clock = False
        self.capture_time_source = (
            CaptureTimeSource.DRIVER if self._driver_times else CaptureTimeSource.ARRIVAL
        )

    # -- opening -------------------------------------------------------------------------------

    def _make_capture(self) -> cv2.VideoCapture:
        cfg = self.config
        if isinstance(cfg, DeviceCameraConfig):
            api = cv2.CAP_V4L2 if sys.platform.startswith("linux") else cv2.CAP_ANY
            cap = cv2.VideoCapture(cfg.device, api)
            if cap.isOpened():
                if cfg.fourcc:
                    cap.set(cv2.CAP_PROP_FOURCC, cv2.VideoWriter.fourcc(*cfg.fourcc))
                if cfg.width_px and cfg.height_px:
                    cap.set(cv2.CAP_PROP_FRAME_WIDTH, cfg.width_px)
                    cap.set(cv2.CAP_PROP_FRAME_HEIGHT, cfg.height_px)
                if cfg.fps_hz:
                    cap.set(cv2.CAP_PROP_FPS, cfg.fps_hz)
                cap.set(cv2.CAP_PROP_BUFFERSIZE, 1)  # the newest frame, not a driver queue
            return cap
        if isinstance(cfg, GStreamerCameraConfig):
            return cv2.VideoCapture(cfg.pipeline, cv2.CAP_GSTREAMER)
        if isinstance(cfg, UrlCameraConfig):
            ms = int(cfg.open_timeout_s * 1000)
            read_ms = int(max(cfg.stall_timeout_s, 0.5) * 1000)
            params = [cv2.CAP_PROP_OPEN_TIMEOUT_MSEC, ms, cv2.CAP_PROP_READ_TIMEOUT_MSEC, read_ms]
            return cv2.VideoCapture(cfg.url, cv2.CAP_FFMPEG, params)
        return cv2.VideoCapture(cfg.path, cv2.CAP_FFMPEG)

    def _start_blocking(self) -> None:
        cfg = self.config
        if isinstance(cfg, GStreamerCameraConfig) and not gstreamer_available():
            raise CameraOpenError(
                f"camera {self.name}: "
                + GSTREAMER_MISSING.format(version=cv2.__version__, path=cv2.__file__)
            )
        if isinstance(cfg, FileCameraConfig) and not Path(cfg.path).is_file():
            raise CameraOpenError(f"camera {self.name}: no such video file")
        device = getattr(cfg, "device", None)
        if isinstance(device, str) and not os.path.exists(device):
            raise CameraOpenError(f"camera {self.name}: no such device node")
        cap = self._make_capture()
        if not cap.isOpened():
            cap.release()
            raise CameraOpenError(f"camera {self.name}: {self._open_hint()}")
        if self._stop.is_set():  # open() gave up waiting, or close() ran meanwhile
            cap.release()
            return
        self._cap = cap

    def _open_hint(self) -> str:
        cfg = self.config
        if isinstance(cfg, DeviceCameraConfig):
            return ("OpenCV could not open it (V4L2); check `v4l2-ctl --list-devices`, that the "
                    "user is in the 'video' group and no other process holds the camera")
        if isinstance(cfg, UrlCameraConfig):
            return "OpenCV/FFmpeg could not open the stream; check the URL and that it is serving"
        if isinstance(cfg, GStreamerCameraConfig):
            return "the GStreamer pipeline did not start; test it with gst-launch-1.0"
        return "OpenCV/FFmpeg could not decode this file"

    def _release_blocking(self) -> None:
        cap, self._cap = self._cap, None
        if cap is not None:
            cap.release()

    # -- capture thread ------------------------------------------------------------------------

    def _next_frame(self, image: np.ndarray, t_capture_s: float | None = None) -> Frame:
        self._seq += 1
        t_s = time.time() if t_capture_s is None else t_capture_s
        return Frame(self._seq, t_s, fit_size(image, self.config.expected_size))

    def _driver_time_s(self, cap: cv2.VideoCapture, t_read_s: float) -> float:
        """The frame just read's capture time: the V4L2 buffer timestamp on the wall clock, or
        ``t_read_s`` when the driver gives none we can trust (see the module docstring)."""
        if not self._driver_times:
            return t_read_s
        stamp_s = cap.get(cv2.CAP_PROP_POS_MSEC) / 1000.0
        backend = cap.getBackendName()
        if backend == "V4L2" and stamp_s > 0:
            t_s = monotonic_to_wall_s(stamp_s)
            if plausible_age_s(t_read_s - t_s, MAX_DRIVER_AGE_S):
                self._set_method(CaptureTimeSource.DRIVER)
                return t_s
            if plausible_age_s(t_read_s - stamp_s, MAX_DRIVER_AGE_S):  # a CLOCK_REALTIME driver
                self._set_method(CaptureTimeSource.DRIVER)
                return stamp_s
        if not self._warned_clock:
            self._warned_clock = True
            _log.warning(
                "camera %s: no usable driver timestamp (backend %s, stamp %.3f s); using the "
                "read time, which hides latency in the driver", self.name, backend, stamp_s)
        self._set_method(CaptureTimeSource.ARRIVAL)
        return t_read_s

    def _set_method(self, method: CaptureTimeSource) -> None:
        if method is not self.capture_time_source:
            _log.info("camera %s: capture times now from %s", self.name, method.description)
            self.capture_time_source = method

    def _produce(self, emit: Callable[[Frame], None], emit_wait: Callable[[Frame], bool]) -> None:
        if isinstance(self.config, FileCameraConfig):
            self._produce_file(self.config, emit, emit_wait)
        else:
            self._produce_live(emit)

    def _produce_file(self, cfg: FileCameraConfig, emit: Callable[[Frame], None],
                      emit_wait: Callable[[Frame], bool]) -> None:
        cap = self._cap
        if cap is None:
            raise RuntimeError("_produce_file: expected cap is not None")
        fps = cfg.fps_hz or cap.get(cv2.CAP_PROP_FPS) or DEFAULT_FILE_FPS_HZ
        period_s = 1.0 / fps
        t_next = time.monotonic()
        read_since_rewind = False
        while not self._stop.is_set():
            ok, image = cap.read()
            if not ok:
                if cfg.loop and read_since_rewind:  # (a file that cannot rewind just ends)
                    cap.set(cv2.CAP_PROP_POS_FRAMES, 0)
                    read_since_rewind = False
                    continue
                return
            read_since_rewind = True
            if cfg.pace == "fast":
                if not emit_wait(self._next_frame(image)):
                    return
                continue
            if self._sleep(t_next - time.monotonic()):
                return
            t_next = max(t_next + period_s, time.monotonic() - period_s)
            emit(self._next_frame(image))

    def _produce_live(self, emit: Callable[[Frame], None]) -> None:
        cfg = self.config
        reconnect = cfg.reconnect  # type: ignore[union-attr]
        while not self._stop.is_set():
            cap = self._cap
            ok, image = (False, None) if cap is None else cap.read()
            if ok and image is not None and cap is not None:
                t_read_s = time.time()
                emit(self._next_frame(image, self._driver_time_s(cap, t_read_s)))
                continue
            self._release_blocking()
            attempt = 0
            while not self._stop.is_set():
                if reconnect.max_attempts is not None and attempt >= reconnect.max_attempts:
                    raise CameraError(
                        f"camera {self.name}: lost, and {attempt} reconnection attempts failed "
                        "(reconnect.max_attempts); giving up"
                    )
                if self._sleep(reconnect.delay_s(attempt)):
                    return
                attempt += 1
                try:
                    self._start_blocking()
                except CameraOpenError:
                    continue
                self._reconnects += 1
                break
