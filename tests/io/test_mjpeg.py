"""MjpegHttpSource against a loopback MJPEG server with injected faults."""

from __future__ import annotations

import asyncio
import contextlib
import time

import cv2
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


# --- bounded frames (issue 13 item 5) ----------------------------------------------------------


def _jpeg(width: int = 32, height: int = 16) -> bytes:
    from companion.camera.fakes import encode_jpeg

    return encode_jpeg(np.full((height, width, 3), 60, np.uint8))


def _declaring(width: int, height: int) -> bytes:
    """A valid small JPEG whose SOF header is patched to declare ``width`` x ``height``."""
    data = bytearray(_jpeg())
    sof = data.find(b"\xff\xc0")
    data[sof + 5 : sof + 9] = height.to_bytes(2, "big") + width.to_bytes(2, "big")
    return bytes(data)


def test_jpeg_size_reads_the_sof_header_without_decoding():
    from companion.camera.mjpeg import jpeg_size

    assert jpeg_size(_jpeg(32, 16)) == (32, 16)
    bomb = _declaring(30000, 30000)
    assert len(bomb) < 1000 and jpeg_size(bomb) == (30000, 30000)
    progressive = cv2.imencode(".jpg", np.zeros((24, 40, 3), np.uint8),
                               [cv2.IMWRITE_JPEG_PROGRESSIVE, 1])[1].tobytes()
    assert jpeg_size(progressive) == (40, 24)  # SOF2
    for junk in (b"", b"\xff\xd8", b"GIF89a....", _jpeg()[:20], b"\xff\xd8\xff\xda\x00\x02"):
        assert jpeg_size(junk) is None


@contextlib.asynccontextmanager
async def _serve_parts(parts: list[bytes], fps_hz: float = 100.0):
    """An MJPEG server sending ``parts`` in order, then the last one again and again."""

    writers: list[asyncio.StreamWriter] = []

    async def handle(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        writers.append(writer)
        with contextlib.suppress(ConnectionError, asyncio.CancelledError):
            await reader.readuntil(b"\r\n\r\n")
            writer.write(b"HTTP/1.0 200 OK\r\n"
                         b"Content-Type: multipart/x-mixed-replace; boundary=frame\r\n\r\n")
            seq = 0
            while True:
                body = parts[min(seq, len(parts) - 1)]
                writer.write(f"--frame\r\nContent-Type: image/jpeg\r\nX-Frame-Seq: {seq}\r\n"
                             f"Content-Length: {len(body)}\r\n\r\n".encode() + body + b"\r\n")
                await writer.drain()
                seq += 1
                await asyncio.sleep(1.0 / fps_hz)

    server = await asyncio.start_server(handle, "127.0.0.1", 0)
    port = server.sockets[0].getsockname()[1]
    try:
        yield f"http://127.0.0.1:{port}/stream.mjpg"
    finally:
        server.close()
        for writer in writers:
            writer.close()
            with contextlib.suppress(ConnectionError):
                await writer.wait_closed()
        await server.wait_closed()


async def test_a_part_declaring_30000_x_30000_is_dropped_without_decoding(monkeypatch, caplog):
    from companion.camera import mjpeg

    decoded: list[bytes] = []
    real_imdecode = cv2.imdecode

    def imdecode(buf, flags):
        decoded.append(bytes(buf))
        return real_imdecode(buf, flags)

    monkeypatch.setattr(mjpeg.cv2, "imdecode", imdecode)
    bomb = _declaring(30000, 30000)
    async with (
        _serve_parts([_jpeg(), bomb, _jpeg()], fps_hz=20) as url,
        open_camera(_cfg(url, stall_timeout_s=5.0)) as source,
    ):
        first = await source.recv()
        second = await source.recv()
        stats = source.stats()
    assert first.seq == 0 and second.seq == 2  # the bomb (seq 1) was never delivered
    assert bomb not in decoded and len(decoded) == 2  # ... nor handed to the decoder
    assert source.oversized_frames == 1 and stats.decode_failures == 1
    assert "declares 30000 x 30000 = 900000000 pixels; allowed: at most " \
           "camera.max_frame_pixels = 8294400" in caplog.text


async def test_decoding_runs_off_the_event_loop(monkeypatch):
    import threading

    from companion.camera import mjpeg

    threads: list[int] = []
    real_imdecode = cv2.imdecode

    def imdecode(buf, flags):
        threads.append(threading.get_ident())
        return real_imdecode(buf, flags)

    monkeypatch.setattr(mjpeg.cv2, "imdecode", imdecode)
    async with (
        _serve_parts([_jpeg()]) as url,  # small parts too (were decoded on the loop before)
        open_camera(_cfg(url)) as source,
    ):
        for _ in range(3):
            await source.recv()
        assert source.latest() is not None
    assert len(threads) == 3 and threading.get_ident() not in threads


async def test_the_pixel_limit_is_configurable_and_drops_are_logged_at_a_bounded_rate(caplog):
    async with (
        _serve_parts([_jpeg(32, 16)], fps_hz=200) as url,
        open_camera(_cfg(url, stall_timeout_s=0.5, max_frame_pixels=32 * 16 - 1)) as source,
    ):
        with pytest.raises(CameraStalledError):
            await source.recv()  # every part is over the limit: nothing is ever delivered
        assert source.oversized_frames >= 5
    drops = [r for r in caplog.records if "dropped a frame" in r.getMessage()]
    assert len(drops) == 1
    with pytest.raises(ValueError, match="max_frame_pixels"):
        parse_camera_config({"kind": "mjpeg", "max_frame_pixels": 0})
