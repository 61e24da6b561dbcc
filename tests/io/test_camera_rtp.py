"""H.264 over RTP/UDP: depacketization, RTCP capture times, the freshness deadline, and the SITL
camera streamed over RTP on loopback to the product's source."""

from __future__ import annotations

import asyncio
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("av", reason="the rtp camera needs PyAV (the video extra)")

from companion.camera import CaptureTimeSource, open_camera, parse_camera_config  # noqa: E402
from companion.camera.rtp_packets import H264Depacketizer, parse_rtp  # noqa: E402
from companion.config import FreshnessConfig  # noqa: E402
from companion.errors import CameraOpenError  # noqa: E402
from companion.flight import Escalation, FreshnessMonitor, StaleReason  # noqa: E402
from sitl.rtp import H264RtpSender  # noqa: E402

W_PX, H_PX = 128, 72


def image(i: int) -> np.ndarray:
    rng = np.random.default_rng(0)
    base = (rng.random((H_PX, W_PX, 3)) * 255).astype(np.uint8)
    return np.roll(base, 2 * i, axis=1)


class CapturingSocket:
    """Stands in for the sender's UDP socket: keeps the packets (unit tests of the framing)."""

    def __init__(self) -> None:
        self.rtp: list[bytes] = []

    def sendto(self, data: bytes, address: tuple[str, int]) -> None:
        if data[1] != 200:  # not RTCP
            self.rtp.append(data)

    def close(self) -> None:
        pass


def packets(n_frames: int, mtu_bytes: int = 300) -> list[bytes]:
    sender = H264RtpSender("127.0.0.1", 9, mtu_bytes=mtu_bytes, keyframe_interval=5)
    sender._sock.close()
    sink = CapturingSocket()
    sender._sock = sink  # type: ignore[assignment]
    for i in range(n_frames):
        sender.publish_image(image(i), 1000.0 + i / 30)
    return sink.rtp


def units(data: list[bytes]) -> list:
    d = H264Depacketizer()
    out = []
    for raw in data:
        pkt = parse_rtp(raw)
        assert pkt is not None
        out += d.push(pkt, 0.0)
    return out


def test_fragmented_frames_reassemble_one_access_unit_per_frame():
    data = packets(6)
    assert len(data) > 12  # FU-A: frames of several kB in 300-byte packets
    got = units(data)
    assert [u.index for u in got] == list(range(6))
    assert got[0].keyframe and got[5].keyframe and not got[1].keyframe
    assert all(u.data.startswith(b"\x00\x00\x00\x01") for u in got)


def test_a_lost_packet_drops_frames_until_the_next_keyframe():
    data = packets(10)
    d = H264Depacketizer()
    timestamps = [parse_rtp(p).timestamp for p in data]  # type: ignore[union-attr]
    frame_2 = [k for k, ts in enumerate(timestamps) if ts == sorted(set(timestamps))[2]]
    lossy = [p for k, p in enumerate(data) if k != frame_2[len(frame_2) // 2]]
    got = []
    for raw in lossy:
        got += d.push(parse_rtp(raw), 0.0)  # type: ignore[arg-type]
    assert [u.index for u in got] == [0, 1, 5, 6, 7, 8, 9]  # 2 broken, 3 and 4 depend on it
    assert d.dropped == 3


async def stream(sender: H264RtpSender, n: int, delay_s: float = 0.0, fps_hz: float = 60.0):
    for i in range(n):
        sender.publish_image(image(i), time.time() - delay_s)
        await asyncio.sleep(1 / fps_hz)


async def test_rtcp_capture_time_reveals_a_sender_buffering_half_a_second():
    monitor = FreshnessMonitor(FreshnessConfig(deadline_s=0.3))
    async with open_camera({"kind": "rtp", "port": 0, "stall_timeout_s": 5.0}) as source:
        sender = H264RtpSender("127.0.0.1", source.port)
        feeding = asyncio.create_task(stream(sender, 40, delay_s=0.5))
        try:
            frame = await source.recv()
            frame = await source.recv()
        finally:
            await feeding
            sender.close()
        assert source.capture_time_source is CaptureTimeSource.RTCP
    age_s = time.time() - frame.t_capture_s
    assert age_s >= 0.5
    assert monitor.update(time.time(), frame.t_capture_s, 0.0) is Escalation.ZERO_VELOCITY
    assert monitor.reason is StaleReason.FRAME_STALE


async def test_without_sender_reports_capture_time_is_arrival_and_says_so():
    async with open_camera({"kind": "rtp", "port": 0, "stall_timeout_s": 5.0}) as source:
        sender = H264RtpSender("127.0.0.1", source.port, sender_reports=False)
        feeding = asyncio.create_task(stream(sender, 20, delay_s=0.5))
        try:
            frame = await source.recv()
            t_after = time.time()
        finally:
            await feeding
            sender.close()
        assert source.capture_time_source is CaptureTimeSource.ARRIVAL
    assert frame.t_capture_s <= t_after
    assert t_after - frame.t_capture_s < 0.5  # the sender's buffering is invisible here


async def test_capture_time_arrival_ignores_sender_reports():
    async with open_camera({"kind": "rtp", "port": 0, "capture_time": "arrival",
                            "stall_timeout_s": 5.0}) as source:
        sender = H264RtpSender("127.0.0.1", source.port)
        feeding = asyncio.create_task(stream(sender, 20, delay_s=0.5))
        try:
            await source.recv()
        finally:
            await feeding
            sender.close()
        assert source.capture_time_source is CaptureTimeSource.ARRIVAL


async def test_port_in_use_is_a_clear_open_error():
    async with open_camera({"kind": "rtp", "port": 0}) as first:
        second = open_camera({"kind": "rtp", "port": first.port})
        with pytest.raises(CameraOpenError, match=rf"rtp udp://127.0.0.1:{first.port}.*in use"):
            await second.open()
        await second.close()


def test_config_errors_name_the_field():
    with pytest.raises(ValueError, match="rtcp_port must differ"):
        parse_camera_config({"kind": "rtp", "port": 5600, "rtcp_port": 5600})
    with pytest.raises(ValueError, match="port"):
        parse_camera_config({"kind": "rtp", "port": 70000})


async def test_sitl_camera_over_rtp_carries_the_renderers_capture_times(tmp_path: Path):
    """The SITL's frames, streamed as H.264 RTP on loopback, arrive at the product's rtp source
    with the capture times the SITL stamped (the same ones its MJPEG stream sends)."""
    from sitl.runner import run_sitl
    from tests.sitl_vehicle.helpers import loopback_options

    async with open_camera({"kind": "rtp", "port": 0, "stall_timeout_s": 10.0,
                            "width_px": 256, "height_px": 144}) as rtp:
        opts = loopback_options(tmp_path / "truth.jsonl", rtp_port=rtp.port)
        async with run_sitl(opts) as sitl, open_camera(
            {"kind": "mjpeg", "url": sitl.camera_url, "stall_timeout_s": 10.0}
        ) as mjpeg:
            mjpeg_times: list[float] = []
            rtp_frames = []

            async def read_mjpeg() -> None:
                while len(rtp_frames) < 8:
                    mjpeg_times.append((await mjpeg.recv()).t_capture_s)

            reader = asyncio.create_task(read_mjpeg())
            while len(rtp_frames) < 8:
                rtp_frames.append(await rtp.recv())
            await reader
        assert rtp.capture_time_source is CaptureTimeSource.RTCP
        stats = rtp.stats()
    assert all(f.image_bgr.shape == (144, 256, 3) for f in rtp_frames)
    assert [f.seq for f in rtp_frames] == sorted({f.seq for f in rtp_frames})
    # RTP timestamps are 90 kHz ticks: the recovered capture time is the SITL's to ~11 us. (The
    # MJPEG reader may skip a frame under load: latest frame wins; most must match exactly.)
    errors_s = [min(abs(f.t_capture_s - t) for t in mjpeg_times) for f in rtp_frames[2:]]
    assert sum(e < 1e-4 for e in errors_s) >= len(errors_s) // 2, errors_s
    assert max(errors_s) < 0.07, errors_s  # never off by more than one 15 Hz frame
    assert stats.decode_failures == 0


def test_parse_rtp_skips_csrc_extension_and_padding():
    import struct

    header = struct.pack("!BBHII", 0x80 | 0x20 | 0x10 | 2, 0x80 | 96, 7, 1234, 0xABCD)
    csrc = b"\x00\x00\x00\x01\x00\x00\x00\x02"
    extension = struct.pack("!HH", 0xBEDE, 1) + b"\x01\x02\x03\x04"
    payload = b"\x65\x88\x80"
    packet = parse_rtp(header + csrc + extension + payload + b"\x00\x00\x03")
    assert packet is not None
    assert (packet.payload_type, packet.marker, packet.seq, packet.timestamp, packet.ssrc) == (
        96, True, 7, 1234, 0xABCD)
    assert packet.payload == payload
    assert parse_rtp(b"\x40" + bytes(20)) is None  # version 1
    assert parse_rtp(b"\x80\x60") is None  # too short


def test_compound_rtcp_yields_the_sender_report():
    import struct

    from companion.camera.rtp_packets import parse_sender_reports
    from companion.camera.timing import unix_to_ntp

    msw, lsw = unix_to_ntp(1_800_000_000.25)
    sr = struct.pack("!BBHIIIIII", 0x80, 200, 6, 0x1234, msw, lsw, 999, 10, 1000)
    sdes = struct.pack("!BBH", 0x81, 202, 2) + struct.pack("!I", 0x1234) + b"\x01\x00\x00\x00"
    (report,) = parse_sender_reports(sr + sdes)
    assert report.ssrc == 0x1234 and report.rtp_timestamp == 999
    assert report.t_unix_s == pytest.approx(1_800_000_000.25, abs=1e-6)
    assert parse_sender_reports(sdes) == []


def test_stap_a_carries_several_nal_units():
    import struct

    from companion.camera.rtp_packets import RtpPacket

    sps, pps, idr = b"\x67\x42\x00", b"\x68\xce", b"\x65\x88\x84\x00"
    stap = b"\x18" + b"".join(struct.pack("!H", len(n)) + n for n in (sps, pps))
    d = H264Depacketizer()
    assert d.push(RtpPacket(96, False, 1, 90, 5, stap), 1.0) == []
    (unit,) = d.push(RtpPacket(96, True, 2, 90, 5, idr), 2.0)
    assert unit.data == b"".join(b"\x00\x00\x00\x01" + n for n in (sps, pps, idr))
    assert unit.keyframe and unit.t_arrival_s == 1.0  # the first packet's arrival


async def test_capture_times_stay_right_across_rtp_timestamp_wraparound():
    async with open_camera({"kind": "rtp", "port": 0, "stall_timeout_s": 5.0}) as source:
        sender = H264RtpSender("127.0.0.1", source.port)
        # RTP timestamps wrap through 2^32 0.1 s into the stream (12 frames at 60 Hz: 0.2 s)
        sender._ts_offset = (-round((time.time() + 0.1) * 90000)) % 2**32
        feeding = asyncio.create_task(stream(sender, 60))
        try:
            frames = [await source.recv() for _ in range(12)]
            t_now = time.time()
        finally:
            await feeding
            sender.close()
        assert source.capture_time_source is CaptureTimeSource.RTCP
    times = [f.t_capture_s for f in frames]
    assert all(b > a for a, b in zip(times, times[1:], strict=False))
    assert times[-1] - times[0] < 1.0 and abs(t_now - times[-1]) < 1.0  # not 2^32 ticks off


def test_joining_mid_stream_is_not_a_failure_but_a_loss_is():
    data = packets(10)  # keyframes at frames 0 and 5
    d = H264Depacketizer()
    timestamps = sorted({parse_rtp(p).timestamp for p in data})  # type: ignore[union-attr]
    joined = [p for p in data if parse_rtp(p).timestamp >= timestamps[2]]  # type: ignore[union-attr]
    got = []
    for raw in joined:
        got += d.push(parse_rtp(raw), 0.0)  # type: ignore[arg-type]
    assert [u.index for u in got] == [3, 4, 5, 6, 7]  # from the keyframe on (indices from 0)
    assert (d.joining, d.dropped) == (3, 0)
