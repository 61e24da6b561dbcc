"""The MJPEG stream: OpenCV/FFmpeg opens it and sees the target; the part headers carry the
sequence number and capture time; several clients; a slow client gets the newest frame."""

from __future__ import annotations

import asyncio
import http.client
import math
import socket
import threading
import time

import cv2
import numpy as np
import pytest

from sitl.pose import Pose
from sitl.render import Renderer
from sitl.scenario import load_scenario
from sitl.stream import JpegFrame, MjpegServer, encode_jpeg
from sitl.world import World

from .mjpeg_client import MjpegReader


def _sym2_frame() -> tuple[np.ndarray, list[tuple[int, int]]]:
    s = load_scenario("sym2")
    pose = Pose((0.0, 0.0, -2.5), 0.0)
    img = Renderer(s.camera, World(s)).render(0.0, pose)
    f = s.camera.width_px / 2 / math.tan(math.radians(s.camera.hfov_deg) / 2)
    centres = []
    for t in s.targets:  # forward camera, level pose: x = north, y = east, z = down
        x, y, z = (np.array(t.position_ned_m) - np.array(pose.position_ned_m)).tolist()
        centres.append((round(72 + f * z / x - 0.5), round(128 + f * y / x - 0.5)))
    return img, centres


async def _publish_forever(server: MjpegServer, img: np.ndarray, stop: asyncio.Event) -> None:
    seq = 0
    while not stop.is_set():
        seq += 1
        server.publish(seq, time.time(), img)
        await asyncio.sleep(1 / 30)


def _is_green(bgr: np.ndarray) -> bool:
    b, g, r = (int(x) for x in bgr)
    return g > 120 and g > 2 * r and g > 2 * b


async def test_opencv_ffmpeg_opens_the_stream_and_sees_the_targets(server: MjpegServer) -> None:
    img, centres = _sym2_frame()
    stop = asyncio.Event()
    async with asyncio.TaskGroup() as tg:
        tg.create_task(_publish_forever(server, img, stop))

        def grab() -> list[np.ndarray]:
            cap = cv2.VideoCapture(server.url, cv2.CAP_FFMPEG)
            try:
                assert cap.isOpened(), f"cv2.VideoCapture could not open {server.url}"
                frames = []
                for _ in range(3):
                    ok, frame = cap.read()
                    assert ok
                    frames.append(frame)
                return frames
            finally:
                cap.release()

        try:
            frames = await asyncio.wait_for(asyncio.to_thread(grab), 30)
        finally:
            stop.set()
    for frame in frames:
        assert frame.shape == (144, 256, 3)
        for row, col in centres:
            assert _is_green(frame[row, col]), (row, col, frame[row, col])
        assert not _is_green(frame[72, 128])  # between the two targets: background


async def test_part_headers_carry_seq_and_capture_time(server: MjpegServer) -> None:
    img, _ = _sym2_frame()
    reader = await MjpegReader.open("127.0.0.1", server.port)
    try:
        assert " 200 " in reader.status_line
        assert (
            reader.response_headers["content-type"] == "multipart/x-mixed-replace; boundary=frame"
        )
        stamps = [1_700_000_000.125, 1_700_000_000.192, 1_700_000_000.259]
        parts = []
        for i, t in enumerate(stamps):
            server.publish(41 + i, t, img)
            parts.append(await asyncio.wait_for(reader.next_part(), 5))
        assert [p.seq for p in parts] == [41, 42, 43]
        assert [p.t_capture_s for p in parts] == pytest.approx(stamps, abs=1e-6)
        for p in parts:
            assert p.headers["content-type"] == "image/jpeg"
            decoded = cv2.imdecode(np.frombuffer(p.body, np.uint8), cv2.IMREAD_COLOR)
            assert decoded.shape == img.shape
    finally:
        await reader.close()


async def test_several_clients_get_the_same_frames(server: MjpegServer) -> None:
    img, _ = _sym2_frame()
    readers = [await MjpegReader.open("127.0.0.1", server.port) for _ in range(3)]
    try:
        await asyncio.sleep(0.05)
        server.publish(7, 123.5, img)
        parts = await asyncio.wait_for(asyncio.gather(*(r.next_part() for r in readers)), 5)
        assert {p.seq for p in parts} == {7}
        assert len({p.body for p in parts}) == 1
    finally:
        for r in readers:
            await r.close()


async def test_slow_client_gets_the_newest_frame_not_a_backlog(server: MjpegServer) -> None:
    """A client that stops reading while 200 frames are published then receives only what its
    socket buffers held plus the newest frame: no unbounded queue."""
    rng = np.random.default_rng(3)
    noisy = [rng.integers(0, 256, (144, 256, 3), dtype=np.uint8) for _ in range(4)]  # big JPEGs
    sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 16 * 1024)  # keep the kernel out of it
    sock.connect(("127.0.0.1", server.port))
    reader = await MjpegReader.open("127.0.0.1", server.port, sock=sock)
    try:
        n = 200
        for seq in range(1, n + 1):
            server.publish(seq, float(seq), noisy[seq % 4])
            await asyncio.sleep(0)  # let the server task run; the client reads nothing
        await asyncio.sleep(0.2)
        seqs = []
        while True:
            part = await asyncio.wait_for(reader.next_part(), 5)
            seqs.append(part.seq)
            if part.seq == n:
                break
        assert seqs == sorted(seqs)
        assert len(seqs) < n / 5, f"client received a backlog of {len(seqs)} frames: {seqs}"
    finally:
        await reader.close()


async def test_snapshot_and_errors(server: MjpegServer) -> None:
    def get(path: str, method: str = "GET") -> tuple[int, dict[str, str], bytes]:
        conn = http.client.HTTPConnection("127.0.0.1", server.port, timeout=5)
        try:
            conn.request(method, path)
            resp = conn.getresponse()
            return resp.status, {k.lower(): v for k, v in resp.getheaders()}, resp.read()
        finally:
            conn.close()

    status, _, _ = await asyncio.to_thread(get, "/frame.jpg")
    assert status == 503  # nothing published yet
    img, _ = _sym2_frame()
    server.publish(5, 99.25, img)
    status, headers, body = await asyncio.to_thread(get, "/frame.jpg")
    assert status == 200 and headers["content-type"] == "image/jpeg"
    assert headers["x-frame-seq"] == "5" and float(headers["x-capture-time"]) == 99.25
    assert cv2.imdecode(np.frombuffer(body, np.uint8), cv2.IMREAD_COLOR).shape == img.shape
    assert (await asyncio.to_thread(get, "/nope"))[0] == 404
    assert (await asyncio.to_thread(get, "/frame.jpg", "POST"))[0] == 405


async def test_publish_from_another_thread(server: MjpegServer) -> None:
    reader = await MjpegReader.open("127.0.0.1", server.port)
    try:
        await asyncio.sleep(0.05)
        jpeg = encode_jpeg(np.zeros((8 * 2, 8 * 2, 3), np.uint8))
        th = threading.Thread(target=server.publish_jpeg, args=(JpegFrame(9, 1.0, jpeg),))
        th.start()
        th.join()
        part = await asyncio.wait_for(reader.next_part(), 5)
        assert part.seq == 9 and part.body == jpeg
    finally:
        await reader.close()


async def test_start_stop_idempotent_and_port_zero() -> None:
    a, b = MjpegServer(), MjpegServer()
    await a.start()
    await a.start()
    await b.start()
    try:
        assert a.host == "127.0.0.1"
        assert a.port and b.port and a.port != b.port
        assert a.url == f"http://127.0.0.1:{a.port}/stream.mjpg"
        # a streaming client is connected while the server stops
        r, w = await asyncio.open_connection("127.0.0.1", a.port)
        w.write(b"GET /stream.mjpg HTTP/1.1\r\nHost: x\r\n\r\n")
        await r.readuntil(b"\r\n\r\n")
    finally:
        await a.stop()
        await a.stop()
        await b.stop()
    assert await asyncio.wait_for(r.read(), 5) == b""  # the server closed it
    w.close()
    with pytest.raises(OSError):
        await asyncio.open_connection("127.0.0.1", a.port)
