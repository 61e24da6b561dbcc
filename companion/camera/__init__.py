"""Camera sources: OpenCV capture (V4L2 device, GStreamer, URL, file), MJPEG over HTTP, log replay.

::

    source = open_camera(cfg)      # builds the source; does not connect
    await source.open()            # CameraOpenError if the camera cannot be reached
    frame = await source.recv()    # newest frame newer than the last one returned
    await source.close()           # idempotent

Sources are also async context managers (``async with open_camera(cfg) as source``).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from companion.camera.base import CameraSource, CameraStats, LatestSlot
from companion.camera.config import (
    CAMERA_KINDS,
    CameraConfig,
    DeviceCameraConfig,
    FileCameraConfig,
    GStreamerCameraConfig,
    MjpegCameraConfig,
    ReconnectConfig,
    ReplayCameraConfig,
    UrlCameraConfig,
    parse_camera_config,
)

__all__ = [
    "CAMERA_KINDS",
    "CameraConfig",
    "CameraSource",
    "CameraStats",
    "DeviceCameraConfig",
    "FileCameraConfig",
    "GStreamerCameraConfig",
    "LatestSlot",
    "MjpegCameraConfig",
    "ReconnectConfig",
    "ReplayCameraConfig",
    "UrlCameraConfig",
    "open_camera",
    "parse_camera_config",
]


def open_camera(cfg: CameraConfig | Mapping[str, Any]) -> CameraSource:
    """Build the source for ``cfg`` (a parsed config or a mapping with ``kind``); not yet
    connected: call ``await source.open()``."""
    if isinstance(cfg, Mapping):
        cfg = parse_camera_config(cfg)
    if isinstance(cfg, MjpegCameraConfig):
        from companion.camera.mjpeg import MjpegHttpSource

        return MjpegHttpSource(cfg)
    if isinstance(cfg, ReplayCameraConfig):
        from companion.camera.replay import ReplaySource

        return ReplaySource(cfg)
    from companion.camera.opencv import OpenCVSource

    return OpenCVSource(cfg)
