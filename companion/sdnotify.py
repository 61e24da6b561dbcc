"""systemd notification protocol (``sd_notify``), without a dependency.

``READY=1`` once the service is up, ``WATCHDOG=1`` from the control loop only after healthy ticks
(so a hung loop, while MAVSDK keeps re-sending the last setpoint on its own thread, stops the pings
and systemd kills the process), ``STOPPING=1`` at shutdown, ``STATUS=...`` for ``systemctl
status``. Without ``NOTIFY_SOCKET`` (not started by systemd) every call is a no-op.
"""

from __future__ import annotations

import os
import socket
import time
from collections.abc import Mapping


class SystemdNotifier:
    """Sends datagrams to ``NOTIFY_SOCKET``; no-op when there is none."""

    def __init__(self, address: str | None, watchdog_interval_s: float | None = None) -> None:
        self._address: str | None = None
        self._sock: socket.socket | None = None
        if address:
            # "@name" is an abstract-namespace socket.
            self._address = "\0" + address[1:] if address.startswith("@") else address
            self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)
            self._sock.setblocking(False)  # never stall the control loop on a full socket
        # Ping at a quarter of systemd's WatchdogSec; more often is pointless.
        self._min_interval_s = watchdog_interval_s / 4.0 if watchdog_interval_s else 0.5
        self._last_ping_s = -1e18
        self._last_status = ""
        self.sent: list[str] = []

    @classmethod
    def from_environment(cls, environ: Mapping[str, str] = os.environ) -> SystemdNotifier:
        usec = environ.get("WATCHDOG_USEC")
        interval_s = int(usec) / 1e6 if usec and usec.isdigit() else None
        return cls(environ.get("NOTIFY_SOCKET"), interval_s)

    @property
    def enabled(self) -> bool:
        return self._sock is not None

    def notify(self, message: str) -> None:
        if self._sock is None or self._address is None:
            return
        try:
            self._sock.sendto(message.encode(), self._address)
        except OSError:
            return  # systemd busy (EAGAIN) or gone: drop it, never block the loop
        self.sent.append(message)
        del self.sent[:-100]  # a short history, for tests and debugging

    def ready(self, status: str = "") -> None:
        self.notify("READY=1" + (f"\nSTATUS={status}" if status else ""))

    def watchdog(self) -> None:
        now = time.monotonic()
        if now - self._last_ping_s >= self._min_interval_s:
            self._last_ping_s = now
            self.notify("WATCHDOG=1")

    def stopping(self) -> None:
        self.notify("STOPPING=1")

    def status(self, text: str) -> None:
        """``STATUS=text``, sent only when it changed."""
        if text != self._last_status:
            self._last_status = text
            self.notify(f"STATUS={text}")

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None
