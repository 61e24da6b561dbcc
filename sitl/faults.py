"""Fault scheduling and dispatch.

Faults come from the scenario's ``faults`` list (scheduled at scenario time ``at_s``) or from the
control endpoint at run time. Vehicle faults are applied here:

- ``link_loss`` (``duration_s`` > 0): every MAVLink datagram in and out is dropped;
  ``params.direction`` ``"out"`` drops only what the vehicle sends (it still hears setpoints),
  ``"in"`` only what it receives (default ``"both"``);
- ``mode_switch``: a pilot flips the mode switch; ``params.mode`` names the mode (default
  POSCTL on PX4, LOITER on ArduPilot); instantaneous;
- ``low_battery``: the battery suddenly reads ``params.remaining_percent`` (default 6 %), and the
  autopilot's low-battery logic reacts (PX4 ``COM_LOW_BAT_ACT``, ArduPilot ``BATT_FS_*_ACT``);
  instantaneous (it keeps draining from there).

Camera faults (``camera_freeze``, ``frame_drop``, ``corrupt_frames``, ``camera_latency``) are
forwarded to the camera loop's ``inject`` at their start time. Every fault writes
``fault_begin``/``fault_end`` truth records.
"""

from __future__ import annotations

import asyncio
import heapq
import itertools
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol

VEHICLE_FAULTS = ("link_loss", "mode_switch", "low_battery")
CAMERA_FAULTS = ("camera_freeze", "frame_drop", "corrupt_frames", "camera_latency")
ALL_FAULTS = VEHICLE_FAULTS + CAMERA_FAULTS
DEFAULT_LOW_BATTERY_PERCENT = 6.0
LINK_DIRECTIONS = ("both", "in", "out")


class FaultError(ValueError):
    """A fault request that cannot be applied (unknown kind, bad params, no camera)."""


@dataclass(frozen=True)
class Fault:
    """A fault to apply: ``kind``, start (SITL s), duration (s), free-form ``params``."""

    kind: str
    at_s: float
    duration_s: float = 0.0
    params: dict[str, Any] = field(default_factory=dict)
    source: str = "scenario"


class LinkSwitch(Protocol):
    rx_up: bool  # the vehicle hears the ground
    tx_up: bool  # the ground hears the vehicle


class VehicleFaultTarget(Protocol):
    def pilot_switch(self, mode_name: str | None = None) -> Any: ...

    def drain_battery_to(self, remaining_frac: float) -> None: ...


class CameraFaults(Protocol):
    """The camera side of camera faults (the runner adapts the camera loop to this)."""

    def validate(self, fault: Fault) -> None:
        """Raise FaultError when the camera cannot take this fault."""
        ...

    def inject(self, fault: Fault) -> None: ...


EventSink = Callable[[str, dict[str, Any]], None]


def validate_fault(
    kind: str, duration_s: float, params: dict[str, Any], mode_names: tuple[str, ...]
) -> None:
    """Raise FaultError for a malformed fault request (camera params: the camera checks)."""
    if kind not in ALL_FAULTS:
        raise FaultError(f"unknown fault kind {kind!r}; allowed: {list(ALL_FAULTS)}")
    if not (isinstance(duration_s, int | float) and math.isfinite(duration_s) and duration_s >= 0):
        raise FaultError(f"{kind}: duration_s must be a number >= 0, got {duration_s!r}")
    if not isinstance(params, dict):
        raise FaultError(f"{kind}: params must be a mapping, got {type(params).__name__}")
    if kind == "link_loss":
        if duration_s <= 0:
            raise FaultError("link_loss: needs duration_s > 0")
        _only(kind, params, ("direction",))
        if params.get("direction", "both") not in LINK_DIRECTIONS:
            raise FaultError(
                f"link_loss: direction {params.get('direction')!r} unknown; "
                f"allowed: {list(LINK_DIRECTIONS)}"
            )
    elif kind == "mode_switch":
        _only(kind, params, ("mode",))
        mode = params.get("mode")
        if mode is not None and (not isinstance(mode, str) or mode.upper() not in mode_names):
            raise FaultError(f"mode_switch: mode {mode!r} unknown; allowed: {list(mode_names)}")
    elif kind == "low_battery":
        _only(kind, params, ("remaining_percent",))
        pct = params.get("remaining_percent", DEFAULT_LOW_BATTERY_PERCENT)
        if not (isinstance(pct, int | float) and 0 <= pct <= 100):
            raise FaultError(f"low_battery: remaining_percent must be in [0, 100], got {pct!r}")
    elif duration_s <= 0:
        raise FaultError(f"{kind}: needs duration_s > 0")


def _only(kind: str, params: dict[str, Any], allowed: tuple[str, ...]) -> None:
    extra = sorted(set(params) - set(allowed))
    if extra:
        raise FaultError(f"{kind}: unknown params {extra}; allowed: {list(allowed)}")


class FaultInjector:
    """Applies faults now or at a scheduled time. Drive it with :meth:`run` (a task)."""

    def __init__(
        self,
        link: LinkSwitch,
        vehicle: VehicleFaultTarget,
        mode_names: tuple[str, ...],
        clock: Callable[[], float],
        events: EventSink,
        camera: CameraFaults | None = None,
    ) -> None:
        self._link = link
        self._vehicle = vehicle
        self._mode_names = mode_names
        self._clock = clock
        self._events = events
        self._camera = camera
        self._queue: list[
            tuple[float, int, str, Fault]
        ] = []  # (time, tiebreak, "begin"|"end", fault)
        self._counter = itertools.count()
        self._wake = asyncio.Event()
        self._cuts = {"in": 0, "out": 0}  # active link losses per direction
        self.active: list[Fault] = []

    def schedule(self, fault: Fault) -> None:
        """Queue a fault to begin at ``fault.at_s`` (validated now)."""
        validate_fault(fault.kind, fault.duration_s, fault.params, self._mode_names)
        if fault.kind in CAMERA_FAULTS:
            if self._camera is None:
                raise FaultError(f"{fault.kind}: this SITL runs without a camera")
            self._camera.validate(fault)
        heapq.heappush(self._queue, (fault.at_s, next(self._counter), "begin", fault))
        self._wake.set()

    def trigger(
        self, kind: str, duration_s: float = 0.0, params: dict[str, Any] | None = None
    ) -> Fault:
        """Apply a fault now (control endpoint). Returns the fault as scheduled."""
        fault = Fault(kind, self._clock(), float(duration_s), dict(params or {}), source="control")
        self.schedule(fault)
        self._process_due()
        return fault

    async def run(self) -> None:
        while True:
            self._process_due()
            self._wake.clear()
            delay = self._queue[0][0] - self._clock() if self._queue else None
            if delay is None:
                await self._wake.wait()
            else:
                try:
                    async with asyncio.timeout(max(0.0, delay)):
                        await self._wake.wait()
                except TimeoutError:
                    pass

    def _process_due(self) -> None:
        now = self._clock()
        while self._queue and self._queue[0][0] <= now:
            _, _, phase, fault = heapq.heappop(self._queue)
            if phase == "begin":
                self._begin(fault)
            else:
                self._end(fault)

    def _record(self, name: str, fault: Fault) -> None:
        self._events(
            name,
            {
                "t_s": round(self._clock(), 4),
                "kind": fault.kind,
                "params": fault.params,
                "duration_s": fault.duration_s,
                "source": fault.source,
            },
        )

    def _begin(self, fault: Fault) -> None:
        self._record("fault_begin", fault)
        self.active.append(fault)
        if fault.kind == "link_loss":
            self._cut(fault, +1)
        elif fault.kind == "mode_switch":
            self._vehicle.pilot_switch(fault.params.get("mode"))
        elif fault.kind == "low_battery":
            pct = float(fault.params.get("remaining_percent", DEFAULT_LOW_BATTERY_PERCENT))
            self._vehicle.drain_battery_to(pct / 100.0)
        elif self._camera is not None:
            self._camera.inject(fault)
        end = self._clock() + fault.duration_s
        heapq.heappush(self._queue, (end, next(self._counter), "end", fault))

    def _end(self, fault: Fault) -> None:
        if fault in self.active:
            self.active.remove(fault)
        if fault.kind == "link_loss":
            self._cut(fault, -1)
        self._record("fault_end", fault)

    def _cut(self, fault: Fault, delta: int) -> None:
        direction = fault.params.get("direction", "both")
        for d in ("in", "out"):
            if direction in (d, "both"):
                self._cuts[d] += delta
        self._link.rx_up = self._cuts["in"] == 0
        self._link.tx_up = self._cuts["out"] == 0
