"""RTP (RFC 3550), RTCP sender reports and H.264 depacketization (RFC 6184): pure functions and
one small state machine, no sockets.

:class:`H264Depacketizer` turns RTP packets into Annex B access units (one per RTP timestamp,
complete at the marker bit or when the timestamp changes). A lost packet (a gap in the sequence
numbers) breaks the access unit it belongs to, and every following one until an IDR frame, so
the decoder never gets a frame with missing references: those are counted as dropped, never
delivered.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, field

from companion.camera.timing import ntp_to_unix_s

RTP_VERSION = 2
RTCP_SR = 200
START_CODE = b"\x00\x00\x00\x01"

NAL_IDR = 5
NAL_SPS = 7
NAL_STAP_A = 24
NAL_FU_A = 28


@dataclass(frozen=True, slots=True)
class RtpPacket:
    """One RTP packet's header fields and payload."""

    payload_type: int
    marker: bool
    seq: int
    timestamp: int
    ssrc: int
    payload: bytes


@dataclass(frozen=True, slots=True)
class SenderReport:
    """An RTCP sender report: the sender's wall clock ``t_unix_s`` at RTP time ``rtp_timestamp``."""

    ssrc: int
    t_unix_s: float
    rtp_timestamp: int


@dataclass(frozen=True, slots=True)
class AccessUnit:
    """One frame's NAL units in Annex B form (start codes), with its RTP timestamp and the
    arrival time of its first packet. ``index``: the count of access units seen before it on
    this stream (dropped ones included), so gaps show lost frames."""

    index: int
    timestamp: int
    t_arrival_s: float
    data: bytes
    keyframe: bool


def parse_rtp(data: bytes) -> RtpPacket | None:
    """The packet in ``data``, or None if it is not a well-formed RTP version 2 packet."""
    if len(data) < 12 or data[0] >> 6 != RTP_VERSION:
        return None
    first, second, seq, timestamp, ssrc = struct.unpack_from("!BBHII", data)
    offset = 12 + 4 * (first & 0x0F)  # CSRC list
    if first & 0x10:  # header extension: 16-bit profile, 16-bit length in words
        if len(data) < offset + 4:
            return None
        (words,) = struct.unpack_from("!H", data, offset + 2)
        offset += 4 + 4 * words
    end = len(data)
    if first & 0x20:  # padding: the last byte counts the padding bytes
        end -= data[-1]
    if end < offset:
        return None
    return RtpPacket(second & 0x7F, bool(second & 0x80), seq, timestamp, ssrc, data[offset:end])


def parse_sender_reports(data: bytes) -> list[SenderReport]:
    """The sender reports in a (compound) RTCP packet; other RTCP packet types are skipped."""
    reports: list[SenderReport] = []
    offset = 0
    while offset + 4 <= len(data):
        first, packet_type, words = struct.unpack_from("!BBH", data, offset)
        size = 4 * (words + 1)
        if first >> 6 != RTP_VERSION or offset + size > len(data):
            break
        if packet_type == RTCP_SR and size >= 28:
            ssrc, msw, lsw, rtp_ts = struct.unpack_from("!IIII", data, offset + 4)
            reports.append(SenderReport(ssrc, ntp_to_unix_s(msw, lsw), rtp_ts))
        offset += size
    return reports


def starts_access_unit(payload: bytes) -> bool:
    """True if an RTP payload begins with a NAL unit that only starts a frame (access unit
    delimiter, SPS, PPS, SEI), alone or first in a STAP-A."""
    if not payload:
        return False
    nal_type = payload[0] & 0x1F
    if nal_type == NAL_STAP_A and len(payload) > 3:
        nal_type = payload[3] & 0x1F
    return nal_type in (6, NAL_SPS, 8, 9)


def rtp_diff(a: int, b: int) -> int:
    """``a - b`` for 32-bit RTP timestamps, as a signed 32-bit difference (wrap-around)."""
    d = (a - b) & 0xFFFFFFFF
    return d - (1 << 32) if d >= 1 << 31 else d


@dataclass
class H264Depacketizer:
    """RTP packets of one H.264 stream in, access units out (see the module docstring).

    ``dropped``: access units not delivered (loss, unsupported packetization, too large, or
    waiting for an IDR after one of those). ``joining``: access units skipped before the first
    keyframe of the stream (joining a stream mid-way is not a failure).
    """

    max_frame_bytes: int = 4_000_000
    dropped: int = 0
    joining: int = 0
    _nals: list[bytearray] = field(default_factory=list)
    _timestamp: int | None = None
    _arrival_s: float = 0.0
    _broken: bool = False
    _size: int = 0
    _fragment: bool = False
    _next_seq: int | None = None
    _need_keyframe: bool = True
    _index: int = 0
    _joined: bool = False

    def reset(self, *, rejoin: bool = True) -> None:
        """Wait for the next keyframe; ``rejoin``: a new stream (a new sender), so frames before
        its first keyframe count as ``joining``, not ``dropped``."""
        self._nals, self._timestamp, self._broken, self._size = [], None, False, 0
        self._fragment, self._next_seq, self._need_keyframe = False, None, True
        if rejoin:
            self._joined = False

    def push(self, packet: RtpPacket, t_arrival_s: float) -> list[AccessUnit]:
        """Feed one packet (in arrival order); the access units it completed (0, 1 or 2)."""
        done: list[AccessUnit] = []
        lost = False
        if self._next_seq is not None:
            gap = (packet.seq - self._next_seq) & 0xFFFF
            if gap >= 0x8000:
                return done  # a late duplicate or reordered packet: ignore it
            lost = gap > 0
        self._next_seq = (packet.seq + 1) & 0xFFFF
        if self._timestamp is not None and packet.timestamp != self._timestamp:
            if lost:
                self._broken = True  # the lost packets may have been this frame's end
            done += self._finish()
        elif lost:
            self._broken = True
        if self._timestamp is None:
            self._timestamp, self._arrival_s = packet.timestamp, t_arrival_s
            # After a loss a new frame is whole only if this packet visibly begins one.
            self._broken = lost and not starts_access_unit(packet.payload)
        self._add(packet.payload)
        if packet.marker:
            done += self._finish()
        return done

    def _add(self, payload: bytes) -> None:
        if not payload:
            self._broken = True
            return
        nal_type = payload[0] & 0x1F
        if 1 <= nal_type <= 23:
            self._fragment = False
            self._append_nal(payload)
        elif nal_type == NAL_STAP_A:
            self._fragment = False
            offset = 1
            while offset + 2 <= len(payload):
                (size,) = struct.unpack_from("!H", payload, offset)
                offset += 2
                if size == 0 or offset + size > len(payload):
                    self._broken = True
                    return
                self._append_nal(payload[offset:offset + size])
                offset += size
        elif nal_type == NAL_FU_A and len(payload) > 2:
            start, end = payload[1] & 0x80, payload[1] & 0x40
            if start:
                header = (payload[0] & 0xE0) | (payload[1] & 0x1F)
                self._append_nal(bytes([header]) + payload[2:])
                self._fragment = not end
            elif self._fragment and self._nals:
                self._nals[-1] += payload[2:]
                self._size += len(payload) - 2
                self._fragment = not end
            else:
                self._broken = True  # a continuation whose start was lost
        else:
            self._broken = True  # STAP-B, MTAP, FU-B: not used by cameras in practice

    def _append_nal(self, nal: bytes) -> None:
        self._nals.append(bytearray(nal))
        self._size += len(nal) + len(START_CODE)

    def _finish(self) -> list[AccessUnit]:
        nals, timestamp, broken = self._nals, self._timestamp, self._broken
        arrival_s, size = self._arrival_s, self._size
        self._nals, self._timestamp, self._broken = [], None, False
        self._size, self._fragment = 0, False
        if timestamp is None:
            return []
        index = self._index
        self._index += 1
        types = {nal[0] & 0x1F for nal in nals}
        keyframe = NAL_IDR in types
        if broken or size > self.max_frame_bytes or not nals or (
                self._need_keyframe and not keyframe):
            if self._joined:
                self.dropped += 1
            else:
                self.joining += 1
            self._need_keyframe = True
            return []
        self._need_keyframe = False
        self._joined = True
        data = b"".join(START_CODE + bytes(nal) for nal in nals)
        return [AccessUnit(index, timestamp, arrival_s, data, keyframe)]
