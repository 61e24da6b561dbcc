"""The SITL camera as H.264 over RTP on UDP (RFC 6184), as PX4's Gazebo camera sends it.

:class:`H264RtpSender` encodes each frame with PyAV (libx264, ``ultrafast``/``zerolatency``: no
B-frames, no look-ahead, one frame in, one frame out), packetizes it (single NAL unit packets,
FU-A fragments above ``mtu_bytes``) and sends it to ``host:port``. RTP timestamps are the
frame's capture time on a 90 kHz clock (plus a random offset, as RFC 3550 asks), and RTCP sender
reports on ``port + 1`` map them to the wall clock (``time.time()``), so a receiver recovers
the true capture time even when frames are delivered late. A keyframe every ``keyframe_interval``
frames (SPS/PPS repeated in-band) lets a receiver join or recover from loss within that.

Enable it with ``SitlOptions(rtp_port=5600)`` / ``python -m sitl --rtp-port 5600``. Needs the
``av`` package (the ``video`` extra). This module never imports ``companion``.
"""

from __future__ import annotations

import random
import socket
import struct
import time
from fractions import Fraction
from typing import Any

import cv2
import numpy as np

from sitl.stream import JpegFrame

RTP_CLOCK_HZ = 90000
NTP_UNIX_OFFSET_S = 2208988800
PAYLOAD_TYPE = 96


def split_annexb(data: bytes) -> list[bytes]:
    """The NAL units of an Annex B byte stream (start codes of 3 or 4 bytes removed)."""
    nals: list[bytes] = []
    starts: list[tuple[int, int]] = []  # (start code position, payload position)
    i = data.find(b"\x00\x00\x01")
    while i >= 0:
        pos = i - 1 if i > 0 and data[i - 1] == 0 else i
        starts.append((pos, i + 3))
        i = data.find(b"\x00\x00\x01", i + 3)
    for k, (_, begin) in enumerate(starts):
        end = starts[k + 1][0] if k + 1 < len(starts) else len(data)
        if end > begin:
            nals.append(data[begin:end])
    return nals


def packetize_nal(nal: bytes, mtu_bytes: int) -> list[bytes]:
    """RTP payloads for one NAL unit: itself if it fits, else FU-A fragments."""
    if len(nal) <= mtu_bytes:
        return [nal]
    indicator = (nal[0] & 0xE0) | 28
    nal_type = nal[0] & 0x1F
    body = nal[1:]
    chunk = mtu_bytes - 2
    payloads = []
    for off in range(0, len(body), chunk):
        start = 0x80 if off == 0 else 0
        end = 0x40 if off + chunk >= len(body) else 0
        payloads.append(bytes([indicator, start | end | nal_type]) + body[off:off + chunk])
    return payloads


class H264RtpSender:
    """Encodes frames to H.264 and sends them as RTP to ``host:port`` (see module docstring).

    ``sender_reports``: send RTCP sender reports (False: a stream without them, so a receiver
    falls back to arrival times). Implements the camera loop's ``publish_jpeg``.
    """

    def __init__(
        self,
        host: str,
        port: int,
        *,
        rtcp_port: int | None = None,
        fps_hz: float = 30.0,
        keyframe_interval: int = 30,
        mtu_bytes: int = 1200,
        sender_reports: bool = True,
        report_interval_s: float = 1.0,
        rng: random.Random | None = None,
    ) -> None:
        try:
            import av
        except ImportError as exc:  # pragma: no cover - av is in the dev and video extras
            raise RuntimeError(
                "the SITL RTP camera needs PyAV: pip install 'neuromorphic-companion[video]'"
            ) from exc
        self._av: Any = av
        if not 1 <= port <= 65535:
            raise ValueError(f"RTP port must be 1-65535, got {port}")
        self.address = (host, port)
        self.rtcp_address = (host, rtcp_port if rtcp_port is not None else port + 1)
        rng = rng or random.Random()
        self.ssrc = rng.getrandbits(32)
        self._ts_offset = rng.getrandbits(32)
        self._seq = rng.getrandbits(16)
        self._fps_hz = fps_hz
        self._keyframe_interval = keyframe_interval
        self._mtu_bytes = mtu_bytes
        self._sender_reports = sender_reports
        self._report_interval_s = report_interval_s
        self._next_report_s = 0.0
        self._codec: Any = None
        self._size: tuple[int, int] | None = None
        self._pts0: int | None = None
        self._sock = socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET,
                                   socket.SOCK_DGRAM)
        self._sock.setblocking(False)
        self.frames_sent = 0
        self.packets_sent = 0
        self.octets_sent = 0
        self.send_errors = 0

    # -- clocks --------------------------------------------------------------------------------

    def rtp_timestamp(self, t_s: float) -> int:
        """The RTP timestamp of wall-clock time ``t_s``."""
        return (self._ts_offset + round(t_s * RTP_CLOCK_HZ)) & 0xFFFFFFFF

    # -- encoding ------------------------------------------------------------------------------

    def _encoder(self, width: int, height: int) -> Any:
        if self._codec is None or self._size != (width, height):
            codec = self._av.CodecContext.create("libx264", "w")
            codec.width, codec.height = width, height
            codec.pix_fmt = "yuv420p"
            codec.time_base = Fraction(1, RTP_CLOCK_HZ)
            codec.framerate = Fraction(round(self._fps_hz * 1000), 1000)
            codec.gop_size = self._keyframe_interval
            codec.max_b_frames = 0
            codec.options = {"preset": "ultrafast", "tune": "zerolatency"}
            codec.open()
            self._codec, self._size, self._pts0 = codec, (width, height), None
        return self._codec

    def encode(self, image_bgr: np.ndarray, t_capture_s: float) -> list[bytes]:
        """The NAL units of one frame (an odd size is cropped to even: yuv420p)."""
        height, width = image_bgr.shape[0] & ~1, image_bgr.shape[1] & ~1
        image = np.ascontiguousarray(image_bgr[:height, :width])
        codec = self._encoder(width, height)
        ticks = round(t_capture_s * RTP_CLOCK_HZ)
        if self._pts0 is None:
            self._pts0 = ticks
        frame = self._av.VideoFrame.from_ndarray(image, format="bgr24")
        frame.pts = ticks - self._pts0
        frame.time_base = Fraction(1, RTP_CLOCK_HZ)
        nals: list[bytes] = []
        for packet in codec.encode(frame):
            nals += split_annexb(bytes(packet))
        return nals

    # -- sending -------------------------------------------------------------------------------

    def publish_jpeg(self, frame: JpegFrame) -> None:
        """Send one camera frame (a JPEG that does not decode, a corruption fault, is skipped)."""
        image = cv2.imdecode(np.frombuffer(frame.jpeg, np.uint8), cv2.IMREAD_COLOR)
        if image is None:
            return
        self.publish_image(image, frame.t_capture_s)

    def publish_image(self, image_bgr: np.ndarray, t_capture_s: float) -> None:
        """Encode and send one frame captured at ``t_capture_s`` (wall clock)."""
        now = time.time()
        if self._sender_reports and now >= self._next_report_s:
            self.send_sender_report(now)
            self._next_report_s = now + self._report_interval_s
        nals = self.encode(image_bgr, t_capture_s)
        if not nals:
            return
        timestamp = self.rtp_timestamp(t_capture_s)
        payloads = [p for nal in nals for p in packetize_nal(nal, self._mtu_bytes)]
        for k, payload in enumerate(payloads):
            marker = 0x80 if k == len(payloads) - 1 else 0
            header = struct.pack("!BBHII", 0x80, marker | PAYLOAD_TYPE, self._seq, timestamp,
                                 self.ssrc)
            self._seq = (self._seq + 1) & 0xFFFF
            self._send(header + payload, self.address)
            self.packets_sent += 1
            self.octets_sent += len(payload)
        self.frames_sent += 1

    def send_sender_report(self, t_s: float | None = None) -> None:
        """An RTCP sender report: wall-clock time ``t_s`` (default now) and its RTP timestamp."""
        t_s = time.time() if t_s is None else t_s
        ntp = t_s + NTP_UNIX_OFFSET_S
        msw = int(ntp)
        lsw = min(int((ntp - msw) * 2**32), 2**32 - 1)
        report = struct.pack("!BBHIIIIII", 0x80, 200, 6, self.ssrc, msw & 0xFFFFFFFF, lsw,
                             self.rtp_timestamp(t_s), self.packets_sent & 0xFFFFFFFF,
                             self.octets_sent & 0xFFFFFFFF)
        self._send(report, self.rtcp_address)

    def _send(self, data: bytes, address: tuple[str, int]) -> None:
        try:
            self._sock.sendto(data, address)
        except OSError:  # nobody listening (ICMP port unreachable) or a full buffer: UDP drops
            self.send_errors += 1

    def close(self) -> None:
        self._sock.close()


class TeePublisher:
    """Hands each frame to several publishers (the MJPEG server and the RTP sender)."""

    def __init__(self, *publishers: Any) -> None:
        self._publishers = publishers

    def publish_jpeg(self, frame: JpegFrame) -> None:
        for publisher in self._publishers:
            publisher.publish_jpeg(frame)
