"""What differs between the PX4 and the ArduCopter flavour of the simulated autopilot.

The autopilot core (:mod:`sitl.autopilot.vehicle`) asks its flavour every question whose answer
differs between the two firmwares: mode numbers, which modes can be armed, how a takeoff is
commanded, when offboard may start, what happens when setpoints stop, which failsafe action a
low battery triggers, the parameter set and encoding, and which telemetry streams by default.
Implementations: :class:`sitl.autopilot.px4.Px4` and :class:`sitl.autopilot.ardupilot.ArduCopter`.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum
from typing import Protocol

from sitl.autopilot.modes import Mode, ModeTable
from sitl.autopilot.params import ParamStore


@dataclass(frozen=True)
class Refusal:
    """Why a request is refused: the MAV_RESULT to send and a STATUSTEXT-able reason."""

    result: int
    reason: str


class BatteryLevel(Enum):
    OK = 0
    LOW = 1
    CRITICAL = 2
    EMERGENCY = 3


@dataclass(frozen=True)
class TakeoffPlan:
    """How to take off: the mode to fly it in and the altitude above the current point."""

    mode: Mode
    altitude_m: float


class Flavour(Protocol):
    name: str  # "px4" | "ardupilot"
    mav_autopilot: int  # HEARTBEAT.autopilot
    modes: ModeTable
    setpoint_failsafe_kind: str  # truth "failsafe" kind when setpoints go stale

    def make_params(self) -> ParamStore: ...

    def initial_mode(self) -> Mode: ...

    def decode_set_mode(self, p1: float, p2: float, p3: float) -> Mode | None: ...

    def arm_refusal(self, mode: Mode) -> Refusal | None: ...

    def offboard_refusal(
        self, setpoint_age_s: float | None, params: ParamStore
    ) -> Refusal | None: ...

    def takeoff_plan(
        self, mode: Mode, p7: float, altitude_amsl_m: float, params: ParamStore
    ) -> TakeoffPlan | Refusal: ...

    def after_takeoff_mode(self, mode: Mode) -> Mode: ...

    def setpoint_timeout_s(self, params: ParamStore) -> float: ...

    def setpoint_timeout_mode(self, params: ParamStore) -> Mode | None:
        """Mode to switch to when offboard setpoints go stale (None: stop, hold, stay)."""
        ...

    def battery_level(
        self, remaining_frac: float, capacity_mah: float, params: ParamStore
    ) -> BatteryLevel: ...

    def battery_failsafe_mode(self, level: BatteryLevel, params: ParamStore) -> Mode | None: ...

    def land_disarm_delay_s(self, mode: Mode, params: ParamStore) -> float: ...

    def preflight_disarm_s(self, params: ParamStore) -> float: ...

    def land_speed_m_s(self, params: ParamStore) -> float: ...

    def rtl_altitude_m(self, params: ParamStore) -> float: ...

    def yaw_follows_travel(self, params: ParamStore) -> bool: ...

    def default_stream_rates_hz(self) -> dict[int, float]: ...

    def stream_rates_from_param(self, name: str, rate_hz: float) -> dict[int, float]:
        """Message rates a stream-rate parameter sets (ArduPilot MAV1_*); {} for other params."""
        ...

    def pilot_mode(self) -> Mode: ...

    def base_mode(self, mode: Mode) -> int:
        """HEARTBEAT.base_mode flags in ``mode``, without the armed bit (as the firmware sets
        them: PX4 29 in its auto modes, ArduCopter 89 in GUIDED/LAND/...)."""
        ...

    def system_status(self, armed: bool, in_air: bool, failsafe: bool) -> int:
        """HEARTBEAT.system_status (MAV_STATE)."""
        ...

    def mode_text(self, mode: Mode, source: str, reason: str) -> str:
        """The STATUSTEXT the firmware sends on this mode change ("" for none)."""
        ...

    def arm_text(self, armed: bool, reason: str) -> str:
        """The STATUSTEXT on arming/disarming ("" for none)."""
        ...

    def mode_after_disarm(self, mode: Mode, before_auto: Mode | None, reason: str) -> Mode | None:
        """The mode the firmware selects when it disarms (after a landing), or None: stay."""
        ...

    def setpoint_timeout_disarms(self, params: ParamStore) -> str | None:
        """When stale setpoints make the firmware cut the motors: the action's name, else None."""
        ...
