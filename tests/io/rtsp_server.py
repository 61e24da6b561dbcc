"""A minimal RTSP server for tests (loopback only): one H.264 track, RTP interleaved in the RTSP
TCP connection (RFC 2326 section 10.12), RTCP sender reports on channel 1.

It speaks just what FFmpeg's RTSP client sends: OPTIONS, DESCRIBE, SETUP (TCP interleaved only;
UDP is refused with 461), PLAY, GET_PARAMETER (keep-alive) and TEARDOWN. Frames come from
``publish(image, t_capture_s)``, encoded and packetized by :class:`sitl.rtp.H264RtpSender`.
"""

from __future__ import annotations

import asyncio
import contextlib
import struct
from collections.abc import AsyncIterator

import numpy as np

from sitl.rtp import H264RtpSender

SDP = (
    "v=0\r\n"
    "o=- 0 0 IN IP4 127.0.0.1\r\n"
    "s=test camera\r\n"
    "c=IN IP4 127.0.0.1\r\n"
    "t=0 0\r\n"
    "m=video 0 RTP/AVP 96\r\n"
    "a=rtpmap:96 H264/90000\r\n"
    "a=fmtp:96 packetization-mode=1\r\n"
    "a=control:track0\r\n"
)


class _InterleavedSender(H264RtpSender):
    """Writes RTP (channel 0) and RTCP (channel 1) into the RTSP connections that are playing."""

    def __init__(self, sender_reports: bool) -> None:
        super().__init__("127.0.0.1", 9, sender_reports=sender_reports, report_interval_s=0.5)
        self._sock.close()
        self.writers: list[asyncio.StreamWriter] = []

    def _send(self, data: bytes, address: tuple[str, int]) -> None:
        channel = 0 if address == self.address else 1
        for writer in list(self.writers):
            if writer.is_closing():
                self.writers.remove(writer)
                continue
            writer.write(b"$" + struct.pack("!BH", channel, len(data)) + data)

    def close(self) -> None:
        pass


class RtspServer:
    """Serves one H.264 track at ``url`` (``rtsp://127.0.0.1:PORT/cam``) once started."""

    def __init__(self, *, sender_reports: bool = True) -> None:
        self.sender = _InterleavedSender(sender_reports)
        self.port = 0
        self.requests: list[str] = []
        self._server: asyncio.Server | None = None

    @property
    def url(self) -> str:
        return f"rtsp://127.0.0.1:{self.port}/cam"

    @property
    def playing(self) -> bool:
        return bool(self.sender.writers)

    def publish(self, image_bgr: np.ndarray, t_capture_s: float) -> None:
        if self.playing:
            self.sender.publish_image(image_bgr, t_capture_s)

    async def start(self) -> None:
        self._server = await asyncio.start_server(self._handle, "127.0.0.1", 0)
        self.port = self._server.sockets[0].getsockname()[1]

    async def stop(self) -> None:
        for writer in self.sender.writers:
            writer.close()
        if self._server is not None:
            self._server.close()
            await self._server.wait_closed()

    async def _handle(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        try:
            while True:
                head = await reader.readuntil(b"\r\n\r\n")
                if head.startswith(b"$"):  # interleaved data from the client (RTCP RR)
                    continue
                lines = head.decode("latin-1").split("\r\n")
                method, uri, _ = lines[0].split(" ", 2)
                headers = {k.strip().lower(): v.strip()
                           for k, _, v in (h.partition(":") for h in lines[1:] if h)}
                length = int(headers.get("content-length", "0"))
                if length:
                    await reader.readexactly(length)
                self.requests.append(method)
                self._reply(writer, method, uri, headers)
                await writer.drain()
                if method == "TEARDOWN":
                    break
        except (asyncio.IncompleteReadError, ConnectionError, asyncio.LimitOverrunError):
            pass
        finally:
            if writer in self.sender.writers:
                self.sender.writers.remove(writer)
            writer.close()
            with contextlib.suppress(ConnectionError):
                await writer.wait_closed()

    def _reply(self, writer: asyncio.StreamWriter, method: str, uri: str,
               headers: dict[str, str]) -> None:
        extra: dict[str, str] = {}
        body = ""
        status = "200 OK"
        if method == "OPTIONS":
            extra["Public"] = "OPTIONS, DESCRIBE, SETUP, PLAY, GET_PARAMETER, TEARDOWN"
        elif method == "DESCRIBE":
            extra["Content-Base"] = self.url + "/"
            extra["Content-Type"] = "application/sdp"
            body = SDP
        elif method == "SETUP":
            transport = headers.get("transport", "")
            if "TCP" not in transport.upper():
                status = "461 Unsupported Transport"
            else:
                extra["Transport"] = "RTP/AVP/TCP;unicast;interleaved=0-1"
                extra["Session"] = "12345678;timeout=60"
        elif method == "PLAY":
            extra["Session"] = "12345678"
            extra["Range"] = "npt=0.000-"
            self.sender.writers.append(writer)
        elif method not in ("GET_PARAMETER", "TEARDOWN"):
            status = "405 Method Not Allowed"
        lines = [f"RTSP/1.0 {status}", f"CSeq: {headers.get('cseq', '0')}"]
        lines += [f"{k}: {v}" for k, v in extra.items()]
        if body:
            lines.append(f"Content-Length: {len(body)}")
        writer.write(("\r\n".join(lines) + "\r\n\r\n" + body).encode("latin-1"))


@contextlib.asynccontextmanager
async def serve_rtsp(*, sender_reports: bool = True) -> AsyncIterator[RtspServer]:
    server = RtspServer(sender_reports=sender_reports)
    await server.start()
    try:
        yield server
    finally:
        await server.stop()
