"""Ground truth: what really happened in a SITL run, as JSON lines.

One JSON object per line, flushed per line (a killed SITL leaves a readable file). Every record
has ``"event"`` (its kind), ``"t_s"`` (SITL seconds since start, monotonic clock) and
``"wall_time_s"`` (``time.time()``, to line up with the camera's ``X-Capture-Time``).

Kinds (fields besides ``event``/``t_s``/``wall_time_s``):

- ``start``: ``scenario``, ``autopilot``, ``seed``, ``mavlink_url``, ``camera_url``, ``home_ned_m``
- ``state`` (10 Hz): ``position_ned_m``, ``velocity_ned_m_s``, ``yaw_deg``, ``pitch_deg``,
  ``roll_deg``, ``armed``, ``mode``, ``in_air``, ``battery_percent``, ``setpoint_count``,
  ``setpoint_rate_hz`` (over the last second), ``last_setpoint_t_s``, ``link_up``
- ``targets`` (10 Hz, only when the scenario has targets): ``targets``: list of
  ``{"id", "position_ned_m"}``
- ``mode_change``: ``mode``, ``previous``, ``source`` ("command", "pilot", "failsafe", "autopilot"),
  ``reason``
- ``armed`` / ``disarmed`` (``reason``), ``takeoff`` (left the ground), ``touchdown``,
  ``takeoff_command`` (``altitude_m``)
- ``failsafe``: ``kind`` ("offboard_loss", "guided_timeout", "battery", "fence"), ``action``
  (mode name or "stop_and_hold"), plus ``last_setpoint_t_s``/``timeout_s`` for setpoint failsafes
- ``battery_warning``: ``level``, ``remaining_percent``
- ``fault_begin`` / ``fault_end``: ``kind``, ``params``, ``duration_s``, ``source``
  ("scenario" or "control")
- ``target_reached``: ``id``, ``distance_m`` (first time the vehicle, in the air, is within the
  target's reach radius)
- ``command``: ``command``, ``result``, ``reason``; ``param_set``: ``name``, ``value``;
  ``setpoint_rejected``: ``reason``
- ``stop``: ``reason``
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Iterator
from pathlib import Path
from typing import IO, Any


class TruthWriter:
    """Appends truth records to a JSON-lines file, one flushed line per record."""

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file: IO[str] | None = self.path.open("w", encoding="utf-8", buffering=1)

    def write(self, event: str, fields: dict[str, Any]) -> None:
        if self._file is None:
            return
        record = {"event": event, "t_s": fields.get("t_s"), "wall_time_s": round(time.time(), 4)}
        record.update(fields)
        self._file.write(json.dumps(record, default=_jsonable, allow_nan=False) + "\n")
        self._file.flush()

    def close(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None


def _jsonable(value: Any) -> Any:
    if hasattr(value, "tolist"):
        return value.tolist()
    if isinstance(value, tuple):
        return list(value)
    if isinstance(value, float) and not math.isfinite(value):
        return None
    raise TypeError(f"not JSON serialisable: {type(value).__name__}")


def read_truth(path: str | Path) -> list[dict[str, Any]]:
    """All complete records of a truth file (a torn last line from a killed run is skipped)."""
    return list(iter_truth(path))


def iter_truth(path: str | Path) -> Iterator[dict[str, Any]]:
    with Path(path).open(encoding="utf-8") as f:
        for line in f:
            if not line.endswith("\n"):
                return  # torn write
            line = line.strip()
            if line:
                yield json.loads(line)


def events(records: list[dict[str, Any]], kind: str) -> list[dict[str, Any]]:
    """The records of one kind, in order."""
    return [r for r in records if r.get("event") == kind]
