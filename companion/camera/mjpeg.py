"""MJPEG over HTTP (``multipart/x-mixed-replace``), read with asyncio streams.

This is the SITL camera's native reader, and works with most IP cameras and mjpg-streamer. Each
part may carry ``X-Frame-Seq`` (int) and ``X-Capture-Time`` (float, ``time.time()`` at capture);
without them the source numbers frames itself and stamps them with their arrival time.

A pump task reads parts continuously into the newest-frame slot
(:class:`~companion.camera.base.LatestSlot`, the one the thread-backed sources use), which keeps
only the newest (undecoded) JPEG; ``recv()`` decodes just the part it returns, so frames the
consumer skips cost no decoding. Before decoding, the JPEG's own header (its SOF marker) gives the
image size: a part declaring more than ``max_frame_pixels`` is dropped without being decoded (a
300-byte part can declare 30000 x 30000, which would take libjpeg many seconds and gigabytes).
Decoding always runs in a worker thread, never on the event loop. A part that does not decode or
is too large is dropped and counted (``stats().decode_failures``, with a rate-limited warning),
never delivered. When the connection fails or ends, the pump reconnects with bounded exponential
back-off.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import time
from dataclasses import dataclass
from urllib.parse import urlsplit

import cv2
import numpy as np

from companion.camera.base import (
    CameraStats,
    LatestSlot,
    OpenCloseContext,
    closed_error,
    not_open_error,
    stalled_error,
)
from companion.camera.config import MjpegCameraConfig
from companion.camera.threaded import fit_size
from companion.errors import CameraError, CameraOpenError, CameraStalledError
from companion.types import Frame

log = logging.getLogger(__name__)

MAX_HEADER_BYTES = 16 * 1024
MAX_PART_BYTES = 32 * 1024 * 1024
DROP_LOG_INTERVAL_S = 10.0  # at most one warning about dropped parts per this interval


@dataclass(frozen=True, slots=True)
class MjpegPart:
    """One received part: ``seq`` (made strictly increasing), capture time (s), JPEG bytes."""

    seq: int
    t_capture_s: float
    data: bytes


class StreamFormatError(Exception):
    """The HTTP response or a part is not what an MJPEG stream looks like."""


# Start-of-frame markers (ITU T.81 B.1.1.3): C0-CF except DHT (C4), JPG (C8) and DAC (CC).
_SOF_MARKERS = frozenset(range(0xC0, 0xD0)) - {0xC4, 0xC8, 0xCC}
_STANDALONE_MARKERS = frozenset({0x01, *range(0xD0, 0xD8)})  # TEM, RST0-7: no length field


def jpeg_size(data: bytes) -> tuple[int, int] | None:
    """(width, height) in pixels that a JPEG's SOF header declares, read without decoding; None
    when ``data`` is not a JPEG or ends before its SOF segment. Walks the marker segments from
    SOI (each is FF, marker, 2-byte big-endian length), so it costs O(number of segments)."""
    if len(data) < 4 or data[0] != 0xFF or data[1] != 0xD8:
        return None
    pos, n = 2, len(data)
    while pos + 4 <= n:
        if data[pos] != 0xFF:
            return None
        marker = data[pos + 1]
        if marker == 0xFF:  # fill byte
            pos += 1
            continue
        if marker in _STANDALONE_MARKERS:
            pos += 2
            continue
        if marker in (0xD9, 0xDA):  # EOI or SOS before any SOF
            return None
        length = (data[pos + 2] << 8) | data[pos + 3]
        if length < 2:
            return None
        if marker in _SOF_MARKERS:
            if pos + 9 > n:
                return None
            height = (data[pos + 5] << 8) | data[pos + 6]
            width = (data[pos + 7] << 8) | data[pos + 8]
            return width, height
        pos += 2 + length
    return None


async def read_response_head(reader: asyncio.StreamReader) -> tuple[int, dict[str, str]]:
    """Status code and headers (lower-case names) of an HTTP/1.x response."""
    status_line = await reader.readline()
    parts = status_line.decode("latin-1").split(None, 2)
    if len(parts) < 2 or not parts[0].startswith("HTTP/") or not parts[1].isdigit():
        raise StreamFormatError(f"not an HTTP response: {status_line[:80]!r}")
    return int(parts[1]), await read_headers(reader)


async def read_headers(reader: asyncio.StreamReader) -> dict[str, str]:
    """Header lines up to the empty line, as a dict with lower-case names."""
    headers: dict[str, str] = {}
    total = 0
    while True:
        line = await reader.readline()
        if not line:
            raise asyncio.IncompleteReadError(line, None)
        total += len(line)
        if total > MAX_HEADER_BYTES:
            raise StreamFormatError(f"headers longer than {MAX_HEADER_BYTES} bytes")
        text = line.decode("latin-1").strip()
        if not text:
            return headers
        name, sep, value = text.partition(":")
        if sep:
            headers[name.strip().lower()] = value.strip()


def multipart_boundary(content_type: str) -> bytes:
    """The boundary parameter of a ``multipart/...`` content type."""
    media, *params = (p.strip() for p in content_type.split(";"))
    if not media.lower().startswith("multipart/"):
        raise StreamFormatError(
            f"Content-Type is {content_type!r}, expected multipart/x-mixed-replace"
        )
    for param in params:
        key, _, value = param.partition("=")
        if key.strip().lower() == "boundary" and value.strip():
            return value.strip().strip('"').encode("latin-1")
    raise StreamFormatError(f"Content-Type {content_type!r} has no boundary parameter")


class MultipartReader:
    """Reads the parts of a ``multipart/x-mixed-replace`` body from an asyncio stream.

    Accepts ``--boundary`` delimiter lines (RFC 2046) and, as some cameras send, the bare
    boundary value. Uses Content-Length when present, else reads up to the next delimiter.
    """

    def __init__(self, reader: asyncio.StreamReader, boundary: bytes) -> None:
        self._reader = reader
        self._boundary = boundary
        self._delimiters = {b"--" + boundary, boundary}
        self._in_delimiter = False  # the previous body read consumed "\r\n--boundary"

    async def _line(self) -> bytes:
        line = await self._reader.readline()
        if not line:
            raise asyncio.IncompleteReadError(line, None)
        return line

    async def next_part(self) -> tuple[dict[str, str], bytes] | None:
        """The next part's headers and body; None at the closing delimiter."""
        if self._in_delimiter:
            self._in_delimiter = False
            if (await self._line()).strip().startswith(b"--"):
                return None
        else:
            while True:  # skip the preamble / the CRLF after the previous body
                line = await self._line()
                stripped = line.strip()
                if stripped in self._delimiters:
                    break
                if stripped.endswith(b"--") and stripped[:-2] in self._delimiters:
                    return None
                if len(line) > MAX_HEADER_BYTES:
                    raise StreamFormatError("garbage between parts")
        headers = await read_headers(self._reader)
        length = headers.get("content-length")
        if length is not None:
            if not length.isdigit() or int(length) > MAX_PART_BYTES:
                raise StreamFormatError(f"bad Content-Length {length!r}")
            return headers, await self._reader.readexactly(int(length))
        marker = b"\r\n--" + self._boundary
        body = await self._reader.readuntil(marker)
        self._in_delimiter = True
        return headers, body[: -len(marker)]


def _header_float(headers: dict[str, str], name: str) -> float | None:
    value = headers.get(name)
    if value is None:
        return None
    try:
        f = float(value)
    except ValueError:
        return None
    return f if np.isfinite(f) else None


def _header_int(headers: dict[str, str], name: str) -> int | None:
    value = headers.get(name)
    if value is None:
        return None
    try:
        return int(value)
    except ValueError:
        return None


class MjpegHttpSource(OpenCloseContext):
    """A ``CameraSource`` for MJPEG-over-HTTP streams (see module docstring)."""

    def __init__(self, cfg: MjpegCameraConfig) -> None:
        self.config = cfg
        url = urlsplit(cfg.url)
        if url.scheme != "http" or not url.hostname:
            raise CameraOpenError(f"camera mjpeg {cfg.url}: expected an http://host:port/path URL")
        self._host = url.hostname
        self._port = url.port or 80
        self._path = (url.path or "/") + (f"?{url.query}" if url.query else "")
        self._name = f"mjpeg {cfg.url}"
        self._pump_task: asyncio.Task[None] | None = None
        self._slot: LatestSlot[MjpegPart] | None = None
        self._last_seq = -1  # last taken from the slot
        self._last_part_seq = -1  # last received (for making header seqs monotonic)
        self._seq_offset = 0
        self._own_seq = -1
        self._latest: Frame | None = None
        self._decode_failures = 0
        self._oversized = 0
        self._last_drop_log_s: float | None = None
        self._reconnects = 0
        self._closed = False

    @property
    def name(self) -> str:
        return self._name

    # -- connection ----------------------------------------------------------------------------

    async def _connect(self) -> tuple[asyncio.StreamReader, asyncio.StreamWriter, bytes]:
        reader, writer = await asyncio.open_connection(self._host, self._port, limit=MAX_PART_BYTES)
        try:
            request = (
                f"GET {self._path} HTTP/1.1\r\nHost: {self._host}:{self._port}\r\n"
                "Accept: multipart/x-mixed-replace, image/jpeg\r\nConnection: close\r\n\r\n"
            )
            writer.write(request.encode("latin-1"))
            await writer.drain()
            status, headers = await read_response_head(reader)
            if status != 200:
                raise StreamFormatError(f"HTTP status {status}, expected 200")
            boundary = multipart_boundary(headers.get("content-type", ""))
        except BaseException:
            writer.close()
            raise
        return reader, writer, boundary

    async def open(self) -> None:
        """Connect and check the response is an MJPEG stream; CameraOpenError otherwise."""
        if self._closed:
            raise CameraOpenError(f"camera {self._name}: cannot reopen a closed source")
        if self._pump_task is not None:
            return
        try:
            async with asyncio.timeout(self.config.open_timeout_s):
                conn = await self._connect()
        except TimeoutError:
            raise CameraOpenError(
                f"camera {self._name}: no MJPEG response within {self.config.open_timeout_s:g} s "
                "(open_timeout_s)"
            ) from None
        except (OSError, asyncio.IncompleteReadError, StreamFormatError) as exc:
            raise CameraOpenError(
                f"camera {self._name}: cannot open the stream: {exc or type(exc).__name__}"
            ) from exc
        self._slot = LatestSlot(asyncio.get_running_loop())
        self._pump_task = asyncio.create_task(self._pump(conn), name=f"camera:{self._name}")

    async def _pump(self, conn: tuple[asyncio.StreamReader, asyncio.StreamWriter, bytes]) -> None:
        reconnect = self.config.reconnect
        while True:
            reader, writer, boundary = conn
            try:
                await self._read_parts(reader, boundary)
            except (OSError, asyncio.IncompleteReadError, asyncio.LimitOverrunError,
                    StreamFormatError):
                pass  # the stream broke: reconnect below
            finally:
                writer.close()
                with contextlib.suppress(Exception):
                    await writer.wait_closed()
            attempt = 0
            while True:
                if reconnect.max_attempts is not None and attempt >= reconnect.max_attempts:
                    self._put_error(CameraError(
                        f"camera {self._name}: lost, and {attempt} reconnection attempts failed "
                        "(reconnect.max_attempts); giving up"
                    ))
                    return
                await asyncio.sleep(reconnect.delay_s(attempt))
                attempt += 1
                try:
                    async with asyncio.timeout(self.config.open_timeout_s):
                        conn = await self._connect()
                except (TimeoutError, OSError, asyncio.IncompleteReadError, StreamFormatError):
                    continue
                self._reconnects += 1
                break

    async def _read_parts(self, reader: asyncio.StreamReader, boundary: bytes) -> None:
        parts = MultipartReader(reader, boundary)
        while True:
            part = await parts.next_part()
            if part is None:
                return
            headers, body = part
            t_arrival_s = time.time()
            header_seq = _header_int(headers, "x-frame-seq")
            if header_seq is None:
                self._own_seq = max(self._own_seq + 1, self._last_part_seq + 1)
                seq = self._own_seq
            else:
                seq = header_seq + self._seq_offset
                if seq <= self._last_part_seq:  # the server restarted its numbering
                    self._seq_offset = self._last_part_seq + 1 - header_seq
                    seq = self._last_part_seq + 1
            self._last_part_seq = seq
            t_capture_s = _header_float(headers, "x-capture-time")
            slot = self._slot
            if slot is not None:
                slot.put(MjpegPart(seq, t_arrival_s if t_capture_s is None else t_capture_s, body))

    def _put_error(self, error: CameraError) -> None:
        if self._slot is not None:
            self._slot.fail(error)

    # -- frames --------------------------------------------------------------------------------

    def _decode_sync(self, part: MjpegPart) -> Frame | None:
        """Decode one part (blocking: call it in a worker thread); None when it does not decode.
        Parts whose header declares more than ``max_frame_pixels`` are refused first."""
        size = jpeg_size(part.data)
        if size is not None and size[0] * size[1] > self.config.max_frame_pixels:
            self._oversized += 1
            self._warn_dropped(
                f"part {part.seq} declares {size[0]} x {size[1]} = {size[0] * size[1]} pixels; "
                f"allowed: at most camera.max_frame_pixels = {self.config.max_frame_pixels}")
            return None
        image = cv2.imdecode(np.frombuffer(part.data, dtype=np.uint8), cv2.IMREAD_COLOR)
        if image is None or image.ndim != 3 or image.shape[2] != 3:
            self._warn_dropped(f"part {part.seq} ({len(part.data)} bytes) does not decode")
            return None
        return Frame(part.seq, part.t_capture_s, fit_size(image, self.config.expected_size))

    def _warn_dropped(self, why: str) -> None:
        now = time.monotonic()
        if self._last_drop_log_s is None or now - self._last_drop_log_s >= DROP_LOG_INTERVAL_S:
            self._last_drop_log_s = now
            log.warning("camera %s: dropped a frame: %s (%d dropped so far)", self._name, why,
                        self._decode_failures + 1)

    async def recv(self) -> Frame:
        """The newest frame newer than the last one returned; CameraStalledError after
        ``stall_timeout_s`` without one."""
        slot = self._slot
        if self._pump_task is None or slot is None or self._closed:
            raise not_open_error(self._name)
        timeout_s = self.config.stall_timeout_s
        deadline_s = time.monotonic() + timeout_s
        while True:
            remaining_s = max(0.0, deadline_s - time.monotonic())
            try:
                part = await slot.get_newer(self._last_seq, remaining_s, self._name)
            except CameraStalledError:
                raise stalled_error(self._name, timeout_s, "the stream") from None
            self._last_seq = part.seq
            frame = await asyncio.to_thread(self._decode_sync, part)  # never on the event loop
            if frame is None:
                self._decode_failures += 1
                continue
            self._latest = frame
            return frame

    def latest(self) -> Frame | None:
        """The newest decoded frame (the one ``recv()`` returned last). Non-blocking: it never
        decodes on the caller's thread."""
        return self._latest

    def stats(self) -> CameraStats:
        """Counters since ``open()``; ``decode_failures`` includes the parts refused for their
        size (``oversized_frames`` alone)."""
        slot = self._slot
        if slot is None:
            return CameraStats()
        return CameraStats(
            frames_received=slot.received,
            frames_delivered=slot.delivered - self._decode_failures,
            frames_skipped=slot.skipped,
            decode_failures=self._decode_failures,
            reconnects=self._reconnects,
        )

    @property
    def oversized_frames(self) -> int:
        """Parts dropped undecoded because their header declared over ``max_frame_pixels``."""
        return self._oversized

    async def close(self) -> None:
        """Stop the pump and close the connection. Idempotent."""
        if self._closed:
            return
        self._closed = True
        self._put_error(closed_error(self._name))  # wakes a recv() waiting in another task
        task, self._pump_task = self._pump_task, None
        if task is not None:
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await task
