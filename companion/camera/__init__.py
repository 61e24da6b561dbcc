"""Camera sources: V4L2 device, GStreamer, URL and file (OpenCV), MJPEG over HTTP, H.264 over
RTP/UDP and RTSP (PyAV), Raspberry Pi cameras (picamera2), log replay, and plugins registered
in the ``companion.camera`` entry-point group (see :mod:`companion.camera.registry`).

::

    source = open_camera(cfg)      # builds the source; does not connect
    await source.open()            # CameraOpenError if the camera cannot be reached
    frame = await source.recv()    # newest frame newer than the last one returned
    await source.close()           # idempotent

Sources are also async context managers (``async with open_camera(cfg) as source``).
How a source obtains its capture times: :func:`capture_time_source` (a
:class:`CaptureTimeSource`).
"""

from __future__ import annotations

import logging
from collections.abc import Mapping
from typing import Any

from companion.camera import registry
from companion.camera.base import CameraSource, CameraStats, LatestSlot
from companion.camera.config import (
    CAMERA_KINDS,
    CameraSourceConfig,
    DeviceCameraConfig,
    FileCameraConfig,
    GStreamerCameraConfig,
    LiveCameraConfig,
    MjpegCameraConfig,
    Picamera2CameraConfig,
    ReconnectConfig,
    ReplayCameraConfig,
    RtpCameraConfig,
    RtspCameraConfig,
    UrlCameraConfig,
)
from companion.camera.registry import (
    ENTRY_POINT_GROUP,
    CameraConfig,
    CameraPlugin,
    available_cameras,
    capture_time_source,
    parse_camera_config,
)
from companion.camera.timing import CaptureTimeSource
from companion.errors import CameraError

__all__ = [
    "CAMERA_KINDS",
    "ENTRY_POINT_GROUP",
    "CameraConfig",
    "CameraPlugin",
    "CameraSource",
    "CameraSourceConfig",
    "CameraStats",
    "CaptureTimeSource",
    "DeviceCameraConfig",
    "FileCameraConfig",
    "GStreamerCameraConfig",
    "LatestSlot",
    "LiveCameraConfig",
    "MjpegCameraConfig",
    "Picamera2CameraConfig",
    "ReconnectConfig",
    "ReplayCameraConfig",
    "RtpCameraConfig",
    "RtspCameraConfig",
    "UrlCameraConfig",
    "available_cameras",
    "capture_time_source",
    "open_camera",
    "parse_camera_config",
    "registry",
]

_log = logging.getLogger(__name__)


def open_camera(cfg: CameraSourceConfig | Mapping[str, Any]) -> CameraSource:
    """Build the source for ``cfg`` (a parsed config or a mapping with ``kind``); not yet
    connected: call ``await source.open()``. Logs how the kind obtains its capture times."""
    config = parse_camera_config(cfg)
    cameras = available_cameras()
    plugin = cameras.get(config.kind)
    if plugin is None:  # a config object of a plugin that is no longer installed
        raise CameraError(
            f"camera kind {config.kind!r} is not available; available: {', '.join(cameras)}"
        )
    source = plugin.factory(config)
    method = capture_time_source(source, config)
    _log.info("camera %s: capture times from %s", getattr(source, "name", config.kind),
              method.description if method is not None else "an unknown clock")
    return source
