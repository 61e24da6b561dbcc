"""Logging setup of ``companion run``: plain lines on a terminal, journal-ready lines under systemd.

Under systemd the service's stderr is a stream to journald, which stamps every line itself and
reads a ``<N>`` prefix as the line's syslog priority (``SyslogLevelPrefix=``, on by default).
So when stderr *is* that stream (``JOURNAL_STREAM`` names its device and inode, as systemd sets
it) each line is ``<N>logger: message`` with no timestamp of ours, and every line of a
multi-line message (a traceback) carries the priority; ``journalctl -p warning -u companion``
then filters by level. Anywhere else a line is ``TIME LEVEL logger: message``.
"""

from __future__ import annotations

import logging
import os
import sys
from collections.abc import Mapping
from typing import TextIO

__all__ = [
    "PLAIN_FORMAT",
    "JournalFormatter",
    "configure_logging",
    "parse_level",
    "stderr_is_journal",
    "syslog_priority",
]

PLAIN_FORMAT = "%(asctime)s %(levelname)s %(name)s: %(message)s"
LEVELS = ("debug", "info", "warning", "error")


def syslog_priority(levelno: int) -> int:
    """The syslog priority of a Python level: debug 7, info 6, warning 4, error 3, critical 2."""
    if levelno >= logging.CRITICAL:
        return 2
    if levelno >= logging.ERROR:
        return 3
    if levelno >= logging.WARNING:
        return 4
    if levelno >= logging.INFO:
        return 6
    return 7


class JournalFormatter(logging.Formatter):
    """``<N>logger: message`` on every line (no timestamp: journald adds its own)."""

    def __init__(self) -> None:
        super().__init__("%(name)s: %(message)s")

    def format(self, record: logging.LogRecord) -> str:
        prefix = f"<{syslog_priority(record.levelno)}>"
        return "\n".join(prefix + line for line in super().format(record).splitlines() or [""])


def stderr_is_journal(
    stream: TextIO | None = None, environ: Mapping[str, str] | None = None
) -> bool:
    """True when ``stream`` (stderr) is the journal stream systemd named in ``JOURNAL_STREAM``.

    Comparing device and inode (as ``sd_journal_stream_fd``'s documentation asks) keeps a
    redirected stderr (``companion run 2>file`` inside a unit) on plain lines.
    """
    env = os.environ if environ is None else environ
    value = env.get("JOURNAL_STREAM", "")
    stream = sys.stderr if stream is None else stream
    try:
        dev, ino = (int(part) for part in value.split(":"))
        st = os.fstat(stream.fileno())
    except (ValueError, OSError, AttributeError):
        return False
    return (st.st_dev, st.st_ino) == (dev, ino)


def parse_level(name: str) -> int:
    """``debug|info|warning|error`` as a logging level (ValueError naming the allowed ones)."""
    level = getattr(logging, name.upper(), None) if name.lower() in LEVELS else None
    if not isinstance(level, int):
        raise ValueError(f"log level {name!r}; allowed: {', '.join(LEVELS)}")
    return level


def configure_logging(
    level: int,
    *,
    stream: TextIO | None = None,
    environ: Mapping[str, str] | None = None,
) -> bool:
    """Install one stderr handler on the root logger; True when it writes for the journal."""
    stream = sys.stderr if stream is None else stream
    journal = stderr_is_journal(stream, environ)
    handler = logging.StreamHandler(stream)
    handler.setFormatter(JournalFormatter() if journal else logging.Formatter(PLAIN_FORMAT))
    root = logging.getLogger()
    for old in list(root.handlers):
        root.removeHandler(old)
    root.addHandler(handler)
    root.setLevel(level)
    return journal
