"""A ``logging.Handler`` that writes log records to the flight log's ``/log`` channel
(``foxglove.Log``, shown by Foxglove's Log panel).

::

    handler = FlightLogHandler(recorder, level=logging.INFO)
    logging.getLogger("companion").addHandler(handler)

It never blocks: ``FlightRecorder.log`` only queues (and drops, counted, when the queue is full).
A record logged while this handler is already handing one over on the same thread (the
recorder's own warnings) is skipped, so it cannot recurse.
"""

from __future__ import annotations

import logging
import threading
from typing import Any, Protocol

from companion.recorder import channels


class _Recorder(Protocol):
    def log(self, channel: str, t_s: float, message: Any) -> bool: ...


class FlightLogHandler(logging.Handler):
    """Forwards records at ``level`` and above to ``recorder`` on ``/log``."""

    def __init__(self, recorder: _Recorder, level: int = logging.INFO) -> None:
        super().__init__(level)
        self._recorder = recorder
        self._busy = threading.local()

    def emit(self, record: logging.LogRecord) -> None:
        if getattr(self._busy, "active", False):
            return
        self._busy.active = True
        try:
            self._recorder.log(channels.LOG, record.created, channels.log_record_message(record))
        except Exception:
            self.handleError(record)
        finally:
            self._busy.active = False
