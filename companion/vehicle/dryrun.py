"""Dry run: the whole service against a real vehicle, without ever commanding it.

For bench tests with the props off: :class:`DryRunLink` wraps the real link. Telemetry,
parameters, connection and health checks go to the vehicle; everything that would change it
(arm, takeoff, offboard, setpoints, hold, land, return) is **not sent**: it is logged and played
on a small virtual state instead, so the service's own state machine runs as in flight (armed,
airborne at the takeoff altitude, offboard) and the control loop computes, logs and records
every setpoint. The flight log and ``companion status`` therefore show what the service would
have commanded; the status says ``"dry_run": true``.

What the telemetry shows: the vehicle's own position, attitude and health; ``armed``/``in_air``
are the vehicle's OR the virtual ones; the altitude is the vehicle's plus the virtual takeoff
altitude (carry it by hand to see the envelope react); the flight mode is the virtual one for as
long as the vehicle's own mode stays what it was when the virtual one was set. The pilot still
wins: a real mode change (a switch on the transmitter) cancels the virtual mode and the service
sees a pilot override, as in flight.

What still goes to the vehicle: MAVSDK's own heartbeat, the telemetry-rate requests made when
connecting (``set_rate_*``) and parameter reads; none of them arms or moves anything.

Enabled by ``link.dry_run: true`` or ``companion run --dry-run`` (see
:func:`companion.vehicle.open_link`).
"""

from __future__ import annotations

import dataclasses
import logging
import math
import time
from collections.abc import Callable

from companion.types import VelocityCommand
from companion.vehicle.base import FlightMode, TelemetrySnapshot, VehicleLink

__all__ = ["DryRunLink"]

_log = logging.getLogger(__name__)


class DryRunLink:
    """A :class:`~companion.vehicle.base.VehicleLink` that reads from ``inner`` and never writes
    to it (see the module docstring)."""

    dry_run = True

    def __init__(
        self,
        inner: VehicleLink,
        *,
        log_interval_s: float = 1.0,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.inner = inner
        self.log_interval_s = log_interval_s
        self._clock = clock
        self._armed = False
        self._in_air = False
        self._altitude_m = 0.0
        self._mode: FlightMode | None = None  # virtual mode, while the vehicle's stays _mode_ref
        self._mode_ref = FlightMode.UNKNOWN
        self._t_logged = -math.inf
        self.setpoints_withheld = 0
        self.last_setpoint: VelocityCommand | None = None
        self.withheld: list[str] = []  # every command not sent, in order (setpoints counted)

    # --- read-only: passed through -----------------------------------------------------------

    async def connect(self) -> None:
        _log.warning("DRY RUN: nothing that commands the vehicle will be sent (link.dry_run)")
        await self.inner.connect()

    async def wait_healthy(self) -> None:
        await self.inner.wait_healthy()

    async def read_params(self, names: tuple[str, ...]) -> dict[str, float | None]:
        return await self.inner.read_params(names)

    async def close(self) -> None:
        await self.inner.close()

    def telemetry(self) -> TelemetrySnapshot:
        real = self.inner.telemetry()
        if self._mode is not None and real.flight_mode is not self._mode_ref:
            _log.warning(
                "DRY RUN: the vehicle changed mode to %s; the virtual %s ends (pilot override)",
                real.flight_mode.value,
                self._mode.value,
            )
            self._mode = None
        altitude = real.relative_altitude_m
        if self._in_air and math.isfinite(altitude):
            altitude += self._altitude_m
        return dataclasses.replace(
            real,
            armed=real.armed or self._armed,
            in_air=real.in_air or self._in_air,
            flight_mode=self._mode if self._mode is not None else real.flight_mode,
            relative_altitude_m=altitude,
        )

    # --- commands: withheld, played on the virtual state -------------------------------------

    def _withhold(self, what: str) -> None:
        self.withheld.append(what)
        _log.warning("DRY RUN: %s not sent", what)

    def _set_mode(self, mode: FlightMode) -> None:
        self._mode_ref = self.inner.telemetry().flight_mode
        self._mode = mode

    async def arm(self) -> None:
        self._withhold("arm")
        self._armed = True

    async def takeoff(self, altitude_m: float) -> None:
        self._withhold(f"takeoff to {altitude_m:g} m")
        self._armed = self._in_air = True
        self._altitude_m = altitude_m
        self._set_mode(FlightMode.HOLD)

    async def start_offboard(self) -> None:
        self._withhold("offboard start")
        self._set_mode(FlightMode.OFFBOARD)

    async def hold(self) -> None:
        self._withhold("hold")
        self._set_mode(FlightMode.HOLD)

    async def land(self) -> None:
        self._withhold("land")
        self._landed(FlightMode.LAND)

    async def return_to_launch(self) -> None:
        self._withhold("return to launch")
        self._landed(FlightMode.RETURN_TO_LAUNCH)

    def _landed(self, mode: FlightMode) -> None:
        """The virtual vehicle lands at once (and disarms), in ``mode``."""
        self._set_mode(mode)
        self._armed = self._in_air = False
        self._altitude_m = 0.0

    async def set_velocity_body(self, command: VelocityCommand) -> None:
        self.setpoints_withheld += 1
        self.last_setpoint = command
        now = self._clock()
        if now - self._t_logged >= self.log_interval_s:
            self._t_logged = now
            _log.info(
                "DRY RUN: setpoint not sent (%d so far): forward %.2f right %.2f down %.2f m/s, "
                "yaw %.1f deg/s",
                self.setpoints_withheld,
                command.forward_m_s,
                command.right_m_s,
                command.down_m_s,
                command.yawspeed_deg_s,
            )

    def zero_velocity_threadsafe(self) -> None:
        self.last_setpoint = VelocityCommand.zero()  # nothing is being re-sent

    async def stop_setpoints(self) -> None:
        return None
