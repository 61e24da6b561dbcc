"""A small MJPEG-over-HTTP server for tests and benchmarks (loopback only).

It speaks the SITL camera's format (``multipart/x-mixed-replace; boundary=frame``, parts with
``Content-Length``, ``X-Frame-Seq``, ``X-Capture-Time``) and can inject faults: parts that do not
decode, missing headers, no Content-Length, a dropped connection after N parts.
"""

from __future__ import annotations

import asyncio
import contextlib
import time
from collections.abc import AsyncIterator, Callable
from dataclasses import dataclass

import cv2
import numpy as np

BOUNDARY = "frame"


@dataclass(frozen=True)
class MjpegServerOptions:
    """``fps_hz``: part rate. ``corrupt_every``: every n-th part is not a JPEG (0: never).
    ``seq_headers``: send X-Frame-Seq / X-Capture-Time. ``content_length``: send it.
    ``close_after``: drop each connection after this many parts (0: never).
    ``max_parts``: stop after this many parts and send the closing delimiter (0: never).
    ``capture_time_offset_s``: added to the X-Capture-Time header (simulates camera latency)."""

    fps_hz: float = 100.0
    corrupt_every: int = 0
    seq_headers: bool = True
    content_length: bool = True
    close_after: int = 0
    max_parts: int = 0
    status: int = 200
    capture_time_offset_s: float = 0.0
    content_type: str = f"multipart/x-mixed-replace; boundary={BOUNDARY}"


def encode_jpeg(image_bgr: np.ndarray, quality: int = 90) -> bytes:
    ok, buf = cv2.imencode(".jpg", image_bgr, [cv2.IMWRITE_JPEG_QUALITY, quality])
    if not ok:
        raise ValueError("JPEG encoding failed")
    return buf.tobytes()


class MjpegServer:
    """Serves ``image_for(seq)`` images as an MJPEG stream; ``port`` is set once started."""

    def __init__(self, image_for: Callable[[int], np.ndarray],
                 options: MjpegServerOptions | None = None) -> None:
        self.image_for = image_for
        self.options = options or MjpegServerOptions()
        self.port = 0
        self.seq = 0  # next sequence number (shared by all connections, like a camera)
        self.connections = 0
        self._server: asyncio.Server | None = None
        self._handlers: set[asyncio.Task[None]] = set()

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}/stream.mjpg"

    async def _handle(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        opt = self.options
        self.connections += 1
        task = asyncio.current_task()
        if task is not None:
            self._handlers.add(task)
        try:
            while (await reader.readline()).strip():
                pass  # request line and headers
            writer.write(
                f"HTTP/1.0 {opt.status} OK\r\nContent-Type: {opt.content_type}\r\n"
                "Cache-Control: no-cache\r\n\r\n".encode()
            )
            sent = 0
            period_s = 1.0 / opt.fps_hz
            while True:
                seq = self.seq
                self.seq += 1
                if opt.corrupt_every and seq % opt.corrupt_every == opt.corrupt_every - 1:
                    body = b"\xff\xd8 this is not a jpeg " + bytes(64)
                else:
                    body = encode_jpeg(self.image_for(seq))
                head = f"--{BOUNDARY}\r\nContent-Type: image/jpeg\r\n"
                if opt.content_length:
                    head += f"Content-Length: {len(body)}\r\n"
                if opt.seq_headers:
                    t_s = time.time() + opt.capture_time_offset_s
                    head += f"X-Frame-Seq: {seq}\r\nX-Capture-Time: {t_s:.6f}\r\n"
                writer.write(head.encode() + b"\r\n" + body + b"\r\n")
                await writer.drain()
                sent += 1
                if opt.max_parts and sent >= opt.max_parts:
                    writer.write(f"--{BOUNDARY}--\r\n".encode())
                    await writer.drain()
                    return
                if opt.close_after and sent >= opt.close_after:
                    return
                await asyncio.sleep(period_s)
        except (ConnectionError, asyncio.IncompleteReadError):
            return
        except asyncio.CancelledError:
            return  # stop() cancels the handlers; end quietly (asyncio's stream callback logs)
        finally:
            if task is not None:
                self._handlers.discard(task)
            writer.close()
            with contextlib.suppress(Exception):
                await writer.wait_closed()

    async def start(self) -> None:
        self._server = await asyncio.start_server(self._handle, "127.0.0.1", 0)
        self.port = self._server.sockets[0].getsockname()[1]

    async def stop(self) -> None:
        if self._server is not None:
            self._server.close()
            handlers = list(self._handlers)
            for task in handlers:
                task.cancel()
            await asyncio.gather(*handlers, return_exceptions=True)
            await self._server.wait_closed()
            self._server = None


@contextlib.asynccontextmanager
async def serve_mjpeg(image_for: Callable[[int], np.ndarray],
                      options: MjpegServerOptions | None = None) -> AsyncIterator[MjpegServer]:
    """Run an :class:`MjpegServer` on a free 127.0.0.1 port for the duration of the block."""
    server = MjpegServer(image_for, options)
    await server.start()
    try:
        yield server
    finally:
        await server.stop()
