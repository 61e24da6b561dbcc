"""Shared machinery of sources whose work blocks (OpenCV capture, log replay): a producer thread
fills a :class:`~companion.camera.base.LatestSlot`; ``recv()`` awaits it."""

from __future__ import annotations

import asyncio
import threading
from collections.abc import Callable

from companion.camera.base import (
    CameraStats,
    LatestSlot,
    OpenCloseContext,
    closed_error,
    not_open_error,
)
from companion.errors import CameraError, CameraOpenError
from companion.imaging import fit_size as fit_size  # re-exported for the sources
from companion.types import Frame

JOIN_TIMEOUT_S = 5.0


class ThreadedSource(OpenCloseContext):
    """Base of thread-backed sources. Subclasses implement :meth:`_start_blocking` (called in a
    worker thread by ``open()``; raises ``CameraOpenError``) and :meth:`_produce` (the capture
    thread's body: call ``emit(frame)`` or ``emit_wait(frame)`` per frame, return at the end of a
    finite stream or when ``self._stop`` is set, raise ``CameraError`` to end the stream)."""

    def __init__(self, name: str, stall_timeout_s: float, open_timeout_s: float) -> None:
        self._name = name
        self._stall_timeout_s = stall_timeout_s
        self._open_timeout_s = open_timeout_s
        self._slot: LatestSlot[Frame] | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._last_seq = -1
        self._decode_failures = 0
        self._reconnects = 0
        self._closed = False

    @property
    def name(self) -> str:
        return self._name

    # -- subclass hooks ------------------------------------------------------------------------

    def _start_blocking(self) -> None:
        raise NotImplementedError

    def _produce(self, emit: Callable[[Frame], None], emit_wait: Callable[[Frame], bool]) -> None:
        raise NotImplementedError

    def _release_blocking(self) -> None:
        """Release the underlying device (called once, in a worker thread)."""

    def _end_error(self) -> CameraError:
        """What recv() raises after ``_produce`` returned normally (finite sources)."""
        from companion.errors import EndOfStream

        return EndOfStream(f"camera {self._name}: end of stream")

    # -- CameraSource --------------------------------------------------------------------------

    async def open(self) -> None:
        if self._closed:
            raise CameraOpenError(f"camera {self._name}: cannot reopen a closed source")
        if self._thread is not None:
            return
        self._slot = LatestSlot(asyncio.get_running_loop())
        try:
            async with asyncio.timeout(self._open_timeout_s):
                await asyncio.to_thread(self._start_blocking)
        except TimeoutError:
            self._stop.set()
            raise CameraOpenError(
                f"camera {self._name}: not open after {self._open_timeout_s:g} s "
                "(open_timeout_s); is it connected and not used by another process?"
            ) from None
        self._thread = threading.Thread(target=self._thread_main, name=f"camera:{self._name}",
                                        daemon=True)
        self._thread.start()

    def _thread_main(self) -> None:
        slot = self._slot
        if slot is None:
            raise RuntimeError("_thread_main: expected slot is not None")
        try:
            self._produce(slot.put, lambda f: slot.put_wait(f, self._stop))
        except CameraError as exc:
            slot.fail(exc)
        except Exception as exc:  # keep the consumer informed whatever went wrong
            slot.fail(CameraError(f"camera {self._name}: capture thread failed: {exc!r}"))
        else:
            slot.fail(closed_error(self._name) if self._stop.is_set() else self._end_error())

    async def recv(self) -> Frame:
        if self._slot is None or self._thread is None or self._closed:
            raise not_open_error(self._name)
        frame = await self._slot.get_newer(self._last_seq, self._stall_timeout_s, self._name)
        self._last_seq = frame.seq
        return frame

    def latest(self) -> Frame | None:
        return None if self._slot is None else self._slot.peek()

    def stats(self) -> CameraStats:
        slot = self._slot
        if slot is None:
            return CameraStats()
        return CameraStats(
            frames_received=slot.received,
            frames_delivered=slot.delivered,
            frames_skipped=slot.skipped,
            decode_failures=self._decode_failures,
            reconnects=self._reconnects,
        )

    async def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        self._stop.set()
        if self._slot is not None:  # wake a recv() waiting in another task
            self._slot.fail(closed_error(self._name))
        thread, self._thread = self._thread, None
        if thread is not None:
            await asyncio.to_thread(thread.join, JOIN_TIMEOUT_S)
        await asyncio.to_thread(self._release_blocking)

    # -- helpers for subclasses ----------------------------------------------------------------

    def _sleep(self, seconds: float) -> bool:
        """Sleep unless stopped; True if stopped."""
        return self._stop.wait(max(0.0, seconds))
