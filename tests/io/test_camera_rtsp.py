"""RTSP through PyAV (FFmpeg's real RTSP client) against a minimal RTSP server on loopback."""

from __future__ import annotations

import asyncio
import time

import numpy as np
import pytest

pytest.importorskip("av", reason="the rtsp camera needs PyAV (the video extra)")

from companion.camera import CaptureTimeSource, open_camera  # noqa: E402
from companion.camera.rtsp import low_latency_options  # noqa: E402
from companion.config import FreshnessConfig  # noqa: E402
from companion.errors import CameraOpenError  # noqa: E402
from companion.flight import Escalation, FreshnessMonitor  # noqa: E402
from tests.io.rtsp_server import RtspServer, serve_rtsp  # noqa: E402

BASE = (np.random.default_rng(1).random((72, 128, 3)) * 255).astype(np.uint8)


async def publish(server: RtspServer, stop: asyncio.Event, delay_s: float) -> None:
    i = 0
    while not stop.is_set():
        server.publish(np.roll(BASE, 2 * i, axis=1), time.time() - delay_s)
        i += 1
        await asyncio.sleep(1 / 60)


async def frames_from(server: RtspServer, n: int, delay_s: float = 0.0, **cfg: object):
    stop = asyncio.Event()
    feeding = asyncio.create_task(publish(server, stop, delay_s))
    try:
        async with open_camera({"kind": "rtsp", "url": server.url, "stall_timeout_s": 5.0,
                                **cfg}) as source:
            frames = [await source.recv() for _ in range(n)]
            return frames, time.time(), source.capture_time_source, source.stats()
    finally:
        stop.set()
        await feeding


async def test_rtsp_frames_with_rtcp_capture_times_reveal_half_a_second_of_buffering():
    async with serve_rtsp() as server:
        frames, now, method, stats = await frames_from(server, 4, delay_s=0.5)
    assert method is CaptureTimeSource.RTCP
    assert [f.image_bgr.shape for f in frames] == [(72, 128, 3)] * 4
    assert all(b.seq > a.seq for a, b in zip(frames, frames[1:], strict=False))
    assert now - frames[-1].t_capture_s >= 0.5
    monitor = FreshnessMonitor(FreshnessConfig(deadline_s=0.3))
    assert monitor.update(now, frames[-1].t_capture_s, 0.0) is Escalation.ZERO_VELOCITY
    assert server.requests[:4] == ["OPTIONS", "DESCRIBE", "SETUP", "PLAY"]
    assert stats.decode_failures == 0


async def test_rtsp_without_sender_reports_uses_arrival_time():
    async with serve_rtsp(sender_reports=False) as server:
        frames, now, method, _ = await frames_from(server, 2, delay_s=0.5)
    assert method is CaptureTimeSource.ARRIVAL
    assert now - frames[-1].t_capture_s < 0.5  # the server's buffering is not visible


def test_low_latency_options():
    from companion.camera import parse_camera_config

    opts = low_latency_options(parse_camera_config({"kind": "rtsp", "url": "rtsp://h/x"}))
    assert opts["fflags"] == "nobuffer" and opts["flags"] == "low_delay"
    assert opts["rtsp_transport"] == "tcp" and opts["probesize"] == "32"
    assert opts["analyzeduration"] == "0" and opts["reorder_queue_size"] == "0"


async def test_rtsp_open_failure_names_the_camera():
    source = open_camera({"kind": "rtsp", "url": "rtsp://127.0.0.1:9/none", "open_timeout_s": 3})
    with pytest.raises(CameraOpenError, match="rtsp rtsp://127.0.0.1:9/none"):
        await source.open()
    await source.close()
