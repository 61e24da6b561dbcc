"""Frames from a flight log, at the recorded pace or as fast as the consumer takes them.

Reads the log's image channel (JPEG ``foxglove.CompressedImage`` messages written by the
recorder) in a thread. With ``restamp: false`` frames keep their recorded ``seq`` and capture
time (offline replay compares decisions by these); with ``restamp: true`` they are stamped with
the wall clock at delivery, so a live service can be fed from a log as if from a camera.
"""

from __future__ import annotations

import time
from collections.abc import Callable

from companion.camera.config import ReplayCameraConfig
from companion.camera.threaded import ThreadedSource, fit_size
from companion.errors import CameraError, CameraOpenError, LogReadError
from companion.types import Frame


class ReplaySource(ThreadedSource):
    """A ``CameraSource`` over a recorded flight log (see module docstring)."""

    def __init__(self, cfg: ReplayCameraConfig) -> None:
        super().__init__(f"replay {cfg.path}", cfg.stall_timeout_s, open_timeout_s=30.0)
        self.config = cfg

    def _start_blocking(self) -> None:
        from companion.recorder.reader import log_segments

        try:
            log_segments(self.config.path)
        except LogReadError as exc:
            raise CameraOpenError(f"camera {self.name}: {exc}") from exc

    def _produce(self, emit: Callable[[Frame], None], emit_wait: Callable[[Frame], bool]) -> None:
        from companion.recorder.reader import decode_image, read_log

        cfg = self.config
        first: tuple[float, float] | None = None  # (recorded t, monotonic t) of the first frame
        last_seq = -1
        delivered = 0
        for record in read_log(cfg.path, channels=[cfg.channel]):
            if self._stop.is_set():
                return
            msg = record.message
            try:
                image = decode_image(msg)
            except (LogReadError, KeyError, ValueError):
                self._decode_failures += 1
                continue
            if image.ndim != 3:
                self._decode_failures += 1
                continue
            t_rec_s = float(msg.get("t_capture_s", record.t_s))
            seq = int(msg.get("seq", last_seq + 1))
            if seq <= last_seq:
                seq = last_seq + 1
            last_seq = seq
            if cfg.pace == "realtime":
                if first is None:
                    first = (t_rec_s, time.monotonic())
                due = first[1] + (t_rec_s - first[0])
                if self._sleep(due - time.monotonic()):
                    return
            image = fit_size(image, cfg.expected_size)
            frame = Frame(seq, time.time() if cfg.restamp else t_rec_s, image)
            if cfg.pace == "fast":
                if not emit_wait(frame):
                    return
            else:
                emit(frame)
            delivered += 1
        if delivered == 0:
            raise CameraError(
                f"camera {self.name}: the log has no decodable frames on channel {cfg.channel!r}"
            )
