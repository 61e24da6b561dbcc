"""Camera configuration: one frozen pydantic model per source kind, discriminated by ``kind``.

YAML examples::

    camera: {kind: mjpeg, url: "http://127.0.0.1:5600/stream.mjpg"}     # the SITL camera
    camera: {kind: device, device: 0, width_px: 640, height_px: 480}     # /dev/video0 (V4L2)
    camera: {kind: url, url: "rtsp://192.168.1.10:8554/cam"}             # RTSP/HTTP via FFmpeg
    camera: {kind: gstreamer, pipeline: "libcamerasrc ! videoconvert ! appsink"}
    camera: {kind: file, path: flight.mp4, pace: realtime}
    camera: {kind: replay, path: logs/run-0001, pace: fast}

Parse a mapping with :func:`parse_camera_config`; embed :data:`CameraConfig` as a field type in
a larger pydantic model.
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, TypeAdapter, model_validator


class ReconnectConfig(BaseModel):
    """Bounded exponential back-off between reconnection attempts of a live camera.

    The n-th attempt waits ``min(initial_delay_s * factor**n, max_delay_s)``.
    ``max_attempts``: consecutive failed attempts after which the source gives up
    (``recv()`` then raises ``CameraError``); None retries forever.
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    initial_delay_s: float = Field(0.2, gt=0.0, le=60.0, description="first back-off delay")
    max_delay_s: float = Field(5.0, gt=0.0, le=600.0, description="back-off ceiling")
    factor: float = Field(2.0, ge=1.0, le=10.0, description="growth per failed attempt")
    max_attempts: int | None = Field(None, ge=1, description="give up after this many; None: never")

    @model_validator(mode="after")
    def _bounds(self) -> ReconnectConfig:
        if self.max_delay_s < self.initial_delay_s:
            raise ValueError("max_delay_s must be >= initial_delay_s")
        return self

    def delay_s(self, attempt: int) -> float:
        """Back-off before attempt ``attempt`` (0-based)."""
        return min(self.initial_delay_s * self.factor**attempt, self.max_delay_s)


class _CameraBase(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")

    stall_timeout_s: float = Field(
        1.0, gt=0.0, le=60.0, description="recv() raises CameraStalledError after this long"
    )
    width_px: int | None = Field(
        None, ge=8, le=8192, description="expected width; frames of another size are resized"
    )
    height_px: int | None = Field(
        None, ge=8, le=8192, description="expected height; frames of another size are resized"
    )

    @model_validator(mode="after")
    def _size_pair(self) -> _CameraBase:
        if (self.width_px is None) != (self.height_px is None):
            raise ValueError("give both width_px and height_px, or neither")
        return self

    @property
    def expected_size(self) -> tuple[int, int] | None:
        """(width_px, height_px) or None."""
        if self.width_px is None or self.height_px is None:
            return None
        return (self.width_px, self.height_px)


class _LiveCameraBase(_CameraBase):
    open_timeout_s: float = Field(5.0, gt=0.0, le=120.0, description="deadline of open()")
    reconnect: ReconnectConfig = Field(default_factory=ReconnectConfig)


class DeviceCameraConfig(_LiveCameraBase):
    """A V4L2 camera: ``device`` is an index (0 for /dev/video0) or a path."""

    kind: Literal["device"] = "device"
    device: int | str = Field(0, description="index or /dev/videoN path")
    fourcc: str | None = Field(
        None, min_length=4, max_length=4, description="pixel format to request, e.g. MJPG"
    )
    fps_hz: float | None = Field(None, gt=0.0, le=1000.0, description="frame rate to request")


class GStreamerCameraConfig(_LiveCameraBase):
    """A GStreamer pipeline ending in ``appsink`` (needs OpenCV built with GStreamer)."""

    kind: Literal["gstreamer"] = "gstreamer"
    pipeline: str = Field(min_length=1, description="gst-launch syntax, ending with appsink")


class UrlCameraConfig(_LiveCameraBase):
    """A network stream opened by OpenCV's FFmpeg backend (RTSP, HTTP MJPEG, UDP, ...)."""

    kind: Literal["url"] = "url"
    url: str = Field(pattern=r"^[a-zA-Z][a-zA-Z0-9+.-]*://", description="stream URL")


class MjpegCameraConfig(_LiveCameraBase):
    """An MJPEG-over-HTTP stream read by our own parser (reads X-Frame-Seq/X-Capture-Time)."""

    kind: Literal["mjpeg"] = "mjpeg"
    url: str = Field(
        "http://127.0.0.1:5600/stream.mjpg",
        pattern=r"^http://",
        description="http://host:port/path of a multipart/x-mixed-replace stream",
    )
    max_frame_pixels: int = Field(
        3840 * 2160,
        ge=1,
        le=100_000_000,
        description="a part whose JPEG header declares more pixels (width x height) is dropped "
        "before decoding",
    )


class FileCameraConfig(_CameraBase):
    """A video file. ``pace``: realtime (at the file's frame rate, latest frame wins) or fast
    (every frame, as fast as the consumer takes them). ``loop``: restart at the end."""

    kind: Literal["file"] = "file"
    path: str = Field(min_length=1)
    pace: Literal["realtime", "fast"] = "realtime"
    loop: bool = False
    fps_hz: float | None = Field(
        None, gt=0.0, le=1000.0, description="pace override when the file has no frame rate"
    )


class ReplayCameraConfig(_CameraBase):
    """Frames from a flight log (a recorder directory or one .mcap file).

    ``restamp``: False keeps the recorded seq and capture time (for offline replay); True stamps
    frames with the wall clock at delivery (to feed a live service as if it were a camera).
    """

    kind: Literal["replay"] = "replay"
    path: str = Field(min_length=1)
    pace: Literal["realtime", "fast"] = "realtime"
    channel: str = Field("/camera/image", description="image channel to read")
    restamp: bool = False


CameraConfig = Annotated[
    DeviceCameraConfig
    | GStreamerCameraConfig
    | UrlCameraConfig
    | MjpegCameraConfig
    | FileCameraConfig
    | ReplayCameraConfig,
    Field(discriminator="kind"),
]
"""Any camera configuration (a pydantic discriminated union on ``kind``)."""

CAMERA_KINDS: tuple[str, ...] = ("device", "gstreamer", "url", "mjpeg", "file", "replay")

_ADAPTER: TypeAdapter[Any] = TypeAdapter(CameraConfig)


def parse_camera_config(data: Any) -> CameraConfig:
    """Validate a mapping into a camera config (raises ``pydantic.ValidationError``)."""
    return _ADAPTER.validate_python(data)
