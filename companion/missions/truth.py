"""Reading the SITL's ground truth (JSON lines) without importing ``sitl``.

The SITL writes one JSON object per line, flushed per line; every record has ``event``,
``t_s`` (SITL seconds) and ``wall_time_s`` (``time.time()``). The kinds used here: ``state``
(10 Hz pose, mode, armed, in_air), ``targets`` (positions of the targets), ``target_reached``
(``id``), ``mode_change`` (``mode``, ``previous``, ``source``), ``failsafe`` (``kind``,
``action``), ``takeoff``, ``touchdown``, ``fault_begin`` / ``fault_end``.

:class:`TruthTail` follows a file that is still being written (only complete lines);
:class:`Truth` answers questions about a list of records.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np


def read_truth(path: str | Path) -> list[dict[str, Any]]:
    """All complete records of a truth file (a torn last line is skipped)."""
    return TruthTail(path).poll()


class TruthTail:
    """Incremental reader of a growing truth file: :meth:`poll` returns the new records."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self._offset = 0
        self._partial = b""
        self.records: list[dict[str, Any]] = []

    def poll(self) -> list[dict[str, Any]]:
        """Read the complete lines appended since the last call; return them (also kept in
        :attr:`records`)."""
        try:
            with self.path.open("rb") as f:
                f.seek(self._offset)
                chunk = f.read()
        except FileNotFoundError:
            return []
        self._offset += len(chunk)
        data = self._partial + chunk
        lines = data.split(b"\n")
        self._partial = lines.pop()  # "" when the chunk ended with a newline
        new: list[dict[str, Any]] = []
        for raw in lines:
            raw = raw.strip()
            if not raw:
                continue
            try:
                record = json.loads(raw)
            except json.JSONDecodeError:
                continue
            if isinstance(record, dict):
                new.append(record)
        self.records.extend(new)
        return new

    def truth(self) -> Truth:
        return Truth(self.records)


@dataclass(frozen=True, slots=True)
class Reached:
    """A target reached, per the truth: SITL time, wall time, target id, distance (m)."""

    t_s: float
    wall_time_s: float
    target_id: str
    distance_m: float | None


class Truth:
    """Questions about truth records (a snapshot: build a new one for newer records)."""

    def __init__(self, records: Iterable[dict[str, Any]]) -> None:
        self.records = list(records)
        states = [r for r in self.records if r.get("event") == "state"]
        self._states = states
        self.state_wall_s = np.array([float(r["wall_time_s"]) for r in states])
        self.state_t_s = np.array([float(r.get("t_s") or 0.0) for r in states])
        self.positions_ned_m = np.array([r["position_ned_m"] for r in states], dtype=float).reshape(
            -1, 3
        )
        self._targets = [r for r in self.records if r.get("event") == "targets"]

    # --- events -----------------------------------------------------------------------------

    def events(self, kind: str) -> list[dict[str, Any]]:
        return [r for r in self.records if r.get("event") == kind]

    def first(self, event: str, /, **match: Any) -> dict[str, Any] | None:
        """The first record of kind ``event`` whose fields equal ``match``."""
        for r in self.records:
            if r.get("event") == event and all(r.get(k) == v for k, v in match.items()):
                return r
        return None

    def reached(self) -> list[Reached]:
        """Targets reached, in order (each target at most once, as the SITL reports it)."""
        return [
            Reached(
                float(r.get("t_s") or 0.0),
                float(r["wall_time_s"]),
                str(r["id"]),
                None if r.get("distance_m") is None else float(r["distance_m"]),
            )
            for r in self.events("target_reached")
        ]

    def reached_ids(self) -> list[str]:
        return [r.target_id for r in self.reached()]

    def failsafes(self) -> list[dict[str, Any]]:
        return self.events("failsafe")

    def mode_changes(self) -> list[dict[str, Any]]:
        return self.events("mode_change")

    @property
    def states(self) -> list[dict[str, Any]]:
        return self._states

    def states_between(self, wall_from_s: float, wall_to_s: float = math.inf) -> list[dict]:
        return [s for s in self._states if wall_from_s <= float(s["wall_time_s"]) <= wall_to_s]

    def last_state(self) -> dict[str, Any] | None:
        return self._states[-1] if self._states else None

    # --- geometry ---------------------------------------------------------------------------

    def position_at(self, wall_time_s: float) -> np.ndarray | None:
        """Vehicle position (NED m) at a wall time, linearly interpolated between states."""
        if not len(self.state_wall_s):
            return None
        w = self.state_wall_s
        return np.array([np.interp(wall_time_s, w, self.positions_ned_m[:, i]) for i in range(3)])

    def state_at(self, wall_time_s: float) -> dict[str, Any] | None:
        """The last state record at or before a wall time (the first one if none is)."""
        if not self._states:
            return None
        i = int(np.searchsorted(self.state_wall_s, wall_time_s, side="right")) - 1
        return self._states[max(i, 0)]

    def targets_at(self, wall_time_s: float) -> dict[str, np.ndarray]:
        """Target positions (NED m) at a wall time (from the nearest earlier ``targets``
        record); falls back to the first one."""
        if not self._targets:
            return {}
        chosen = self._targets[0]
        for r in self._targets:
            if float(r["wall_time_s"]) <= wall_time_s:
                chosen = r
            else:
                break
        return {
            str(t["id"]): np.asarray(t["position_ned_m"], dtype=float) for t in chosen["targets"]
        }

    def takeoff_wall_s(self) -> float | None:
        r = self.first("takeoff")
        return None if r is None else float(r["wall_time_s"])

    def touchdown_wall_s(self, after_wall_s: float = -math.inf) -> float | None:
        for r in self.events("touchdown"):
            if float(r["wall_time_s"]) >= after_wall_s:
                return float(r["wall_time_s"])
        return None

    def flight_time_s(self) -> float | None:
        """From lift-off to the touchdown after it (or to the last state, still flying)."""
        t0 = self.takeoff_wall_s()
        if t0 is None:
            return None
        t1 = self.touchdown_wall_s(t0)
        if t1 is None:
            last = self.last_state()
            t1 = float(last["wall_time_s"]) if last is not None else t0
        return t1 - t0
