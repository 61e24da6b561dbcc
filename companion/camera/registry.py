"""Camera source discovery through the entry-point group ``companion.camera``.

A third-party package registers a camera kind in its ``pyproject.toml``::

    [project.entry-points."companion.camera"]
    thermal = "my_pkg.thermal:PLUGIN"

where ``PLUGIN = CameraPlugin(name="thermal", config_type=ThermalConfig, factory=ThermalSource,
capture_time=CaptureTimeSource.DRIVER)``; ``ThermalConfig`` subclasses
:class:`~companion.camera.config.CameraSourceConfig` (or ``LiveCameraConfig``) with
``kind: Literal["thermal"] = "thermal"``, and ``factory(config)`` returns a
:class:`~companion.camera.base.CameraSource` (not yet open). The built-in kinds are registered
the same way in our own pyproject.toml and are always available from a source tree that was not
installed. A plugin that fails to load is skipped (logged) and can never replace a built-in.

The registry also owns parsing: :data:`CameraConfig` (a field type for larger models) and
:func:`parse_camera_config` send built-in kinds through a discriminated union and other kinds
to their plugin. Imports run one way: registry -> config models, timing, and (lazily) the
sources; none of those imports the registry.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from importlib.metadata import entry_points
from typing import Annotated, Any

from pydantic import Field, TypeAdapter, ValidatorFunctionWrapHandler, WrapValidator
from pydantic_core import PydanticCustomError

from companion.camera.base import CameraSource
from companion.camera.config import (
    CAMERA_KINDS,
    CameraSourceConfig,
    DeviceCameraConfig,
    FileCameraConfig,
    GStreamerCameraConfig,
    MjpegCameraConfig,
    Picamera2CameraConfig,
    ReplayCameraConfig,
    RtpCameraConfig,
    RtspCameraConfig,
    UrlCameraConfig,
)
from companion.camera.timing import CaptureTimeSource

ENTRY_POINT_GROUP = "companion.camera"

_log = logging.getLogger(__name__)


@dataclass(frozen=True, slots=True)
class CameraPlugin:
    """A registered camera kind: its name, config model, constructor, and how its capture times
    are obtained (a source may refine that per frame through a ``capture_time_source``
    attribute, e.g. RTP before and after the first RTCP sender report)."""

    name: str
    config_type: type[CameraSourceConfig]
    factory: Callable[[Any], CameraSource]
    capture_time: CaptureTimeSource
    summary: str = ""


def _opencv(cfg: Any) -> CameraSource:
    from companion.camera.opencv import OpenCVSource

    return OpenCVSource(cfg)


def _mjpeg(cfg: Any) -> CameraSource:
    from companion.camera.mjpeg import MjpegHttpSource

    return MjpegHttpSource(cfg)


def _replay(cfg: Any) -> CameraSource:
    from companion.camera.replay import ReplaySource

    return ReplaySource(cfg)


def _rtp(cfg: Any) -> CameraSource:
    from companion.camera.rtp import RtpH264Source

    return RtpH264Source(cfg)


def _rtsp(cfg: Any) -> CameraSource:
    from companion.camera.rtsp import RtspSource

    return RtspSource(cfg)


def _picamera2(cfg: Any) -> CameraSource:
    from companion.camera.picamera2 import Picamera2Source

    return Picamera2Source(cfg)


DEVICE = CameraPlugin("device", DeviceCameraConfig, _opencv, CaptureTimeSource.DRIVER,
                      "V4L2 camera (OpenCV), driver buffer timestamps")
GSTREAMER = CameraPlugin("gstreamer", GStreamerCameraConfig, _opencv, CaptureTimeSource.ARRIVAL,
                         "GStreamer pipeline (OpenCV built with GStreamer)")
URL = CameraPlugin("url", UrlCameraConfig, _opencv, CaptureTimeSource.ARRIVAL,
                   "any stream OpenCV's FFmpeg backend opens")
MJPEG = CameraPlugin("mjpeg", MjpegCameraConfig, _mjpeg, CaptureTimeSource.SENDER,
                     "MJPEG over HTTP (X-Capture-Time header; arrival time without it)")
FILE = CameraPlugin("file", FileCameraConfig, _opencv, CaptureTimeSource.ARRIVAL,
                    "video file")
REPLAY = CameraPlugin("replay", ReplayCameraConfig, _replay, CaptureTimeSource.RECORDED,
                      "frames from a flight log")
RTP = CameraPlugin("rtp", RtpCameraConfig, _rtp, CaptureTimeSource.RTCP,
                   "H.264 over RTP/UDP (PyAV), RTCP sender-report times")
RTSP = CameraPlugin("rtsp", RtspCameraConfig, _rtsp, CaptureTimeSource.RTCP,
                    "RTSP (PyAV, low-latency options)")
PICAMERA2 = CameraPlugin("picamera2", Picamera2CameraConfig, _picamera2, CaptureTimeSource.SENSOR,
                         "Raspberry Pi camera (picamera2), sensor timestamps")

_BUILTINS: tuple[CameraPlugin, ...] = (
    DEVICE, GSTREAMER, URL, MJPEG, FILE, REPLAY, RTP, RTSP, PICAMERA2,
)
if tuple(p.name for p in _BUILTINS) != CAMERA_KINDS:  # pragma: no cover - a programming error
    raise RuntimeError("camera registry: the built-in plugins do not match CAMERA_KINDS")


def available_cameras() -> dict[str, CameraPlugin]:
    """Every camera kind that can be used: built-ins (in their documented order), then loadable
    entry points, by name."""
    cameras = {p.name: p for p in _BUILTINS}
    for ep in entry_points(group=ENTRY_POINT_GROUP):
        if ep.name in cameras:
            continue  # built-ins (also listed by our own installed metadata) always win
        try:
            plugin = ep.load()
        except Exception as exc:  # a broken plugin must not break the product
            _log.warning("camera plugin %r (%s) failed to load: %s", ep.name, ep.value, exc)
            continue
        if not isinstance(plugin, CameraPlugin) or plugin.name != ep.name:
            _log.warning("camera plugin %r (%s) is not a CameraPlugin named %r; skipped",
                         ep.name, ep.value, ep.name)
            continue
        if not (isinstance(plugin.config_type, type)
                and issubclass(plugin.config_type, CameraSourceConfig)):
            _log.warning("camera plugin %r: config_type is not a CameraSourceConfig; skipped",
                         ep.name)
            continue
        cameras[ep.name] = plugin
    return cameras


def camera_config_models() -> dict[str, type[CameraSourceConfig]]:
    """The config model of every available kind, by kind."""
    return {name: p.config_type for name, p in available_cameras().items()}


def capture_time_source(
    source: object, cfg: CameraSourceConfig | None = None
) -> CaptureTimeSource | None:
    """How ``source``'s capture times are obtained: its own ``capture_time_source`` attribute
    when it has one (it may change while streaming: RTP before and after the first RTCP sender
    report), else what its config and kind's plugin declare; None if unknown."""
    own = getattr(source, "capture_time_source", None)
    if isinstance(own, CaptureTimeSource):
        return own
    if cfg is None:
        return None
    if getattr(cfg, "capture_time", None) == "arrival":
        return CaptureTimeSource.ARRIVAL
    if isinstance(cfg, ReplayCameraConfig) and cfg.restamp:
        return CaptureTimeSource.DELIVERY
    plugin = available_cameras().get(str(getattr(cfg, "kind", "")))
    return None if plugin is None else plugin.capture_time


def _dispatch(data: Any, handler: ValidatorFunctionWrapHandler) -> Any:
    """Built-in kinds go through the discriminated union (precise error paths); other kinds
    through the ``companion.camera`` entry points."""
    if isinstance(data, CameraSourceConfig):
        return data
    if isinstance(data, Mapping) and "kind" in data and data["kind"] not in CAMERA_KINDS:
        cameras = available_cameras()
        kind = data["kind"]
        if kind not in cameras:
            raise PydanticCustomError(
                "camera_kind",
                "unknown camera kind {kind}; available: {available}",
                {"kind": repr(kind), "available": ", ".join(repr(k) for k in cameras)},
            )
        model = cameras[kind].config_type
        unknown = sorted(str(k) for k in data if k not in model.model_fields)
        if unknown and model.model_config.get("extra") == "forbid":
            raise PydanticCustomError(
                "camera_unknown_key",
                "unknown key(s) {unknown} for camera kind {kind}; allowed keys here: {allowed}",
                {"unknown": ", ".join(unknown), "kind": repr(kind),
                 "allowed": ", ".join(sorted(model.model_fields))},
            )
        return model.model_validate(dict(data))
    return handler(data)


CameraConfig = Annotated[
    DeviceCameraConfig
    | GStreamerCameraConfig
    | UrlCameraConfig
    | MjpegCameraConfig
    | FileCameraConfig
    | ReplayCameraConfig
    | RtpCameraConfig
    | RtspCameraConfig
    | Picamera2CameraConfig,
    Field(discriminator="kind"),
    WrapValidator(_dispatch),
]
"""Any camera configuration: the built-in kinds (a discriminated union on ``kind``) or a kind
registered in the ``companion.camera`` entry-point group."""

_ADAPTER: TypeAdapter[Any] = TypeAdapter(CameraConfig)


def parse_camera_config(data: Any) -> CameraSourceConfig:
    """Validate a mapping into a camera config (raises ``pydantic.ValidationError``)."""
    result: CameraSourceConfig = _ADAPTER.validate_python(data)
    return result
