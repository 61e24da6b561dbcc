"""The camera-source seam: one small async interface, newest-frame semantics.

A source is opened once, then ``recv()`` returns the newest frame that is newer than the last
one it returned ("latest frame wins": frames the consumer was too slow to take are skipped, and
counted, never queued). ``latest()`` peeks without waiting. ``close()`` is idempotent.

Errors (all from :mod:`companion.errors`):

- ``CameraOpenError``: ``open()`` could not reach the camera; the message says which camera and why.
- ``CameraStalledError``: nothing new arrived within ``stall_timeout_s``. The source keeps trying
  to reconnect in the background, so a later ``recv()`` may succeed again.
- ``CameraError``: the source gave up (reconnection attempts exhausted) or was used before
  ``open()`` / after ``close()``.
- ``EndOfStream``: a finite source (video file, log replay) has no more frames.
"""

from __future__ import annotations

import asyncio
import contextlib
import threading
from dataclasses import dataclass
from typing import Generic, Protocol, Self, TypeVar, runtime_checkable

from companion.errors import CameraError, CameraStalledError
from companion.types import Frame


@dataclass(frozen=True, slots=True)
class CameraStats:
    """Counters of one source since ``open()``.

    ``frames_received``: frames produced by the device/stream. ``frames_delivered``: returned by
    ``recv()``. ``frames_skipped``: overwritten before anyone took them (latest frame wins).
    ``decode_failures``: parts/frames that could not be decoded (dropped, never delivered).
    ``reconnects``: successful reconnections after a failure.
    """

    frames_received: int = 0
    frames_delivered: int = 0
    frames_skipped: int = 0
    decode_failures: int = 0
    reconnects: int = 0


@runtime_checkable
class CameraSource(Protocol):
    """What the service needs from a camera."""

    @property
    def name(self) -> str:
        """Human-readable description of the camera (for logs and errors)."""
        ...

    async def open(self) -> None:
        """Connect; raises ``CameraOpenError`` saying which camera and why."""
        ...

    async def recv(self) -> Frame:
        """The newest frame newer than the last one returned (waits up to the stall timeout)."""
        ...

    def latest(self) -> Frame | None:
        """The newest frame received so far, without waiting (None before the first one)."""
        ...

    def stats(self) -> CameraStats:
        """Counters since ``open()``."""
        ...

    async def close(self) -> None:
        """Release the camera. Idempotent; safe to call when ``open()`` failed."""
        ...


class _HasSeq(Protocol):
    @property
    def seq(self) -> int: ...


_Item = TypeVar("_Item", bound=_HasSeq)


class LatestSlot(Generic[_Item]):
    """A one-frame slot filled by a producer (thread or task), read by one asyncio consumer.

    Holds one item with a ``seq``: a decoded :class:`Frame` (``LatestSlot[Frame]``, the
    thread-backed sources) or an undecoded part (the MJPEG source, which decodes only what it
    delivers).

    The producer calls :meth:`put` (thread-safe); the consumer awaits :meth:`get_newer`. A frame
    that is replaced before being taken is counted in ``skipped``. The producer can end the
    stream with :meth:`fail` (the error is raised to the consumer once the slot holds nothing
    newer). Bound to the event loop that created it.
    """

    def __init__(self, loop: asyncio.AbstractEventLoop | None = None) -> None:
        self._loop = loop or asyncio.get_running_loop()
        self._lock = threading.Lock()
        self._frame: _Item | None = None
        self._taken_seq = -1
        self._error: BaseException | None = None
        self._event = asyncio.Event()
        self._space = threading.Condition(self._lock)
        self.received = 0
        self.skipped = 0
        self.delivered = 0

    def _wake(self) -> None:
        with contextlib.suppress(RuntimeError):  # a closed loop: nobody is waiting any more
            self._loop.call_soon_threadsafe(self._event.set)

    def put(self, frame: _Item) -> None:
        """Store ``frame`` as the newest one (thread-safe, never blocks)."""
        with self._lock:
            if self._frame is not None and self._frame.seq > self._taken_seq:
                self.skipped += 1
            self._frame = frame
            self.received += 1
        self._wake()

    def put_wait(self, frame: _Item, stop: threading.Event) -> bool:
        """Store ``frame`` once the previous one was taken (for "as fast as possible" replay).

        Blocks the calling (producer) thread; returns False if ``stop`` was set while waiting.
        """
        with self._space:
            while self._frame is not None and self._frame.seq > self._taken_seq:
                if stop.is_set():
                    return False
                self._space.wait(0.05)
            self._frame = frame
            self.received += 1
        self._wake()
        return True

    def fail(self, error: BaseException) -> None:
        """End the stream: the consumer gets ``error`` once nothing newer is pending."""
        with self._lock:
            self._error = error
        self._wake()

    def peek(self) -> _Item | None:
        with self._lock:
            return self._frame

    def _take(self, after_seq: int) -> _Item | None:
        with self._lock:
            frame = self._frame
            if frame is not None and frame.seq > after_seq:
                self._taken_seq = frame.seq
                self.delivered += 1
                self._space.notify_all()
                return frame
            if self._error is not None:
                raise self._error
            return None

    async def get_newer(self, after_seq: int, timeout_s: float, what: str) -> _Item:
        """The slot's frame once its seq exceeds ``after_seq``; ``CameraStalledError`` after
        ``timeout_s`` without one (``what`` names the camera in the message)."""
        try:
            async with asyncio.timeout(timeout_s):
                while True:
                    self._event.clear()
                    frame = self._take(after_seq)
                    if frame is not None:
                        return frame
                    await self._event.wait()
        except TimeoutError:
            raise stalled_error(what, timeout_s, "the camera connection") from None


class OpenCloseContext:
    """``async with source:`` calls ``open()`` on entry and ``close()`` on exit (a base for
    sources that define both)."""

    async def open(self) -> None:
        raise NotImplementedError

    async def close(self) -> None:
        raise NotImplementedError

    async def __aenter__(self) -> Self:
        await self.open()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()


def stalled_error(name: str, timeout_s: float, check: str) -> CameraStalledError:
    """Nothing new within ``timeout_s``; ``check`` names what the user should look at."""
    return CameraStalledError(
        f"camera {name}: no new frame for {timeout_s:g} s (stall_timeout_s); "
        f"check {check} or raise stall_timeout_s"
    )


def not_open_error(name: str) -> CameraError:
    return CameraError(f"camera {name}: recv() called before open() or after close()")


def closed_error(name: str) -> CameraError:
    return CameraError(f"camera {name}: closed")
