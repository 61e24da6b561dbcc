"""MjpegHttpSource against a loopback MJPEG server with injected faults."""

from __future__ import annotations

import asyncio
import time

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.camera import MjpegCameraConfig, open_camera, parse_camera_config
from companion.camera.fakes import MjpegServerOptions, serve_mjpeg
from companion.camera.mjpeg import MultipartReader, StreamFormatError, multipart_boundary
from companion.errors import CameraError, CameraStalledError
from tests.io.conftest import numbered_image

FAST_RECONNECT = {"initial_delay_s": 0.02, "max_delay_s": 0.05}


def _cfg(url: str, **extra) -> MjpegCameraConfig:
    return MjpegCameraConfig(url=url, reconnect=FAST_RECONNECT, **extra)


def _green_seq(image: np.ndarray) -> int:
    return int(round(float(image[..., 1].mean()) / 10.0))


async def test_seq_and_capture_time_come_from_the_part_headers():
    async with (
        serve_mjpeg(
            numbered_image, MjpegServerOptions(fps_hz=100, capture_time_offset_s=-100.0)
        ) as server,
        open_camera(_cfg(server.url)) as source,
    ):
        frames = [await source.recv() for _ in range(4)]
    for f in frames:
        assert _green_seq(f.image_bgr) == f.seq % 25  # the image is the one with that seq
        assert 90.0 < time.time() - f.t_capture_s < 110.0  # the header's time, not arrival


async def test_without_headers_or_content_length_frames_are_numbered_on_arrival():
    opts = MjpegServerOptions(fps_hz=100, seq_headers=False, content_length=False)
    async with (
        serve_mjpeg(numbered_image, opts) as server,
        open_camera(_cfg(server.url)) as source,
    ):
        t0 = time.time()
        frames = [await source.recv() for _ in range(4)]
    assert [f.seq for f in frames] == sorted({f.seq for f in frames})
    assert all(f.t_capture_s >= t0 for f in frames)


async def test_parts_that_do_not_decode_are_dropped_and_counted():
    opts = MjpegServerOptions(fps_hz=100, corrupt_every=2)  # every odd seq is garbage
    async with (
        serve_mjpeg(numbered_image, opts) as server,
        open_camera(_cfg(server.url)) as source,
    ):
        frames = [await source.recv() for _ in range(6)]
        stats = source.stats()
    assert all(f.seq % 2 == 0 for f in frames)
    assert stats.decode_failures >= 1


async def test_reconnects_after_the_server_drops_the_connection():
    opts = MjpegServerOptions(fps_hz=100, close_after=3)
    async with (
        serve_mjpeg(numbered_image, opts) as server,
        open_camera(_cfg(server.url)) as source,
    ):
        seqs = [(await source.recv()).seq for _ in range(8)]
        assert source.stats().reconnects >= 1
    assert seqs == sorted(set(seqs))


async def test_gives_up_after_max_attempts_with_a_clear_error():
    opts = MjpegServerOptions(fps_hz=100, close_after=1)
    server_cm = serve_mjpeg(numbered_image, opts)
    server = await server_cm.__aenter__()
    cfg = MjpegCameraConfig(
        url=server.url, stall_timeout_s=10.0,
        reconnect={"initial_delay_s": 0.02, "max_delay_s": 0.02, "max_attempts": 2},
    )
    source = open_camera(cfg)
    await source.open()
    await source.recv()
    await server_cm.__aexit__(None, None, None)  # the camera goes away for good
    with pytest.raises(CameraError, match="giving up"):
        while True:
            await source.recv()
    await source.close()


async def test_stall_raises_camera_stalled_error():
    opts = MjpegServerOptions(fps_hz=0.2)  # one part, then nothing for 5 s
    async with (
        serve_mjpeg(numbered_image, opts) as server,
        open_camera(_cfg(server.url, stall_timeout_s=0.2)) as source,
    ):
        await source.recv()
        with pytest.raises(CameraStalledError, match="stall_timeout_s"):
            await source.recv()


async def test_not_an_mjpeg_stream_is_an_open_error():
    for opts, text in [(MjpegServerOptions(status=404), "404"),
                       (MjpegServerOptions(content_type="image/jpeg"), "multipart")]:
        async with serve_mjpeg(numbered_image, opts) as server:
            with pytest.raises(CameraError, match=text):
                await open_camera(_cfg(server.url)).open()


def test_boundary_parsing():
    assert multipart_boundary("multipart/x-mixed-replace; boundary=frame") == b"frame"
    assert multipart_boundary('multipart/x-mixed-replace;boundary="--my b"') == b"--my b"
    with pytest.raises(StreamFormatError, match="no boundary"):
        multipart_boundary("multipart/x-mixed-replace")
    with pytest.raises(StreamFormatError, match="expected multipart"):
        multipart_boundary("text/html")


async def test_multipart_reader_handles_bare_boundaries_and_the_closing_delimiter():
    reader = asyncio.StreamReader()
    reader.feed_data(
        b"preamble\r\nxx\r\nContent-Type: image/jpeg\r\n\r\nAAA\r\n--xx\r\n"
        b"Content-Length: 2\r\n\r\nBB\r\n--xx--\r\n"
    )
    reader.feed_eof()
    parts = MultipartReader(reader, b"xx")
    assert (await parts.next_part())[1] == b"AAA"
    assert (await parts.next_part())[1] == b"BB"
    assert await parts.next_part() is None


def test_config_rejects_non_http_urls():
    with pytest.raises(ValueError, match="http"):
        parse_camera_config({"kind": "mjpeg", "url": "rtsp://x/y"})


@settings(max_examples=30, deadline=None)
@given(
    bodies=st.lists(st.binary(min_size=1, max_size=200), min_size=1, max_size=5),
    cuts=st.lists(st.integers(1, 50), min_size=1, max_size=30),
    with_length=st.booleans(),
)
async def test_multipart_reader_recovers_parts_whatever_the_tcp_segmentation(
    bodies, cuts, with_length
):
    boundary = b"frame"
    if not with_length:  # without Content-Length a body must not contain the delimiter
        bodies = [b.replace(b"\r\n--frame", b"") or b"x" for b in bodies]
    stream = b""
    for i, body in enumerate(bodies):
        head = f"--frame\r\nContent-Type: image/jpeg\r\nX-Frame-Seq: {i}\r\n"
        if with_length:
            head += f"Content-Length: {len(body)}\r\n"
        stream += head.encode() + b"\r\n" + body + b"\r\n"
    stream += b"--frame--\r\n"
    reader = asyncio.StreamReader()
    pos, k = 0, 0
    while pos < len(stream):
        step = cuts[k % len(cuts)]
        reader.feed_data(stream[pos : pos + step])
        pos, k = pos + step, k + 1
    reader.feed_eof()
    parts = MultipartReader(reader, boundary)
    got = []
    while (part := await parts.next_part()) is not None:
        got.append((int(part[0]["x-frame-seq"]), part[1]))
    assert got == list(enumerate(bodies))
