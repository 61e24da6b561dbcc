"""systemd notifications: READY/WATCHDOG/STOPPING datagrams; a no-op outside systemd."""

from __future__ import annotations

import socket
from pathlib import Path

from companion.sdnotify import SystemdNotifier


def test_without_notify_socket_everything_is_a_no_op() -> None:
    notifier = SystemdNotifier.from_environment({})
    assert not notifier.enabled
    notifier.ready()
    notifier.watchdog()
    assert notifier.sent == []


def test_messages_reach_the_notify_socket_and_watchdog_is_rate_limited(tmp_path: Path) -> None:
    path = tmp_path / "notify"
    sink = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sink.bind(str(path))
    sink.settimeout(2.0)
    try:
        notifier = SystemdNotifier.from_environment(
            {"NOTIFY_SOCKET": str(path), "WATCHDOG_USEC": "4000000"}
        )
        notifier.ready("idle")
        notifier.watchdog()
        notifier.watchdog()  # within WatchdogSec/4 of the last ping: not sent again
        notifier.stopping()
        got = [sink.recv(4096).decode() for _ in range(3)]
        assert got == ["READY=1\nSTATUS=idle", "WATCHDOG=1", "STOPPING=1"]
        notifier.close()
    finally:
        sink.close()


def test_a_full_notify_socket_never_blocks(tmp_path: Path) -> None:
    path = tmp_path / "notify"
    sink = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sink.bind(str(path))  # never read: its buffer fills up
    try:
        notifier = SystemdNotifier(str(path))
        for i in range(5000):
            notifier.status(f"tick {i}")  # returns at once even when the buffer is full
        notifier.close()
    finally:
        sink.close()
