"""H.264 over RTP on UDP: our own RTP/RTCP receiver, PyAV's H.264 decoder.

A capture thread receives RTP on ``host:port`` and RTCP on ``rtcp_port`` (``port + 1``),
reassembles access units (:class:`~companion.camera.rtp_packets.H264Depacketizer`: a lost
packet drops frames until the next keyframe, never delivers a damaged one), decodes them with
low-delay flags, and keeps the newest frame (latest frame wins).

Capture time of a frame, best first (``capture_time_source`` says which one the newest frame
has):

- ``RTCP``: its RTP timestamp mapped through the newest RTCP sender report of the stream to the
  sender's wall clock. Latency anywhere after capture (encoder, network, a sender that buffers)
  is visible; the sender's clock must be synchronised with ours (NTP/PTP).
- ``ARRIVAL``: arrival time of the frame's first packet. Each decoded frame is matched to its
  own access unit by timestamp, so the decoder's buffering (frame reordering) is excluded;
  latency before the packet reached us is not visible.

We depacketize ourselves rather than letting FFmpeg open an SDP file: FFmpeg's RTP demuxer gives
a single stream's packets timestamps relative to its first packet and does not expose the sender
report mapping, and it needs an SDP file per stream.
"""

from __future__ import annotations

import logging
import select
import socket
import time
from collections import OrderedDict
from collections.abc import Callable
from typing import Any

from companion.camera.config import RtpCameraConfig
from companion.camera.rtp_packets import (
    AccessUnit,
    H264Depacketizer,
    SenderReport,
    parse_rtp,
    parse_sender_reports,
    rtp_diff,
)
from companion.camera.threaded import ThreadedSource, fit_size
from companion.camera.timing import CaptureTimeSource
from companion.errors import CameraOpenError
from companion.types import Frame

_log = logging.getLogger(__name__)

RECV_BUFFER_BYTES = 4 * 1024 * 1024
POLL_S = 0.1
FUTURE_TOLERANCE_S = 0.05
PAIR_BIND_ATTEMPTS = 50
KEYFRAME_WAIT_WARNING = 150  # access units (5 s at 30 Hz)
AV_MISSING = (
    "PyAV is not installed; H.264 cameras (kinds rtp, rtsp) need it: "
    "pip install 'neuromorphic-companion[video]' (or pip install av)"
)


def import_av() -> Any:
    """The ``av`` module, or ``CameraOpenError`` saying how to install it."""
    try:
        import av
    except ImportError:
        raise CameraOpenError(AV_MISSING) from None
    return av


def low_delay_decoder(av: Any, codec_name: str = "h264") -> Any:
    """A decoder that outputs each frame as soon as it is complete (no frame threading, which
    holds one frame per thread; ``LOW_DELAY``)."""
    codec = av.CodecContext.create(codec_name, "r")
    codec.thread_type = "SLICE"
    codec.flags |= av.codec.context.Flags.low_delay
    return codec


class RtpH264Source(ThreadedSource):
    """An H.264 RTP stream on UDP (see the module docstring)."""

    def __init__(self, cfg: RtpCameraConfig) -> None:
        super().__init__(f"rtp udp://{cfg.host}:{cfg.port}", cfg.stall_timeout_s,
                         cfg.open_timeout_s)
        self.config = cfg
        self._rtp: socket.socket | None = None
        self._rtcp: socket.socket | None = None
        self._av: Any = None
        self._codec: Any = None
        self._depacketizer = H264Depacketizer(max_frame_bytes=cfg.max_frame_bytes)
        self._ssrc: int | None = None
        self._report: SenderReport | None = None
        self._pending: OrderedDict[int, AccessUnit] = OrderedDict()
        self._pts_base: tuple[int, int] | None = None
        self._warned_future = False
        self._warned_keyframe = False
        self.capture_time_source = CaptureTimeSource.ARRIVAL
        self.port = cfg.port
        self.rtcp_port = cfg.rtcp_port or cfg.port + 1

    # -- opening -------------------------------------------------------------------------------

    def _bind(self, port: int) -> socket.socket:
        host = self.config.host
        sock = socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET, socket.SOCK_DGRAM)
        try:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RECV_BUFFER_BYTES)
            sock.bind((host, port))
        except OSError:
            sock.close()
            raise
        return sock

    def _bind_pair(self) -> tuple[socket.socket, socket.socket]:
        cfg = self.config
        if cfg.port != 0:
            rtp = self._bind(cfg.port)
            try:
                return rtp, self._bind(cfg.rtcp_port or cfg.port + 1)
            except OSError:
                rtp.close()
                raise
        for _ in range(PAIR_BIND_ATTEMPTS):  # any free port p with p + 1 free too (RFC 3550)
            rtp = self._bind(0)
            port = rtp.getsockname()[1]
            if port < 65535:
                try:
                    return rtp, self._bind(port + 1)
                except OSError:
                    pass
            rtp.close()
        raise OSError("no free pair of UDP ports")

    def _start_blocking(self) -> None:
        self._av = import_av()
        if self._rtp is not None:
            return
        try:
            self._rtp, self._rtcp = self._bind_pair()
        except OSError as exc:
            raise CameraOpenError(
                f"camera {self.name}: cannot listen on UDP {self.config.host}:{self.config.port} "
                f"(RTCP {self.rtcp_port}): {exc}; is another process using the port?"
            ) from None
        self.port = self._rtp.getsockname()[1]
        self.rtcp_port = self._rtcp.getsockname()[1]
        self._codec = low_delay_decoder(self._av)
        _log.info("camera %s: listening for H.264 RTP on UDP %s:%d (RTCP %d)", self.name,
                  self.config.host, self.port, self.rtcp_port)

    def _release_blocking(self) -> None:
        for sock in (self._rtp, self._rtcp):
            if sock is not None:
                sock.close()
        self._rtp = self._rtcp = None

    # -- capture thread ------------------------------------------------------------------------

    def _produce(self, emit: Callable[[Frame], None], emit_wait: Callable[[Frame], bool]) -> None:
        rtp, rtcp = self._rtp, self._rtcp
        if rtp is None or rtcp is None:
            raise RuntimeError("RTP capture thread started before the sockets were opened")
        while not self._stop.is_set():
            readable, _, _ = select.select([rtp, rtcp], [], [], POLL_S)
            if rtcp in readable:
                self._on_rtcp(rtcp.recv(65536))
            if rtp in readable:
                data = rtp.recv(65536)
                t_arrival_s = time.time()
                for frame in self._on_rtp(data, t_arrival_s):
                    emit(frame)

    def _on_rtcp(self, data: bytes) -> None:
        for report in parse_sender_reports(data):
            if self._ssrc is None or report.ssrc == self._ssrc:
                self._report = report

    def _on_rtp(self, data: bytes, t_arrival_s: float) -> list[Frame]:
        packet = parse_rtp(data)
        cfg = self.config
        if packet is None or (cfg.payload_type is not None
                              and packet.payload_type != cfg.payload_type):
            return []
        if packet.ssrc != self._ssrc:
            if self._ssrc is not None:
                _log.warning("camera %s: new RTP sender (SSRC %08x); waiting for a keyframe",
                             self.name, packet.ssrc)
                self._reconnects += 1
            self._ssrc = packet.ssrc
            if self._report is not None and self._report.ssrc != packet.ssrc:
                self._report = None
            self._depacketizer.reset()
            self._pending.clear()
            self._pts_base = None
        depacketizer = self._depacketizer
        dropped = depacketizer.dropped
        frames: list[Frame] = []
        for unit in depacketizer.push(packet, t_arrival_s):
            frames += self._decode(unit)
        self._decode_failures += depacketizer.dropped - dropped
        if depacketizer.joining >= KEYFRAME_WAIT_WARNING and not self._warned_keyframe:
            self._warned_keyframe = True
            _log.warning("camera %s: %d frames and no H.264 keyframe yet; set the sender's "
                         "keyframe (IDR) interval to about a second", self.name,
                         depacketizer.joining)
        return frames

    def _decode(self, unit: AccessUnit) -> list[Frame]:
        av = self._av
        if self._pts_base is None:  # (timestamp, unwrapped pts) of the previous access unit
            self._pts_base = (unit.timestamp, 0)
        pts = self._pts_base[1] + rtp_diff(unit.timestamp, self._pts_base[0])  # 64-bit
        self._pts_base = (unit.timestamp, pts)
        self._pending[pts] = unit
        while len(self._pending) > 16:  # a decoder that never returns some frames
            self._pending.popitem(last=False)
        packet = av.Packet(unit.data)
        packet.pts = pts
        try:
            decoded = self._codec.decode(packet)
        except av.error.FFmpegError as exc:
            self._decode_failures += 1
            self._depacketizer.reset(rejoin=False)  # wait for a keyframe (keeps the SSRC)
            _log.debug("camera %s: H.264 decode error: %s", self.name, exc)
            return []
        frames = []
        for video_frame in decoded:
            unit_of_frame = self._pending.pop(video_frame.pts, None)
            if unit_of_frame is None:
                continue
            image = video_frame.to_ndarray(format="bgr24")
            t_capture_s = self._capture_time(unit_of_frame)
            frames.append(Frame(unit_of_frame.index, t_capture_s,
                                fit_size(image, self.config.expected_size)))
        return frames

    def _capture_time(self, unit: AccessUnit) -> float:
        cfg = self.config
        report = self._report
        if cfg.capture_time == "arrival" or report is None:
            self._set_method(CaptureTimeSource.ARRIVAL)
            return unit.t_arrival_s
        t_capture_s = report.t_unix_s + rtp_diff(unit.timestamp, report.rtp_timestamp) / (
            cfg.clock_rate_hz
        )
        if t_capture_s > unit.t_arrival_s + FUTURE_TOLERANCE_S and not self._warned_future:
            self._warned_future = True
            _log.warning(
                "camera %s: frames appear %.3f s before they were captured: the sender's clock "
                "is ahead of ours (frames will be judged stale); synchronise it (NTP/PTP) or set "
                "capture_time: arrival", self.name, t_capture_s - unit.t_arrival_s)
        self._set_method(CaptureTimeSource.RTCP)
        return t_capture_s

    def _set_method(self, method: CaptureTimeSource) -> None:
        if method is not self.capture_time_source:
            _log.info("camera %s: capture times now from %s", self.name, method.description)
            self.capture_time_source = method
