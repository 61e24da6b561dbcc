"""Reading flight logs: a directory of MCAP segments (or one .mcap file), in write order.

Tolerates what a killed writer leaves: a last segment without summary or footer, and a partly
written final chunk (everything before it is returned).
"""

from __future__ import annotations

import base64
import json
import logging
import struct
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any, NamedTuple

import cv2
import numpy as np
from mcap.exceptions import McapError
from mcap.records import Channel, Message
from mcap.stream_reader import StreamReader

from companion.errors import LogReadError
from companion.recorder.writer import SEGMENT_GLOB

_log = logging.getLogger(__name__)


class LogRecord(NamedTuple):
    """One logged message: channel name, wall time (s), decoded JSON message."""

    channel: str
    t_s: float
    message: dict[str, Any]


def log_segments(path: str | Path) -> list[Path]:
    """The MCAP files of a log: ``path`` itself if a file, else its segments in order."""
    p = Path(path)
    if p.is_file():
        return [p]
    if p.is_dir():
        files = sorted(p.glob(SEGMENT_GLOB)) or sorted(p.glob("*.mcap"))
        if files:
            return files
        raise LogReadError(f"flight log {p}: no .mcap files in this directory")
    raise LogReadError(f"flight log {p}: no such file or directory")


def _read_segment(path: Path, wanted: frozenset[str] | None) -> Iterator[LogRecord]:
    topics: dict[int, str] = {}
    with open(path, "rb") as f:
        reader = StreamReader(f, validate_crcs=True)
        try:
            for record in reader.records:
                if isinstance(record, Channel):
                    topics[record.id] = record.topic
                elif isinstance(record, Message):
                    topic = topics.get(record.channel_id)
                    if topic is None or (wanted is not None and topic not in wanted):
                        continue
                    yield LogRecord(topic, record.log_time / 1e9, json.loads(record.data))
        except (McapError, EOFError, struct.error, ValueError) as exc:
            # a truncated tail (killed writer) or a corrupt final chunk: keep what was read
            _log.info("flight log %s ends early (%s): reading stopped there", path, exc)
        except Exception as exc:  # zstd/lz4 errors on a torn chunk have library-specific types
            _log.info("flight log %s ends early (%s): reading stopped there", path, exc)


def read_log(path: str | Path, channels: Iterable[str] | None = None) -> Iterator[LogRecord]:
    """Every message of a log, in write order: ``(channel, t_s, message)``.

    ``channels``: only these channel names (all when None). Raises ``LogReadError`` if the log
    does not exist or holds no MCAP file; a damaged tail ends that segment's messages early.
    """
    wanted = frozenset(channels) if channels is not None else None
    for segment in log_segments(path):
        try:
            yield from _read_segment(segment, wanted)
        except OSError as exc:
            raise LogReadError(f"flight log {segment}: cannot read: {exc}") from exc


def decode_image(message: dict[str, Any]) -> np.ndarray:
    """The image of a CompressedImage message: BGR H x W x 3 uint8 (JPEG) or H x W uint8 (PNG)."""
    raw = np.frombuffer(base64.b64decode(message["data"]), dtype=np.uint8)
    flags = cv2.IMREAD_UNCHANGED if message.get("format") == "png" else cv2.IMREAD_COLOR
    image = cv2.imdecode(raw, flags)
    if image is None:
        raise LogReadError(f"image message (format {message.get('format')!r}) does not decode")
    return image


def decode_array(message: dict[str, Any]) -> np.ndarray:
    """The array of a ``log_array`` message: raw arrays exactly, PNG maps as float32
    0..value_max."""
    if message.get("format") == "png":
        image = decode_image(message)
        return image.astype(np.float32) * np.float32(message.get("value_max", 1.0) / 255.0)
    data = base64.b64decode(message["data"])
    return np.frombuffer(data, dtype=np.dtype(message["dtype"])).reshape(message["shape"]).copy()
