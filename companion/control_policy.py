"""The control socket's policy: its bounds (:class:`SocketLimits`), who may drive
(:class:`DriverLease`) and rate-limited logging of what it refuses. No I/O here;
:mod:`companion.control_socket` applies it."""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass

log = logging.getLogger("companion.control_socket")

#: Accepted from every admitted connection, whoever holds the driver lease.
ALWAYS_ACCEPTED = frozenset({"land", "return", "stop"})


@dataclass(frozen=True, slots=True)
class SocketLimits:
    """The control socket's bounds (``control_socket.*`` in the config; see
    :mod:`companion.control_socket`)."""

    max_clients: int = 1000
    idle_timeout_s: float = 30.0
    driver_lease_s: float = 10.0
    write_timeout_s: float = 5.0
    status_cache_s: float = 0.05
    log_interval_s: float = 10.0
    max_requests_per_s: float = 200.0
    request_burst: int = 20

    def __post_init__(self) -> None:
        if self.max_clients < 1:
            raise ValueError(f"max_clients must be >= 1 (got {self.max_clients})")
        for name in ("idle_timeout_s", "driver_lease_s", "write_timeout_s", "log_interval_s",
                     "max_requests_per_s"):
            if not getattr(self, name) > 0.0:
                raise ValueError(f"{name} must be > 0 (got {getattr(self, name)})")
        if self.request_burst < 1:
            raise ValueError(f"request_burst must be >= 1 (got {self.request_burst})")
        if not self.status_cache_s >= 0.0:
            raise ValueError(f"status_cache_s must be >= 0 (got {self.status_cache_s})")


class RateLimitedLog:
    """At most one log record per ``interval_s`` for one kind of event; the next record says how
    many were not logged in between."""

    def __init__(self, interval_s: float, clock: Callable[[], float] = time.monotonic) -> None:
        self._interval_s = interval_s
        self._clock = clock
        self._last_s: float | None = None
        self._suppressed = 0

    def warning(self, message: str, *args: object) -> None:
        now = self._clock()
        if self._last_s is not None and now - self._last_s < self._interval_s:
            self._suppressed += 1
            return
        self._last_s = now
        if self._suppressed:
            log.warning(message + " (and %d more like it not logged)", *args, self._suppressed)
        else:
            log.warning(message, *args)
        self._suppressed = 0


class DriverLease:
    """Who may send driving commands: one connection at a time, released when it closes or after
    ``lease_s`` without a driving command from it (see :mod:`companion.control_socket`)."""

    def __init__(self, lease_s: float, clock: Callable[[], float] = time.monotonic) -> None:
        self._lease_s = lease_s
        self._clock = clock
        self._holder: object | None = None
        self._pid: int | None = None
        self._last_s = 0.0
        self._running = 0  # driving commands of the holder in progress

    @property
    def holder(self) -> object | None:
        self._expire()
        return self._holder

    def _expire(self) -> None:
        if (
            self._holder is not None
            and self._running == 0
            and self._clock() - self._last_s > self._lease_s
        ):
            self._holder, self._pid = None, None

    def refusal(self, me: object, cmd: str) -> str | None:
        """Why ``me`` may not send ``cmd`` now, or None when it may."""
        if cmd in ALWAYS_ACCEPTED:
            return None
        self._expire()
        if self._holder is None or self._holder is me:
            return None
        who = f"pid {self._pid}" if self._pid else "another client"
        return (
            f"{cmd}: another client ({who}) is driving the vehicle; only one at a time (the "
            f"lease ends when it disconnects or {self._lease_s:g} s after its last driving "
            "command); land, return and stop are always accepted"
        )

    def begin(self, me: object, pid: int | None, cmd: str) -> tuple[bool, bool]:
        """A driving command of ``me`` starts (after :meth:`refusal` said None).

        A free lease is claimed for it at once (so nobody else drives meanwhile), except by
        ``land``/``return``/``stop``. Returns (counted against ``me``'s lease, claimed now).
        """
        self._expire()
        claimed = False
        if self._holder is None and cmd not in ALWAYS_ACCEPTED:
            self._holder, self._pid, claimed = me, pid, True
        if self._holder is me:
            self._running += 1
            return True, claimed
        return False, claimed

    def end(self, me: object, pid: int | None, started: tuple[bool, bool], ok: bool) -> None:
        """A driving command of ``me`` ended; ``ok``: the service accepted it. Only an accepted
        command takes (a free lease) or renews (its own) the lease."""
        counted, claimed = started
        if counted:
            self._running -= 1
        if not ok:
            if claimed and self._holder is me:
                self._holder, self._pid = None, None
            return
        self._expire()
        if self._holder is None:
            self._holder, self._pid = me, pid
        if self._holder is me:
            self._last_s = self._clock()

    def release(self, me: object) -> None:
        """``me``'s connection closed."""
        if self._holder is me:
            self._holder, self._pid = None, None


class AcceptErrorFilter(logging.Filter):
    """Rate-limits asyncio's own "socket.accept() out of system resource" ERROR records (one
    traceback per failed accept, every second while the process is out of descriptors) to one
    per ``interval_s``, with the number not logged."""

    def __init__(self, interval_s: float, clock: Callable[[], float]) -> None:
        super().__init__()
        self._interval_s = interval_s
        self._clock = clock
        self._last_s: float | None = None
        self._suppressed = 0

    def filter(self, record: logging.LogRecord) -> bool:
        if not str(record.msg).startswith("socket.accept() out of system resource"):
            return True
        now = self._clock()
        if self._last_s is not None and now - self._last_s < self._interval_s:
            self._suppressed += 1
            return False
        self._last_s = now
        if self._suppressed:
            record.msg = f"{record.msg} (and {self._suppressed} more not logged)"
        self._suppressed = 0
        return True
