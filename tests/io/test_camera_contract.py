"""Contract tests over EVERY registered camera kind (built-ins and entry points).

Each kind runs against a real stream where one can run here (file, mjpeg, url over the MJPEG
server, replay, rtp from the SITL's H.264 sender on loopback, rtsp from a minimal RTSP server)
or a stand-in for hardware (device: a V4L2 ``cv2.VideoCapture``; picamera2: the module). A kind
that cannot run here is skipped with the reason (gstreamer without a GStreamer-enabled OpenCV; a
plugin kind whose config has required fields).
"""

from __future__ import annotations

import asyncio
import math
import threading
import time
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest
from pydantic import ValidationError

from companion.camera import (
    CameraSource,
    CaptureTimeSource,
    available_cameras,
    capture_time_source,
    open_camera,
    parse_camera_config,
)
from companion.camera.opencv import gstreamer_available
from companion.errors import CameraError, CameraOpenError, EndOfStream
from tests.io.camera_fakes import free_udp_port_pair
from tests.io.conftest import N_VIDEO_FRAMES, numbered_image

KINDS = list(available_cameras())
LIVE_KINDS = [k for k in KINDS if k not in ("file", "replay")]
HAS_AV = True
try:
    import av  # noqa: F401
except ImportError:  # pragma: no cover - av is in the dev extra
    HAS_AV = False


class BackgroundLoop:
    """An event loop in a thread (the streams run there; the test's own loop stays free)."""

    def __init__(self) -> None:
        self.loop = asyncio.new_event_loop()
        self.thread = threading.Thread(target=self.loop.run_forever, daemon=True)
        self.thread.start()

    def run(self, coro: Any) -> Any:
        return asyncio.run_coroutine_threadsafe(coro, self.loop).result(10.0)

    def close(self) -> None:
        self.loop.call_soon_threadsafe(self.loop.stop)
        self.thread.join(10.0)
        self.loop.close()


async def _keep_sending(publish: Any, stop: asyncio.Event) -> None:
    seq = 0
    while not stop.is_set():
        publish(numbered_image(seq), time.time())
        seq += 1
        await asyncio.sleep(1 / 100)


@pytest.fixture
def background() -> Iterator[BackgroundLoop]:
    loop = BackgroundLoop()
    yield loop
    loop.close()


@pytest.fixture
def rtp_stream(background: BackgroundLoop) -> Iterator[int]:
    """H.264 RTP at 100 Hz from the SITL's sender to a free port pair; yields the RTP port."""
    from sitl.rtp import H264RtpSender

    port = free_udp_port_pair()
    sender = H264RtpSender("127.0.0.1", port, keyframe_interval=10)
    stop = asyncio.Event()
    future = asyncio.run_coroutine_threadsafe(
        _keep_sending(sender.publish_image, stop), background.loop)
    yield port
    background.loop.call_soon_threadsafe(stop.set)
    future.result(10.0)
    sender.close()


@pytest.fixture
def rtsp_stream(background: BackgroundLoop) -> Iterator[str]:
    """An RTSP server on loopback streaming H.264 at 100 Hz; yields its URL."""
    from tests.io.rtsp_server import RtspServer

    server = RtspServer()
    server.sender._keyframe_interval = 10
    background.run(server.start())
    stop = asyncio.Event()
    future = asyncio.run_coroutine_threadsafe(
        _keep_sending(server.publish, stop), background.loop)
    yield server.url
    background.loop.call_soon_threadsafe(stop.set)
    future.result(10.0)
    background.run(server.stop())


def plugin_default(kind: str) -> dict[str, Any]:
    plugin = available_cameras()[kind]
    try:
        plugin.config_type.model_validate({"kind": kind})
    except ValidationError as exc:
        pytest.skip(f"camera kind {kind!r}: no test configuration (required fields: {exc})")
    return {"kind": kind}


@pytest.fixture
def make_cfg(request, video_file, recorded_log, mjpeg_server):
    def make(kind: str, **extra):
        if kind == "gstreamer" and not gstreamer_available():
            pytest.skip("this OpenCV has no GStreamer (PyPI wheels never do)")
        if kind in ("rtp", "rtsp") and not HAS_AV:
            pytest.skip("PyAV is not installed (the video extra)")
        if kind == "device":
            request.getfixturevalue("fake_v4l2")
        if kind == "picamera2":
            request.getfixturevalue("fake_picamera2")
        builtin = {
            "file": lambda: {"kind": "file", "path": str(video_file), "pace": "fast"},
            "mjpeg": lambda: {"kind": "mjpeg", "url": mjpeg_server.url},
            "url": lambda: {"kind": "url", "url": mjpeg_server.url},
            "replay": lambda: {"kind": "replay", "path": str(recorded_log), "pace": "fast"},
            "device": lambda: {"kind": "device", "device": 0},
            "picamera2": lambda: {"kind": "picamera2", "width_px": 128, "height_px": 72},
            "rtp": lambda: {"kind": "rtp", "port": request.getfixturevalue("rtp_stream")},
            "rtsp": lambda: {"kind": "rtsp", "url": request.getfixturevalue("rtsp_stream")},
            "gstreamer": lambda: {
                "kind": "gstreamer",
                "pipeline": "videotestsrc ! video/x-raw,width=128,height=72 ! videoconvert ! "
                "appsink drop=true max-buffers=1",
            },
        }
        base = builtin[kind]() if kind in builtin else plugin_default(kind)
        return parse_camera_config({**base, "stall_timeout_s": 5.0, **extra})

    return make


@pytest.mark.parametrize("kind", KINDS)
async def test_frames_are_bgr_with_increasing_seq_and_finite_times(kind, make_cfg):
    source = open_camera(make_cfg(kind))
    assert isinstance(source, CameraSource)
    assert source.latest() is None
    await source.open()
    try:
        frames = [await source.recv() for _ in range(5)]
    finally:
        await source.close()
    seqs = [f.seq for f in frames]
    assert all(b > a for a, b in zip(seqs, seqs[1:], strict=False))
    for f in frames:
        assert f.image_bgr.dtype == np.uint8 and f.image_bgr.shape == (72, 128, 3)
        assert math.isfinite(f.t_capture_s)
    assert source.stats().frames_delivered == 5


@pytest.mark.parametrize("kind", KINDS)
async def test_latest_is_non_blocking_and_never_older_than_recv(kind, make_cfg):
    async with open_camera(make_cfg(kind)) as source:
        frame = await source.recv()
        latest = source.latest()
        assert latest is not None and latest.seq >= frame.seq


@pytest.mark.parametrize("kind", KINDS)
async def test_close_is_idempotent_and_recv_after_close_fails(kind, make_cfg):
    source = open_camera(make_cfg(kind))
    await source.open()
    await source.recv()
    await source.close()
    await source.close()
    with pytest.raises(CameraError, match="before open|after close"):
        await source.recv()


@pytest.mark.parametrize("kind", KINDS)
async def test_recv_before_open_fails(kind, make_cfg):
    with pytest.raises(CameraError, match="before open"):
        await open_camera(make_cfg(kind)).recv()


@pytest.mark.parametrize("kind", KINDS)
async def test_expected_size_resizes(kind, make_cfg):
    async with open_camera(make_cfg(kind, width_px=64, height_px=36)) as source:
        assert (await source.recv()).image_bgr.shape == (36, 64, 3)


@pytest.mark.parametrize("kind", KINDS)
async def test_open_failure_is_typed_and_says_which_camera(kind, make_cfg, tmp_path):
    bad = {
        "file": {"path": str(tmp_path / "missing.mp4")},
        "mjpeg": {"url": "http://127.0.0.1:9/none.mjpg", "open_timeout_s": 2.0},
        "url": {"url": "http://127.0.0.1:9/none.mjpg", "open_timeout_s": 2.0},
        "replay": {"path": str(tmp_path / "no-log")},
        "device": {"device": str(tmp_path / "video-none")},
        "picamera2": {"camera_index": 3},
        "rtp": {"host": "203.0.113.7"},  # not an address of this machine
        "rtsp": {"url": "rtsp://127.0.0.1:9/none", "open_timeout_s": 2.0},
        "gstreamer": {"pipeline": "nosuchelement ! appsink"},
    }.get(kind)
    if bad is None:
        pytest.skip(f"plugin kind {kind!r}: no known bad configuration")
    source = open_camera(make_cfg(kind, **bad))
    with pytest.raises(CameraOpenError, match=kind):
        await source.open()
    await source.close()  # safe after a failed open


@pytest.mark.parametrize("kind", ["file", "replay"])
async def test_finite_sources_end_with_end_of_stream(kind, make_cfg):
    async with open_camera(make_cfg(kind)) as source:
        frames = []
        with pytest.raises(EndOfStream):
            while True:
                frames.append(await source.recv())
    assert len(frames) == N_VIDEO_FRAMES  # fast pace delivers every frame, in order


@pytest.mark.parametrize("kind", KINDS)
async def test_slow_consumer_gets_the_newest_frame_not_a_backlog(kind, make_cfg):
    extra = {"pace": "realtime"} if kind in ("file", "replay") else {}
    async with open_camera(make_cfg(kind, **extra)) as source:
        first = await source.recv()
        await asyncio.sleep(0.15)  # the stream runs at 30-200 Hz meanwhile
        second = await source.recv()
        assert second.seq > first.seq + 1
        assert source.stats().frames_skipped >= 1


async def test_replay_keeps_recorded_seq_and_time_unless_restamped(make_cfg):
    async with open_camera(make_cfg("replay")) as source:
        a, b = await source.recv(), await source.recv()
    assert (a.seq, b.seq) == (0, 2)  # the fixture recorded seq = 2 i
    assert b.t_capture_s - a.t_capture_s == pytest.approx(1 / 30.0, abs=1e-6)
    async with open_camera(make_cfg("replay", restamp=True)) as source:
        c = await source.recv()
    assert abs(c.t_capture_s - time.time()) < 60.0


@pytest.mark.parametrize("kind", KINDS)
async def test_close_wakes_a_waiting_recv(kind, make_cfg):
    extra = {"pace": "realtime"} if kind in ("file", "replay") else {}
    source = open_camera(make_cfg(kind, stall_timeout_s=30.0, **extra))
    await source.open()
    await source.recv()

    async def drain():
        while True:
            await source.recv()

    task = asyncio.create_task(drain())
    await asyncio.sleep(0.05)
    await source.close()
    with pytest.raises(CameraError):
        async with asyncio.timeout(5.0):
            await task


@pytest.mark.parametrize("kind", KINDS)
async def test_every_source_reports_how_its_capture_times_were_obtained(kind, make_cfg):
    cfg = make_cfg(kind)
    async with open_camera(cfg) as source:
        frame = await source.recv()
        method = capture_time_source(source, cfg)
        t_now = time.time()
    assert isinstance(method, CaptureTimeSource)
    if kind != "replay":  # (replay keeps the recorded times)
        assert frame.t_capture_s <= t_now + 0.05  # never from the future
    assert available_cameras()[kind].capture_time in CaptureTimeSource


def test_every_builtin_kind_is_registered():
    assert {"device", "gstreamer", "url", "mjpeg", "file", "replay", "rtp", "rtsp",
            "picamera2"} <= set(KINDS)
