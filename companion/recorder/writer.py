"""The flight recorder: a writer thread behind a bounded, dropping queue, writing MCAP segments.

::

    rec = FlightRecorder.open("logs/run-0001")
    rec.log("/telemetry", t_s, {...})                 # never blocks; False if dropped
    rec.log_image("/camera/image", t_s, image_bgr, seq=frame.seq)
    rec.log_array("/evidence/map", t_s, evidence)     # 8-bit PNG, Foxglove-viewable
    rec.close()                                       # idempotent; flushes and finishes

Health: if writing fails (a full disk, ENOSPC; a removed directory; ...) the writer thread logs
the error once and stops; the flight goes on without a log. :attr:`FlightRecorder.error` then says
why (``None`` while healthy), ``log*`` return False (counted as dropped), and
:func:`recorder_status` (what the service's ``status`` shows) reports it.

Crash safety: the log is a directory of complete-or-truncated MCAP segments
(``segment-000001.mcap``, ...). The open segment's chunk is closed and written every
``flush_interval_s``; a new segment starts every ``segment_s``. After a SIGKILL, every segment but
the last is complete, and the last one is readable up to its last flush (``read_log`` tolerates
the missing summary and footer).

``log*`` may be called from any thread or from the event loop; the arrays passed to
``log_image`` / ``log_array`` must not be modified afterwards (they are encoded later, on the
writer thread).
"""

from __future__ import annotations

import base64
import json
import logging
import queue
import threading
import time
from collections import Counter
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import cv2
import numpy as np
from mcap.writer import CompressionType, Writer

from companion.errors import RecorderError
from companion.recorder import channels
from companion.recorder.config import RecorderConfig

_log = logging.getLogger(__name__)

SEGMENT_GLOB = "segment-*.mcap"
PROFILE = ""  # plain MCAP with JSON messages (no ROS profile)
LIBRARY = "neuromorphic-companion"


@dataclass(frozen=True, slots=True)
class RecorderStats:
    """Counters since ``open()``: accepted into the queue, written, dropped (queue full)."""

    enqueued: int
    written: int
    dropped: int
    dropped_by_channel: dict[str, int] = field(default_factory=dict)
    segments: int = 0
    encode_errors: int = 0
    #: Why the writer stopped (e.g. ``"OSError: [Errno 28] No space left on device"``), or None.
    error: str | None = None


def _stamp(t_s: float) -> dict[str, int]:
    sec = int(t_s // 1)
    return {"sec": sec, "nsec": int(round((t_s - sec) * 1e9)) % 1_000_000_000}


def encode_image_message(t_s: float, image_bgr: np.ndarray, quality: int, max_width_px: int,
                         seq: int | None = None, t_capture_s: float | None = None,
                         frame_id: str = "camera") -> dict[str, Any]:
    """A foxglove.CompressedImage-shaped dict with a JPEG of ``image_bgr`` (H x W x 3 uint8),
    reduced with INTER_AREA when wider than ``max_width_px``."""
    h, w = image_bgr.shape[:2]
    if w > max_width_px:
        new_h = max(1, round(h * max_width_px / w))
        image_bgr = cv2.resize(image_bgr, (max_width_px, new_h), interpolation=cv2.INTER_AREA)
    ok, buf = cv2.imencode(".jpg", image_bgr, [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise ValueError(f"JPEG encoding failed for an image of shape {image_bgr.shape}")
    msg: dict[str, Any] = {
        "timestamp": _stamp(t_s),
        "frame_id": frame_id,
        "format": "jpeg",
        "data": base64.b64encode(buf.tobytes()).decode("ascii"),
    }
    if seq is not None:
        msg["seq"] = int(seq)
    if t_capture_s is not None:
        msg["t_capture_s"] = float(t_capture_s)
    return msg


def encode_array_message(t_s: float, array: np.ndarray, encoding: Literal["png", "raw"],
                         value_max: float = 1.0) -> dict[str, Any]:
    """``png``: a 2-D array as an 8-bit PNG (0..value_max -> 0..255) in a
    foxglove.CompressedImage-shaped dict; ``raw``: any array as little-endian bytes
    (companion.Array)."""
    a = np.asarray(array)
    if encoding == "raw":
        a = np.ascontiguousarray(a, dtype=a.dtype.newbyteorder("<"))
        return {
            "timestamp": _stamp(t_s),
            "shape": list(a.shape),
            "dtype": a.dtype.str,
            "data": base64.b64encode(a.tobytes()).decode("ascii"),
        }
    if a.ndim != 2:
        raise ValueError(f"png arrays must be 2-D (H x W), got shape {a.shape}")
    scaled = np.nan_to_num(a.astype(np.float32) * (255.0 / value_max), nan=0.0)
    ok, buf = cv2.imencode(".png", np.clip(np.rint(scaled), 0, 255).astype(np.uint8))
    if not ok:
        raise ValueError(f"PNG encoding failed for an array of shape {a.shape}")
    return {
        "timestamp": _stamp(t_s),
        "frame_id": "evidence",
        "format": "png",
        "data": base64.b64encode(buf.tobytes()).decode("ascii"),
        "value_max": float(value_max),
    }


_COMPRESSION = {
    "zstd": CompressionType.ZSTD,
    "lz4": CompressionType.LZ4,
    "none": CompressionType.NONE,
}


class _Segment:
    """One open MCAP file with lazily registered schemas and channels."""

    def __init__(self, path: Path, config: RecorderConfig) -> None:
        self.path = path
        self._file = open(path, "wb")  # noqa: SIM115 (closed in finish())
        self._writer = Writer(
            self._file,
            chunk_size=config.chunk_size_bytes,
            compression=_COMPRESSION[config.compression],
        )
        self._writer.start(profile=PROFILE, library=LIBRARY)
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._seq: Counter[str] = Counter()
        self.started_monotonic = time.monotonic()

    def _channel_id(self, channel: str) -> int:
        cid = self._channels.get(channel)
        if cid is None:
            name, schema = channels.schema_for(channel)
            sid = self._schemas.get(name)
            if sid is None:
                sid = self._writer.register_schema(
                    name=name, encoding="jsonschema", data=json.dumps(schema).encode()
                )
                self._schemas[name] = sid
            cid = self._writer.register_channel(
                topic=channel, message_encoding="json", schema_id=sid
            )
            self._channels[channel] = cid
        return cid

    def write(self, channel: str, t_s: float, payload: bytes) -> None:
        t_ns = max(0, int(round(t_s * 1e9)))
        self._seq[channel] += 1
        self._writer.add_message(
            channel_id=self._channel_id(channel),
            log_time=t_ns,
            publish_time=t_ns,
            data=payload,
            sequence=self._seq[channel] & 0xFFFFFFFF,
        )

    def flush(self) -> None:
        self._writer.flush()

    def finish(self) -> None:
        try:
            self._writer.finish()
        finally:
            self._file.close()


_STOP = object()


class FlightRecorder:
    """Writes a flight log directory; see the module docstring."""

    def __init__(self, path: Path, config: RecorderConfig) -> None:
        self.path = path
        self.config = config
        self._queue: queue.Queue[Any] = queue.Queue(maxsize=config.queue_size)
        self._lock = threading.Lock()
        self._enqueued = 0
        self._written = 0
        self._encode_errors = 0
        self._dropped: Counter[str] = Counter()
        self._segments = 0
        self._closed = False
        self._error: str | None = None
        self._segment: _Segment | None = None
        self._thread = threading.Thread(target=self._run, name="flight-recorder", daemon=True)

    @classmethod
    def open(cls, path: str | Path, config: RecorderConfig | None = None) -> FlightRecorder:
        """Create the log directory ``path`` (its parents too) and start the writer thread.

        Raises ``RecorderError`` if ``path`` exists and already holds segments, or cannot be
        created.
        """
        config = config or RecorderConfig()
        p = Path(path)
        try:
            p.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise RecorderError(f"flight log {p}: cannot create the directory: {exc}") from exc
        if any(p.glob(SEGMENT_GLOB)):
            raise RecorderError(f"flight log {p}: already holds a log; choose a new directory")
        rec = cls(p, config)
        rec._segment = rec._new_segment()  # fail here, in the caller, if not writable
        rec._thread.start()
        return rec

    # ---- producer side (any thread, never blocks) -------------------------------------------

    def _offer(self, channel: str, item: tuple[Any, ...]) -> bool:
        with self._lock:
            if self._closed:
                return False
            if self._error is not None:  # the writer stopped: nothing will be written
                self._dropped[channel] += 1
                return False
        try:
            self._queue.put_nowait(item)
        except queue.Full:
            with self._lock:
                self._dropped[channel] += 1
            return False
        with self._lock:
            self._enqueued += 1
        return True

    def log(self, channel: str, t_s: float, message: Mapping[str, Any]) -> bool:
        """Queue a JSON message on ``channel`` at wall time ``t_s``; False if dropped."""
        return self._offer(channel, ("json", channel, float(t_s), message))

    def log_image(self, channel: str, t_s: float, image_bgr: np.ndarray,
                  quality: int | None = None, *, seq: int | None = None,
                  t_capture_s: float | None = None) -> bool:
        """Queue a BGR image (H x W x 3 uint8) to be stored as JPEG; False if dropped."""
        q = self.config.jpeg_quality if quality is None else int(quality)
        return self._offer(channel, ("image", channel, float(t_s), image_bgr, q, seq, t_capture_s))

    def log_array(self, channel: str, t_s: float, array: np.ndarray, *,
                  encoding: Literal["png", "raw"] = "png", value_max: float = 1.0) -> bool:
        """Queue an array: ``png`` (2-D, 8-bit, 0..value_max, viewable in Foxglove) or ``raw``
        (exact float bytes, any shape); False if dropped."""
        if encoding not in ("png", "raw"):
            raise ValueError(f"encoding must be 'png' or 'raw', got {encoding!r}")
        return self._offer(channel, ("array", channel, float(t_s), array, encoding, value_max))

    def flush(self, timeout_s: float = 5.0) -> bool:
        """Wait until everything queued so far is written and flushed to the file.

        Returns False on timeout, when closed or after the writer stopped on an error. Blocks:
        not for the control loop.
        """
        if self.error is not None:
            return False
        done = threading.Event()
        try:
            self._queue.put(("flush", done), timeout=timeout_s)
        except queue.Full:
            return False
        return done.wait(timeout_s)

    def stats(self) -> RecorderStats:
        with self._lock:
            return RecorderStats(
                enqueued=self._enqueued,
                written=self._written,
                dropped=sum(self._dropped.values()),
                dropped_by_channel=dict(self._dropped),
                segments=self._segments,
                encode_errors=self._encode_errors,
                error=self._error,
            )

    @property
    def error(self) -> str | None:
        """Why the recorder stopped writing (the flight goes on without a log); None while it
        records (and after a normal ``close()``)."""
        with self._lock:
            return self._error

    @property
    def healthy(self) -> bool:
        """True while the recorder writes (False once it stopped on an error)."""
        return self.error is None

    def close(self, timeout_s: float = 10.0) -> None:
        """Write what is queued, finish the segment, stop the thread. Idempotent."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
        if self._thread.is_alive():
            self._queue.put(_STOP)
            self._thread.join(timeout_s)
        elif self._segment is not None:  # never started
            self._segment.finish()
            self._segment = None

    def __enter__(self) -> FlightRecorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ---- writer thread ----------------------------------------------------------------------

    def _new_segment(self) -> _Segment:
        self._segments += 1
        path = self.path / f"segment-{self._segments:06d}.mcap"
        try:
            return _Segment(path, self.config)
        except OSError as exc:
            raise RecorderError(f"flight log {path}: cannot write: {exc}") from exc

    def _encode(self, item: tuple[Any, ...]) -> tuple[str, float, bytes]:
        kind, channel, t_s = item[0], item[1], item[2]
        if kind == "json":
            message = item[3]
        elif kind == "image":
            message = encode_image_message(
                t_s, item[3], item[4], self.config.image_max_width_px, item[5], item[6]
            )
        else:
            message = encode_array_message(t_s, item[3], item[4], item[5])
        return channel, t_s, json.dumps(message, separators=(",", ":")).encode()

    def _write_stats(self, segment: _Segment) -> None:
        s = self.stats()
        msg = {
            "written": s.written,
            "dropped": s.dropped,
            "dropped_by_channel": s.dropped_by_channel,
        }
        segment.write(channels.RECORDER_STATS, time.time(), json.dumps(msg).encode())

    def _run(self) -> None:
        cfg = self.config
        segment = self._segment
        if segment is None:
            raise RuntimeError("_run: expected segment is not None")
        next_flush = time.monotonic() + cfg.flush_interval_s
        try:
            while True:
                timeout = max(0.0, next_flush - time.monotonic())
                try:
                    item = self._queue.get(timeout=timeout)
                except queue.Empty:
                    item = None
                if item is _STOP:
                    break
                if isinstance(item, tuple) and item[0] == "flush":
                    segment.flush()
                    item[1].set()
                    next_flush = time.monotonic() + cfg.flush_interval_s
                    continue
                if item is not None:
                    try:
                        channel, t_s, payload = self._encode(item)
                    except (ValueError, TypeError, cv2.error) as exc:
                        with self._lock:
                            self._encode_errors += 1
                        _log.warning("recorder: cannot encode a %s message: %s", item[1], exc)
                    else:
                        segment.write(channel, t_s, payload)
                        with self._lock:
                            self._written += 1
                now = time.monotonic()
                if now >= next_flush:
                    segment.flush()
                    next_flush = now + cfg.flush_interval_s
                if now - segment.started_monotonic >= cfg.segment_s:
                    self._write_stats(segment)
                    segment.finish()
                    segment = self._segment = self._new_segment()
            # drain what was queued before close()
            while True:
                try:
                    item = self._queue.get_nowait()
                except queue.Empty:
                    break
                if isinstance(item, tuple) and item[0] == "flush":
                    item[1].set()
                elif item is not _STOP:
                    channel, t_s, payload = self._encode(item)
                    segment.write(channel, t_s, payload)
                    with self._lock:
                        self._written += 1
            self._write_stats(segment)
        except Exception as exc:  # the recorder must never take the service down
            with self._lock:
                self._error = f"{type(exc).__name__}: {exc}"
            _log.exception("flight recorder stopped on an error; the log ends here")
            self._discard_queue()
        finally:
            try:
                segment.finish()
            except Exception:
                _log.exception("flight recorder: could not finish %s", segment.path)
            self._segment = None

    def _discard_queue(self) -> None:
        """After a failure: empty the queue (so producers see no backlog) and wake flushers."""
        while True:
            try:
                item = self._queue.get_nowait()
            except queue.Empty:
                return
            if isinstance(item, tuple) and item[0] == "flush":
                item[1].set()
            elif item is not _STOP:
                with self._lock:
                    self._dropped[item[1]] += 1


def recorder_status(recorder: object) -> dict[str, Any]:
    """The recorder's health for the service's ``status``: ``{"ok": bool, "error": str|None,
    "written": int|None, "dropped": int|None}``. Works for any recorder: one without ``stats()``
    (a null or in-memory recorder) is reported ok."""
    stats = getattr(recorder, "stats", None)
    s = stats() if callable(stats) else None
    if not isinstance(s, RecorderStats):
        return {"ok": True, "error": None, "written": None, "dropped": None}
    return {"ok": s.error is None, "error": s.error, "written": s.written, "dropped": s.dropped}
