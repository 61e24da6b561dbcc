"""The SITL camera stream: MJPEG over HTTP, as many IP cameras serve it.

``GET /stream.mjpg`` answers ``multipart/x-mixed-replace; boundary=frame``; every part carries
``Content-Type: image/jpeg``, ``Content-Length``, ``X-Frame-Seq`` (int) and ``X-Capture-Time``
(float seconds, ``time.time()`` when the frame was rendered). ``cv2.VideoCapture(url,
cv2.CAP_FFMPEG)`` opens it. ``GET /frame.jpg`` returns the latest frame alone (same ``X-``
headers). Any number of clients; each gets the newest frame when it is ready for one, so a slow
client skips frames instead of buffering them (at most one frame plus the socket's buffer is
queued per client). Binds 127.0.0.1 by default; port 0 picks a free port (see ``port``).
"""

from __future__ import annotations

import asyncio
import contextlib
import socket
import threading
from dataclasses import dataclass

import cv2
import numpy as np

__all__ = ["BOUNDARY", "JpegFrame", "MjpegServer", "encode_jpeg"]

BOUNDARY = "frame"
_REQUEST_TIMEOUT_S = 5.0
_SEND_BUFFER_BYTES = 64 * 1024


@dataclass(frozen=True)
class JpegFrame:
    """One encoded frame: ``seq`` (sequence number), ``t_capture_s`` (time.time() at render),
    ``jpeg`` (the bytes as sent; possibly damaged on purpose by a fault)."""

    seq: int
    t_capture_s: float
    jpeg: bytes


def encode_jpeg(image_bgr: np.ndarray, quality: int = 90) -> bytes:
    """JPEG bytes of an (H, W, 3) uint8 BGR image."""
    if image_bgr.dtype != np.uint8 or image_bgr.ndim != 3 or image_bgr.shape[2] != 3:
        raise ValueError(
            f"image must be (H, W, 3) uint8 BGR (got {image_bgr.shape} {image_bgr.dtype})"
        )
    ok, buf = cv2.imencode(".jpg", image_bgr, [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise ValueError("JPEG encoding failed")
    return buf.tobytes()


def _part_header(frame: JpegFrame) -> bytes:
    return (
        f"--{BOUNDARY}\r\n"
        "Content-Type: image/jpeg\r\n"
        f"Content-Length: {len(frame.jpeg)}\r\n"
        f"X-Frame-Seq: {frame.seq}\r\n"
        f"X-Capture-Time: {frame.t_capture_s:.6f}\r\n"
        "\r\n"
    ).encode("ascii")


class MjpegServer:
    """MJPEG-over-HTTP server on asyncio. ``start()``/``stop()`` are idempotent; ``publish`` may
    be called from the event loop or from any other thread."""

    def __init__(self, host: str = "127.0.0.1", port: int = 0, jpeg_quality: int = 90) -> None:
        self.host = host
        self._requested_port = port
        self.jpeg_quality = jpeg_quality
        self._server: asyncio.Server | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._latest: JpegFrame | None = None
        self._lock = threading.Lock()
        self._wakeups: set[asyncio.Event] = set()
        self._clients: set[asyncio.Task[None]] = set()
        self._writers: set[asyncio.StreamWriter] = set()
        self.port: int | None = None
        self.frames_published = 0
        self._closing = False

    @property
    def url(self) -> str:
        """The stream URL (after ``start()``)."""
        if self.port is None:
            raise RuntimeError("MjpegServer is not started")
        return f"http://{self.host}:{self.port}/stream.mjpg"

    @property
    def snapshot_url(self) -> str:
        if self.port is None:
            raise RuntimeError("MjpegServer is not started")
        return f"http://{self.host}:{self.port}/frame.jpg"

    @property
    def latest(self) -> JpegFrame | None:
        with self._lock:
            return self._latest

    async def start(self) -> None:
        if self._server is not None:
            return
        self._loop = asyncio.get_running_loop()
        self._server = await asyncio.start_server(
            self._on_client, self.host, self._requested_port, reuse_address=True
        )
        self.port = int(self._server.sockets[0].getsockname()[1])

    async def stop(self) -> None:
        server, self._server = self._server, None
        if server is None:
            return
        server.close()
        self._closing = True
        self._wake_all()
        for writer in list(self._writers):
            writer.close()
        if self._clients:
            _, pending = await asyncio.wait(list(self._clients), timeout=2.0)
            for task in pending:  # a client stuck beyond the closed socket: last resort
                task.cancel()
            if pending:
                await asyncio.gather(*pending, return_exceptions=True)
        self._closing = False
        with contextlib.suppress(Exception):
            await asyncio.wait_for(server.wait_closed(), 2.0)

    async def __aenter__(self) -> MjpegServer:
        await self.start()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.stop()

    def publish(self, seq: int, t_capture_s: float, image_bgr: np.ndarray) -> None:
        """Encode ``image_bgr`` ((H, W, 3) uint8 BGR) and make it the latest frame."""
        self.publish_jpeg(JpegFrame(seq, t_capture_s, encode_jpeg(image_bgr, self.jpeg_quality)))

    def publish_jpeg(self, frame: JpegFrame) -> None:
        """Make an already encoded frame the latest one and wake every client."""
        with self._lock:
            self._latest = frame
            self.frames_published += 1
        loop = self._loop
        if loop is None or loop.is_closed():
            return
        try:
            running = asyncio.get_running_loop()
        except RuntimeError:
            running = None
        if running is loop:
            self._wake_all()
        else:
            loop.call_soon_threadsafe(self._wake_all)

    def _wake_all(self) -> None:
        for event in self._wakeups:
            event.set()

    # ------------------------------------------------------------------------------ HTTP

    async def _on_client(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        task = asyncio.current_task()
        if task is None:
            raise RuntimeError("_on_client: expected task is not None")
        self._clients.add(task)
        self._writers.add(writer)
        sock = writer.get_extra_info("socket")
        if sock is not None:  # little kernel buffering: a slow client gets fresh frames
            with contextlib.suppress(OSError):
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, _SEND_BUFFER_BYTES)
        writer.transport.set_write_buffer_limits(high=_SEND_BUFFER_BYTES)
        try:
            await self._serve(reader, writer)
        except (ConnectionError, asyncio.IncompleteReadError, TimeoutError):
            pass
        except asyncio.CancelledError:
            raise
        finally:
            self._clients.discard(task)
            self._writers.discard(writer)
            writer.close()
            with contextlib.suppress(Exception):
                await asyncio.wait_for(writer.wait_closed(), 1.0)

    async def _serve(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        async with asyncio.timeout(_REQUEST_TIMEOUT_S):
            head = await reader.readuntil(b"\r\n\r\n")
        request_line = head.split(b"\r\n", 1)[0].decode("latin-1")
        parts = request_line.split()
        if len(parts) != 3:
            await self._reply(writer, 400, "Bad Request", b"malformed request line\n")
            return
        method, target = parts[0], parts[1].split("?", 1)[0]
        if method not in ("GET", "HEAD"):
            await self._reply(writer, 405, "Method Not Allowed", b"only GET\n", "Allow: GET\r\n")
            return
        if target == "/stream.mjpg":
            await self._stream(writer, head_only=method == "HEAD")
        elif target == "/frame.jpg":
            frame = self.latest
            if frame is None:
                await self._reply(writer, 503, "Service Unavailable", b"no frame yet\n")
                return
            extra = f"X-Frame-Seq: {frame.seq}\r\nX-Capture-Time: {frame.t_capture_s:.6f}\r\n"
            body = b"" if method == "HEAD" else frame.jpeg
            await self._reply(writer, 200, "OK", body, extra, "image/jpeg", len(frame.jpeg))
        elif target == "/":
            body = b"SITL camera: /stream.mjpg (MJPEG), /frame.jpg (latest frame)\n"
            await self._reply(writer, 200, "OK", body)
        else:
            await self._reply(writer, 404, "Not Found", b"try /stream.mjpg or /frame.jpg\n")

    async def _reply(
        self,
        writer: asyncio.StreamWriter,
        code: int,
        reason: str,
        body: bytes,
        extra_headers: str = "",
        content_type: str = "text/plain; charset=utf-8",
        length: int | None = None,
    ) -> None:
        head = (
            f"HTTP/1.1 {code} {reason}\r\n"
            f"Content-Type: {content_type}\r\n"
            f"Content-Length: {len(body) if length is None else length}\r\n"
            "Cache-Control: no-store\r\n"
            "Connection: close\r\n"
            f"{extra_headers}\r\n"
        )
        writer.write(head.encode("latin-1") + body)
        await writer.drain()

    async def _stream(self, writer: asyncio.StreamWriter, head_only: bool) -> None:
        writer.write(
            (
                "HTTP/1.1 200 OK\r\n"
                f"Content-Type: multipart/x-mixed-replace; boundary={BOUNDARY}\r\n"
                "Cache-Control: no-store\r\n"
                "Pragma: no-cache\r\n"
                "Connection: close\r\n"
                "\r\n"
            ).encode("ascii")
        )
        await writer.drain()
        if head_only:
            return
        wakeup = asyncio.Event()
        self._wakeups.add(wakeup)
        try:
            await self._send_parts(writer, wakeup)
        finally:
            self._wakeups.discard(wakeup)

    async def _send_parts(self, writer: asyncio.StreamWriter, wakeup: asyncio.Event) -> None:
        last: JpegFrame | None = None
        while not self._closing:
            frame = self.latest
            if frame is None or frame is last:
                wakeup.clear()
                if self.latest is last:
                    await wakeup.wait()
                continue
            last = frame
            # drain() blocks while the client is slow; frames published meanwhile replace
            # each other, and the client gets the newest one next.
            writer.write(_part_header(frame) + frame.jpeg + b"\r\n")
            await writer.drain()
