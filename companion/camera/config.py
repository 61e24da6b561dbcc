"""Camera configuration: one frozen pydantic model per source kind, discriminated by ``kind``.

YAML examples::

    camera: {kind: mjpeg, url: "http://127.0.0.1:5600/stream.mjpg"}     # the SITL camera
    camera: {kind: device, device: 0, width_px: 640, height_px: 480}     # /dev/video0 (V4L2)
    camera: {kind: url, url: "rtsp://192.168.1.10:8554/cam"}             # RTSP/HTTP via FFmpeg
    camera: {kind: gstreamer, pipeline: "libcamerasrc ! videoconvert ! appsink"}
    camera: {kind: file, path: flight.mp4, pace: realtime}
    camera: {kind: replay, path: logs/run-0001, pace: fast}
    camera: {kind: rtp, port: 5600}                                       # H.264 over RTP/UDP
    camera: {kind: rtsp, url: "rtsp://192.168.1.10:8554/cam"}             # RTSP via PyAV
    camera: {kind: picamera2, width_px: 640, height_px: 480}              # Pi camera module

The models only. Which kinds exist and how a mapping is parsed into one (built-ins and
plugins: ``companion.camera.registry.CameraConfig`` and ``parse_camera_config``) is the
registry's: it imports this module and the sources, none of which import it.
"""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator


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


class CameraSourceConfig(BaseModel):
    """Base of every camera kind's config (frozen, unknown keys rejected). A plugin's config
    subclasses it (or :class:`LiveCameraConfig`) with ``kind: Literal["name"] = "name"``."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    kind: str = Field(description="which source (a subclass narrows it to one Literal)")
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
    def _size_pair(self) -> CameraSourceConfig:
        if (self.width_px is None) != (self.height_px is None):
            raise ValueError("give both width_px and height_px, or neither")
        return self

    @property
    def expected_size(self) -> tuple[int, int] | None:
        """(width_px, height_px) or None."""
        if self.width_px is None or self.height_px is None:
            return None
        return (self.width_px, self.height_px)


class LiveCameraConfig(CameraSourceConfig):
    """Base of live cameras: an open deadline and reconnection back-off."""

    open_timeout_s: float = Field(5.0, gt=0.0, le=120.0, description="deadline of open()")
    reconnect: ReconnectConfig = Field(default_factory=ReconnectConfig)


class DeviceCameraConfig(LiveCameraConfig):
    """A V4L2 camera: ``device`` is an index (0 for /dev/video0) or a path."""

    kind: Literal["device"] = "device"
    device: int | str = Field(0, description="index or /dev/videoN path")
    fourcc: str | None = Field(
        None, min_length=4, max_length=4, description="pixel format to request, e.g. MJPG"
    )
    fps_hz: float | None = Field(None, gt=0.0, le=1000.0, description="frame rate to request")
    capture_time: Literal["driver", "arrival"] = Field(
        "driver", description="driver: the V4L2 buffer timestamp; arrival: time of the read"
    )


class GStreamerCameraConfig(LiveCameraConfig):
    """A GStreamer pipeline ending in ``appsink`` (needs OpenCV built with GStreamer)."""

    kind: Literal["gstreamer"] = "gstreamer"
    pipeline: str = Field(min_length=1, description="gst-launch syntax, ending with appsink")


class UrlCameraConfig(LiveCameraConfig):
    """A network stream opened by OpenCV's FFmpeg backend (RTSP, HTTP MJPEG, UDP, ...)."""

    kind: Literal["url"] = "url"
    url: str = Field(pattern=r"^[a-zA-Z][a-zA-Z0-9+.-]*://", description="stream URL")


class MjpegCameraConfig(LiveCameraConfig):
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


class FileCameraConfig(CameraSourceConfig):
    """A video file. ``pace``: realtime (at the file's frame rate, latest frame wins) or fast
    (every frame, as fast as the consumer takes them). ``loop``: restart at the end."""

    kind: Literal["file"] = "file"
    path: str = Field(min_length=1)
    pace: Literal["realtime", "fast"] = "realtime"
    loop: bool = False
    fps_hz: float | None = Field(
        None, gt=0.0, le=1000.0, description="pace override when the file has no frame rate"
    )


class ReplayCameraConfig(CameraSourceConfig):
    """Frames from a flight log (a recorder directory or one .mcap file).

    ``restamp``: False keeps the recorded seq and capture time (for offline replay); True stamps
    frames with the wall clock at delivery (to feed a live service as if it were a camera).
    """

    kind: Literal["replay"] = "replay"
    path: str = Field(min_length=1)
    pace: Literal["realtime", "fast"] = "realtime"
    channel: str = Field("/camera/image", description="image channel to read")
    restamp: bool = False


class RtpCameraConfig(LiveCameraConfig):
    """H.264 over RTP on UDP (RFC 6184), as PX4's Gazebo camera and most gimbal cameras send it.

    We listen on ``host:port`` (RTCP sender reports on ``rtcp_port``, default ``port + 1``).
    ``capture_time: rtcp`` maps RTP timestamps to the sender's wall clock once a sender report
    arrived (arrival time until then); ``arrival`` ignores sender reports (a camera whose clock
    is not synchronised with ours).
    """

    kind: Literal["rtp"] = "rtp"
    host: str = Field("127.0.0.1", min_length=1, description="address to listen on")
    port: int = Field(5600, ge=0, le=65535, description="UDP port of RTP (0: any free port)")
    rtcp_port: int | None = Field(None, ge=1, le=65535, description="default: port + 1")
    payload_type: int | None = Field(
        96, ge=0, le=127, description="RTP payload type of the H.264 stream; None: any"
    )
    clock_rate_hz: int = Field(90000, ge=1000, le=1_000_000, description="RTP clock (H.264: 90000)")
    capture_time: Literal["rtcp", "arrival"] = "rtcp"
    max_frame_bytes: int = Field(
        4_000_000, ge=10_000, le=100_000_000, description="larger access units are dropped"
    )

    @model_validator(mode="after")
    def _rtcp_port(self) -> RtpCameraConfig:
        if self.port == 65535 and self.rtcp_port is None:
            raise ValueError("port 65535 has no port + 1 for RTCP; give rtcp_port")
        if self.rtcp_port is not None and self.rtcp_port == self.port:
            raise ValueError("rtcp_port must differ from port")
        return self


class RtspCameraConfig(LiveCameraConfig):
    """An RTSP camera read with PyAV (FFmpeg) with low-latency options.

    ``transport``: RTP over the RTSP TCP connection (``tcp``, robust through NAT and Wi-Fi loss)
    or over UDP. ``capture_time: rtcp`` uses the RTCP sender reports FFmpeg exposes (producer
    reference time) when the server sends them, else arrival time minus the decoder's buffering.
    """

    kind: Literal["rtsp"] = "rtsp"
    url: str = Field(pattern=r"^rtsps?://", description="rtsp://host:port/path")
    transport: Literal["tcp", "udp"] = "tcp"
    probesize_bytes: int = Field(32, ge=32, le=50_000_000, description="FFmpeg probesize")
    analyzeduration_s: float = Field(
        0.0, ge=0.0, le=10.0, description="FFmpeg analyzeduration (0: decide from the first packet)"
    )
    capture_time: Literal["rtcp", "arrival"] = "rtcp"


class Picamera2CameraConfig(LiveCameraConfig):
    """A Raspberry Pi camera module through picamera2/libcamera (``apt install
    python3-picamera2``; a venv made with ``--system-site-packages``). Capture times are the
    sensor's start-of-exposure timestamps. The size requested is ``width_px`` x ``height_px``
    (default 640 x 480)."""

    kind: Literal["picamera2"] = "picamera2"
    camera_index: int = Field(0, ge=0, le=16, description="which camera (picamera2 camera_num)")
    fps_hz: float | None = Field(None, gt=0.0, le=1000.0, description="frame rate to request")
    buffer_count: int = Field(3, ge=2, le=16, description="libcamera buffers")


BUILTIN_CONFIGS: tuple[type[CameraSourceConfig], ...] = (
    DeviceCameraConfig,
    GStreamerCameraConfig,
    UrlCameraConfig,
    MjpegCameraConfig,
    FileCameraConfig,
    ReplayCameraConfig,
    RtpCameraConfig,
    RtspCameraConfig,
    Picamera2CameraConfig,
)

CAMERA_KINDS: tuple[str, ...] = tuple(m.model_fields["kind"].default for m in BUILTIN_CONFIGS)
"""The built-in kinds; :func:`companion.camera.registry.available_cameras` adds plugins."""
