"""Contract tests over every camera source kind that can run here: file, mjpeg, replay."""

from __future__ import annotations

import asyncio
import math
import time

import numpy as np
import pytest

from companion.camera import CameraSource, open_camera, parse_camera_config
from companion.errors import CameraError, CameraOpenError, EndOfStream
from tests.io.conftest import N_VIDEO_FRAMES

KINDS = ["file", "mjpeg", "replay"]


@pytest.fixture
def make_cfg(request, video_file, recorded_log, mjpeg_server):
    def make(kind: str, **extra):
        base = {
            "file": {"kind": "file", "path": str(video_file), "pace": "fast"},
            "mjpeg": {"kind": "mjpeg", "url": mjpeg_server.url},
            "replay": {"kind": "replay", "path": str(recorded_log), "pace": "fast"},
        }[kind]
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
        "replay": {"path": str(tmp_path / "no-log")},
    }[kind]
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


@pytest.mark.parametrize("kind", ["file", "mjpeg", "replay"])
async def test_slow_consumer_gets_the_newest_frame_not_a_backlog(kind, make_cfg):
    extra = {} if kind == "mjpeg" else {"pace": "realtime"}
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
    extra = {"pace": "realtime"} if kind != "mjpeg" else {}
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
