"""A minimal raw MJPEG-over-HTTP reader for tests: parses each part's headers itself."""

from __future__ import annotations

import asyncio
import contextlib
import socket
import time
from dataclasses import dataclass


@dataclass(frozen=True)
class Part:
    headers: dict[str, str]
    body: bytes
    t_arrival_s: float  # time.time() when the part's body was complete

    @property
    def seq(self) -> int:
        return int(self.headers["x-frame-seq"])

    @property
    def t_capture_s(self) -> float:
        return float(self.headers["x-capture-time"])


class MjpegReader:
    def __init__(
        self,
        reader: asyncio.StreamReader,
        writer: asyncio.StreamWriter,
        response_headers: dict[str, str],
        status_line: str,
    ) -> None:
        self._reader = reader
        self._writer = writer
        self.response_headers = response_headers
        self.status_line = status_line

    @classmethod
    async def open(
        cls, host: str, port: int, path: str = "/stream.mjpg", sock: socket.socket | None = None
    ) -> MjpegReader:
        if sock is not None:
            reader, writer = await asyncio.open_connection(sock=sock)
        else:
            reader, writer = await asyncio.open_connection(host, port)
        writer.write(f"GET {path} HTTP/1.1\r\nHost: {host}\r\n\r\n".encode())
        await writer.drain()
        head = await reader.readuntil(b"\r\n\r\n")
        lines = head.decode("latin-1").split("\r\n")
        return cls(reader, writer, _headers(lines[1:]), lines[0])

    async def next_part(self) -> Part:
        line = await self._reader.readline()
        while line in (b"\r\n", b"\n"):
            line = await self._reader.readline()
        assert line.strip() == b"--frame", line
        head = await self._reader.readuntil(b"\r\n\r\n")
        headers = _headers(head.decode("latin-1").split("\r\n"))
        body = await self._reader.readexactly(int(headers["content-length"]))
        return Part(headers, body, time.time())

    async def close(self) -> None:
        self._writer.close()
        with contextlib.suppress(ConnectionError, OSError):
            await self._writer.wait_closed()


def _headers(lines: list[str]) -> dict[str, str]:
    out = {}
    for line in lines:
        if ":" in line:
            k, v = line.split(":", 1)
            out[k.strip().lower()] = v.strip()
    return out
