"""An in-memory vehicle link for unit tests: a tiny autopilot model that can misbehave.

It behaves like a PX4 (or ArduPilot) vehicle at the level the service sees: arming needs health,
takeoff needs arming, ``start_offboard`` needs setpoints streamed for more than
``prestream_required_s`` (else ``COMMAND_DENIED``, as PX4), modes change on commands and can be
changed "by the pilot" with :meth:`FakeLink.pilot_sets_mode`. Failures are injected per operation
with :meth:`FakeLink.inject` (a ``VehicleError`` instance raised on the next call, or every call),
and :meth:`FakeLink.lose_link` makes telemetry stop and setpoints vanish.

All times come from ``clock`` (wall-clock seconds), so tests drive it with a fake clock.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

from companion.errors import VehicleError, VehicleLinkLostError, VehicleRejectedError
from companion.types import VelocityCommand
from companion.vehicle.base import Autopilot, FlightMode, TelemetrySnapshot


@dataclass(frozen=True, slots=True)
class SentSetpoint:
    t_s: float
    command: VelocityCommand
    mode: FlightMode


class FakeLink:
    """In-memory :class:`~companion.vehicle.base.VehicleLink` with failure injection."""

    def __init__(
        self,
        *,
        clock: Callable[[], float] = time.time,
        autopilot: Autopilot = Autopilot.PX4,
        params: dict[str, float] | None = None,
        prestream_required_s: float = 1.0,
        healthy: bool = True,
    ) -> None:
        self._clock = clock
        self.autopilot = autopilot
        self.params: dict[str, float] = dict(
            params if params is not None else _default_params(autopilot)
        )
        self.prestream_required_s = prestream_required_s
        self.calls: list[str] = []
        self.setpoints: list[SentSetpoint] = []
        self._injected: dict[str, tuple[VehicleError, bool]] = {}
        self._linked = False
        self._closed = False
        self._stream_start_s: float | None = None
        self._last_setpoint_s = -math.inf
        self._tel = TelemetrySnapshot(
            autopilot=autopilot,
            flight_mode=FlightMode.HOLD,
            relative_altitude_m=0.0,
            north_m=0.0,
            east_m=0.0,
            yaw_deg=0.0,
            battery_remaining=1.0,
            home_set=healthy,
            health_ok=healthy,
            armable=healthy,
        )

    # --- test controls ---------------------------------------------------------------------

    def inject(self, operation: str, error: VehicleError, *, always: bool = False) -> None:
        """Raise ``error`` on the next call of ``operation`` (every call with ``always``)."""
        self._injected[operation] = (error, always)

    def clear_injections(self) -> None:
        self._injected.clear()

    def pilot_sets_mode(self, mode: FlightMode) -> None:
        """The pilot (RC switch, ground station, failsafe) changes the flight mode."""
        self._set(flight_mode=mode)

    def set_state(self, **fields: Any) -> None:
        """Overwrite telemetry fields (e.g. ``relative_altitude_m``, ``north_m``, ``yaw_deg``)."""
        self._set(**fields)

    def lose_link(self) -> None:
        """The radio goes silent both ways: telemetry stops updating, setpoints are lost."""
        self._linked = False
        self._tel = replace(self._tel, connected=False)

    def restore_link(self, *, heartbeat: bool = True) -> None:
        self._linked = True
        self._set(connected=True, heartbeat=heartbeat)

    def refresh(self, *, heartbeat: bool = True) -> None:
        """Mark every telemetry part as just received (the vehicle keeps talking); with
        ``heartbeat=False`` all but the flight mode (heartbeats come at 1 Hz, positions faster)."""
        if self._linked:
            self._set(heartbeat=heartbeat)

    # --- VehicleLink -----------------------------------------------------------------------

    def _set(self, *, heartbeat: bool = True, **fields: object) -> None:
        now = self._clock()
        stamps = {}
        if self._linked:
            stamps = {"t_connection_s": now, "t_position_s": now, "t_attitude_s": now}
            if heartbeat:
                stamps["t_mode_s"] = now
        self._tel = replace(self._tel, **stamps, **fields)  # type: ignore[arg-type]

    def _enter(self, operation: str) -> None:
        self.calls.append(operation)
        if self._closed:
            raise VehicleError(operation, "link is closed")
        injected = self._injected.get(operation)
        if injected is not None:
            error, always = injected
            if not always:
                del self._injected[operation]
            raise error
        if operation != "connect" and not self._linked:
            raise VehicleLinkLostError(operation, "no heartbeat from the autopilot")

    async def connect(self) -> None:
        self._enter("connect")
        self._linked = True
        self._set(connected=True)

    async def wait_healthy(self) -> None:
        self._enter("wait_healthy")
        if not self._tel.health_ok:
            raise VehicleRejectedError("wait_healthy", "vehicle not healthy", "NOT_HEALTHY")

    def telemetry(self) -> TelemetrySnapshot:
        return self._tel

    async def read_params(self, names: tuple[str, ...]) -> dict[str, float | None]:
        self._enter("read_params")
        return {name: self.params.get(name) for name in names}

    async def arm(self) -> None:
        self._enter("arm")
        if not self._tel.armable:
            raise VehicleRejectedError("arm", "arming denied", "COMMAND_DENIED")
        self._set(armed=True)

    async def takeoff(self, altitude_m: float) -> None:
        self._enter("takeoff")
        if not self._tel.armed:
            raise VehicleRejectedError("takeoff", "not armed", "COMMAND_DENIED")
        self._set(in_air=True, relative_altitude_m=altitude_m, flight_mode=FlightMode.HOLD)

    async def set_velocity_body(self, command: VelocityCommand) -> None:
        self._enter("set_velocity_body")
        now = self._clock()
        if now - self._last_setpoint_s > 0.5:
            self._stream_start_s = now
        self._last_setpoint_s = now
        self.setpoints.append(SentSetpoint(now, command, self._tel.flight_mode))

    def zero_velocity_threadsafe(self) -> None:
        """Record a zero setpoint (``calls`` gets ``zero_velocity_threadsafe``); any thread."""
        self.calls.append("zero_velocity_threadsafe")
        if self._closed or not self._linked:
            return
        now = self._clock()
        self._last_setpoint_s = now
        self.setpoints.append(SentSetpoint(now, VelocityCommand.zero(), self._tel.flight_mode))

    async def stop_setpoints(self) -> None:
        """Local only (works with the link down); recorded in ``calls``."""
        self.calls.append("stop_setpoints")

    async def start_offboard(self) -> None:
        self._enter("start_offboard")
        now = self._clock()
        if self._stream_start_s is None or now - self._last_setpoint_s > 0.5:
            raise VehicleRejectedError("offboard.start", "no setpoint set", "NO_SETPOINT_SET")
        if now - self._stream_start_s < self.prestream_required_s:
            raise VehicleRejectedError(
                "offboard.start", "setpoints streamed for too short a time", "COMMAND_DENIED"
            )
        self._set(flight_mode=FlightMode.OFFBOARD)

    async def hold(self) -> None:
        self._enter("hold")
        self._set(flight_mode=FlightMode.HOLD)

    async def land(self) -> None:
        self._enter("land")
        self._set(flight_mode=FlightMode.LAND)

    async def return_to_launch(self) -> None:
        self._enter("return_to_launch")
        self._set(flight_mode=FlightMode.RETURN_TO_LAUNCH)

    async def close(self) -> None:
        if not self._closed:
            self.calls.append("close")
        self._closed = True
        self._linked = False


def _default_params(autopilot: Autopilot) -> dict[str, float]:
    if autopilot is Autopilot.ARDUPILOT:
        return {
            "GUID_TIMEOUT": 3.0,
            "FENCE_ENABLE": 0.0,
            "FENCE_RADIUS": 300.0,
            "FENCE_TYPE": 7.0,
            "FENCE_ACTION": 1.0,
            "FS_GCS_ENABLE": 0.0,
            "RTL_ALT": 1500.0,
        }
    return {
        "COM_OF_LOSS_T": 1.0,
        "COM_OBL_RC_ACT": 0.0,
        "COM_RC_OVERRIDE": 1.0,
        "RTL_RETURN_ALT": 30.0,
    }
