"""The vehicle-link seam: what the service needs from an autopilot, and nothing more.

Two implementations: :class:`companion.vehicle.mavsdk_link.MavsdkLink` (MAVSDK 4.x, in process)
and :class:`companion.vehicle.fake.FakeLink` (in memory, for unit tests; injects failures).

Every coroutine has a deadline and raises a :class:`~companion.errors.VehicleError` subclass
(``VehicleTimeoutError``, ``VehicleRejectedError`` carrying the autopilot's result,
``VehicleLinkLostError``). Telemetry is read as the newest :class:`TelemetrySnapshot`, whose
fields carry the wall-clock time (``time.time()`` seconds) at which each part was last received,
so the control loop knows its age.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field
from typing import Protocol

from companion.types import VelocityCommand


class Autopilot(enum.Enum):
    """Which autopilot firmware is on the other end."""

    UNKNOWN = "unknown"
    PX4 = "px4"
    ARDUPILOT = "ardupilot"


class FlightMode(enum.Enum):
    """The flight mode from the autopilot's HEARTBEAT (MAVSDK's mapping).

    ArduCopter GUIDED is reported as ``OFFBOARD``; LOITER/BRAKE as ``HOLD``.
    """

    UNKNOWN = "unknown"
    READY = "ready"
    TAKEOFF = "takeoff"
    HOLD = "hold"
    MISSION = "mission"
    RETURN_TO_LAUNCH = "return_to_launch"
    LAND = "land"
    OFFBOARD = "offboard"
    FOLLOW_ME = "follow_me"
    MANUAL = "manual"
    ALTCTL = "altctl"
    POSCTL = "posctl"
    ACRO = "acro"
    STABILIZED = "stabilized"
    RATTITUDE = "rattitude"
    OTHER = "other"


@dataclass(frozen=True, slots=True)
class TelemetrySnapshot:
    """The newest telemetry, each part with the wall-clock time it was last received.

    Positions are relative to home, NED metres (``north_m``, ``east_m``); ``relative_altitude_m`` is
    height above home (positive up). ``yaw_deg`` is the heading, clockwise from north. A time of
    ``-inf`` means "never received".
    """

    connected: bool = False
    autopilot: Autopilot = Autopilot.UNKNOWN
    armed: bool = False
    in_air: bool = False
    flight_mode: FlightMode = FlightMode.UNKNOWN
    relative_altitude_m: float = math.nan
    north_m: float = math.nan
    east_m: float = math.nan
    yaw_deg: float = math.nan
    velocity_ned_m_s: tuple[float, float, float] = (math.nan, math.nan, math.nan)
    battery_remaining: float = math.nan
    home_set: bool = False
    health_ok: bool = False
    armable: bool = False
    t_connection_s: float = -math.inf
    t_mode_s: float = -math.inf
    t_position_s: float = -math.inf
    t_attitude_s: float = -math.inf
    status_texts: tuple[str, ...] = field(default=())

    def position_age_s(self, now_s: float) -> float:
        """Age of the newest position and attitude (the older of the two), seconds."""
        return now_s - min(self.t_position_s, self.t_attitude_s)

    def distance_from_home_m(self) -> float:
        return math.hypot(self.north_m, self.east_m)


class VehicleLink(Protocol):
    """What the service needs from the autopilot link."""

    async def connect(self) -> None:
        """Connect (with the configured deadline), request telemetry rates, start watching."""

    async def wait_healthy(self) -> None:
        """Wait (with a deadline) for the health fields needed to arm and fly."""

    def telemetry(self) -> TelemetrySnapshot:
        """The newest telemetry (never blocks)."""

    async def read_params(self, names: tuple[str, ...]) -> dict[str, float | None]:
        """Read parameters; a parameter the autopilot does not have maps to None."""

    async def arm(self) -> None: ...

    async def takeoff(self, altitude_m: float) -> None:
        """Take off to ``altitude_m`` above home and return when airborne near it."""

    async def set_velocity_body(self, command: VelocityCommand) -> None:
        """Send one body-frame (FRD) velocity + yaw-rate setpoint."""

    def zero_velocity_threadsafe(self) -> None:
        """Replace the last setpoint with zero velocity, from ANY thread, without blocking.

        The setpoint watchdog calls it from its own thread when the event loop hangs, so that
        what MAVSDK keeps re-sending is harmless. Must not touch asyncio objects.
        """

    async def stop_setpoints(self) -> None:
        """Stop re-sending the last setpoint, locally: at most one zero setpoint goes out.

        MAVSDK re-sends the last setpoint at 20 Hz until ``offboard.stop()``, which also selects
        HOLD. When the service must not command a mode (the link is down or the flight mode is not
        known: the autopilot's failsafe decides), this ends the stream instead, so the failsafe
        sees it end and nothing of ours reaches the vehicle when the link comes back. Idempotent;
        a later setpoint starts a new stream.
        """

    async def start_offboard(self) -> None:
        """Enter OFFBOARD (PX4) / GUIDED (ArduPilot). The caller pre-streams setpoints first."""

    async def hold(self) -> None:
        """Leave offboard: hold position (PX4 HOLD, ArduPilot BRAKE/LOITER)."""

    async def land(self) -> None: ...

    async def return_to_launch(self) -> None: ...

    async def close(self) -> None:
        """Idempotent."""
