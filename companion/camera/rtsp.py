"""An RTSP camera read with PyAV (FFmpeg's RTSP client and H.264/H.265 decoders).

Opened with low-latency options: ``fflags=nobuffer``, ``flags=low_delay``, ``probesize`` and
``analyzeduration`` small (stream parameters from the first packets, not seconds of probing),
``max_delay=0`` and ``reorder_queue_size=0`` (no RTP reordering buffer), ``rtsp_transport``
from the config; the decoder runs with ``LOW_DELAY`` and slice threading only. A capture thread
demuxes and decodes, keeping the newest frame; a failed or ended stream is reopened with
bounded back-off.

Capture time (``capture_time_source``):

- ``RTCP``: FFmpeg's RTP demuxer attaches the producer reference time (``AV_PKT_DATA_PRFT``) to a
  packet once the server sent an RTCP sender report: the packet's RTP timestamp on the sender's
  wall clock. Latency anywhere after capture is visible; the server's clock must be synchronised
  with ours.
- ``ARRIVAL``: when the packet left the demuxer; each decoded frame is matched to its own packet
  by pts, so the decoder's buffering is excluded. FFmpeg's H.264 parser hands a frame over when
  the next one begins, so this is about one frame interval late (pessimistic, the safe side);
  latency before the packet reached us is not visible.
"""

from __future__ import annotations

import logging
import struct
import time
from collections import OrderedDict
from collections.abc import Callable
from typing import Any

from companion.camera.config import RtspCameraConfig
from companion.camera.rtp import FUTURE_TOLERANCE_S, import_av
from companion.camera.threaded import ThreadedSource, fit_size
from companion.camera.timing import CaptureTimeSource
from companion.errors import CameraError, CameraOpenError
from companion.types import Frame

_log = logging.getLogger(__name__)

MAX_PENDING = 16


def low_latency_options(cfg: RtspCameraConfig) -> dict[str, str]:
    """The FFmpeg options the source opens ``cfg.url`` with."""
    return {
        "rtsp_transport": cfg.transport,
        "fflags": "nobuffer",
        "flags": "low_delay",
        "probesize": str(cfg.probesize_bytes),
        "analyzeduration": str(round(cfg.analyzeduration_s * 1e6)),
        "max_delay": "0",
        "reorder_queue_size": "0",
        "timeout": str(round(max(cfg.stall_timeout_s, 0.5) * 1e6)),  # socket I/O, microseconds
    }


def producer_time_s(packet: Any) -> float | None:
    """The packet's producer reference time (wall-clock seconds), if FFmpeg attached one."""
    side = packet.get_sidedata("prft")
    if side.data_size < 12:
        return None
    wallclock_us, _flags = struct.unpack_from("=qi", bytes(side))
    return float(wallclock_us) / 1e6


class RtspSource(ThreadedSource):
    """An RTSP stream (see the module docstring)."""

    def __init__(self, cfg: RtspCameraConfig) -> None:
        super().__init__(f"rtsp {cfg.url}", cfg.stall_timeout_s, cfg.open_timeout_s)
        self.config = cfg
        self._av: Any = None
        self._container: Any = None
        self._stream: Any = None
        self._seq = -1
        self._warned_future = False
        self.capture_time_source = CaptureTimeSource.ARRIVAL

    def _start_blocking(self) -> None:
        self._av = av = import_av()
        cfg = self.config
        try:
            container = av.open(cfg.url, options=low_latency_options(cfg),
                                timeout=(cfg.open_timeout_s, max(cfg.stall_timeout_s, 0.5)))
        except av.error.FFmpegError as exc:
            raise CameraOpenError(
                f"camera {self.name}: FFmpeg could not open the stream: {exc}; check the URL, "
                f"that the server is up, and transport ({cfg.transport})"
            ) from None
        if not container.streams.video:
            container.close()
            raise CameraOpenError(f"camera {self.name}: the stream has no video track")
        stream = container.streams.video[0]
        codec = stream.codec_context
        codec.thread_type = "SLICE"
        codec.flags |= av.codec.context.Flags.low_delay
        if self._stop.is_set():
            container.close()
            return
        self._container, self._stream = container, stream
        _log.info("camera %s: %s video via %s", self.name, codec.name, cfg.transport)

    def _release_blocking(self) -> None:
        container, self._container, self._stream = self._container, None, None
        if container is not None:
            container.close()

    # -- capture thread ------------------------------------------------------------------------

    def _produce(self, emit: Callable[[Frame], None], emit_wait: Callable[[Frame], bool]) -> None:
        reconnect = self.config.reconnect
        while not self._stop.is_set():
            if self._container is not None:
                try:
                    self._read_stream(emit)
                except self._av.error.FFmpegError as exc:
                    _log.warning("camera %s: stream failed: %s; reconnecting", self.name, exc)
                if self._stop.is_set():
                    return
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

    def _read_stream(self, emit: Callable[[Frame], None]) -> None:
        """Demux and decode until the stream ends (returns) or fails (raises FFmpegError)."""
        container, stream = self._container, self._stream
        pending: OrderedDict[int, tuple[float, float | None]] = OrderedDict()
        for packet in container.demux(stream):
            if self._stop.is_set():
                return
            if packet.size == 0:
                continue  # the demuxer's flush packet at the end
            t_arrival_s = time.time()
            if packet.pts is not None:
                pending[packet.pts] = (t_arrival_s, producer_time_s(packet))
                while len(pending) > MAX_PENDING:
                    pending.popitem(last=False)
            try:
                frames = stream.codec_context.decode(packet)
            except self._av.error.InvalidDataError:
                self._decode_failures += 1
                continue
            for video_frame in frames:
                times = pending.pop(video_frame.pts, None) if video_frame.pts is not None else None
                t_capture_s = self._capture_time(times, t_arrival_s)
                self._seq += 1
                image = video_frame.to_ndarray(format="bgr24")
                emit(Frame(self._seq, t_capture_s, fit_size(image, self.config.expected_size)))

    def _capture_time(self, times: tuple[float, float | None] | None, t_now_s: float) -> float:
        if times is None:
            self._set_method(CaptureTimeSource.ARRIVAL)
            return t_now_s
        t_arrival_s, t_producer_s = times
        if self.config.capture_time == "rtcp" and t_producer_s is not None:
            if t_producer_s > t_arrival_s + FUTURE_TOLERANCE_S and not self._warned_future:
                self._warned_future = True
                _log.warning(
                    "camera %s: frames appear %.3f s before they were captured: the server's "
                    "clock is ahead of ours (frames will be judged stale); synchronise it "
                    "(NTP/PTP) or set capture_time: arrival", self.name,
                    t_producer_s - t_arrival_s)
            self._set_method(CaptureTimeSource.RTCP)
            return t_producer_s
        self._set_method(CaptureTimeSource.ARRIVAL)
        return t_arrival_s

    def _set_method(self, method: CaptureTimeSource) -> None:
        if method is not self.capture_time_source:
            _log.info("camera %s: capture times now from %s", self.name, method.description)
            self.capture_time_source = method
