"""What the link writes on the wire itself (through MAVSDK's ``mavlink_direct`` plugin), as pure
functions: mode numbers per autopilot, COMMAND_LONG and SET_POSITION_TARGET_LOCAL_NED field sets,
and the mapping of a COMMAND_ACK to a result name.

Why not MAVSDK's own calls for these: ``offboard`` re-sends the last setpoint on its own 20 Hz
timer (with our keep-alive that put about 26 setpoints a second on the wire, and it keeps going
while our event loop hangs); ``action.arm()`` on ArduPilot selects BRAKE when the vehicle sits in
LAND, which cannot be armed; and MAVSDK has no call that selects GUIDED or LOITER by name.
"""

from __future__ import annotations

import enum
import json
import math
from dataclasses import dataclass

from companion.types import VelocityCommand
from companion.vehicle.base import Autopilot, FlightMode

MAV_CMD_DO_SET_MODE = 176
MAV_CMD_COMPONENT_ARM_DISARM = 400
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1
MAV_MODE_FLAG_SAFETY_ARMED = 128
MAV_FRAME_BODY_NED = 8
#: SET_POSITION_TARGET_LOCAL_NED type_mask: velocity + yaw rate (what MAVSDK's
#: ``set_velocity_body`` sends): ignore position, acceleration and yaw.
TYPE_MASK_VELOCITY_YAWRATE = 1479


class TargetMode(enum.Enum):
    """Modes the link selects itself."""

    OFFBOARD = "offboard"  # PX4 OFFBOARD, ArduCopter GUIDED
    HOLD = "hold"  # PX4 AUTO.LOITER (Hold), ArduCopter BRAKE
    LOITER = "loiter"  # PX4 AUTO.LOITER, ArduCopter LOITER


@dataclass(frozen=True, slots=True)
class ModeNumbers:
    """DO_SET_MODE parameters: ``param2`` (PX4 main mode / ArduPilot mode), ``param3`` (PX4 sub
    mode, 0 for ArduPilot)."""

    param2: float
    param3: float


_PX4_MODES = {
    TargetMode.OFFBOARD: ModeNumbers(6, 0),  # PX4_CUSTOM_MAIN_MODE_OFFBOARD
    TargetMode.HOLD: ModeNumbers(4, 3),  # AUTO, LOITER
    TargetMode.LOITER: ModeNumbers(4, 3),
}
_ARDUCOPTER_MODES = {
    TargetMode.OFFBOARD: ModeNumbers(4, 0),  # GUIDED
    TargetMode.HOLD: ModeNumbers(17, 0),  # BRAKE
    TargetMode.LOITER: ModeNumbers(5, 0),  # LOITER
}

#: The MAVSDK flight mode the heartbeat shows once each target mode is in.
SHOWN_AS = {
    TargetMode.OFFBOARD: FlightMode.OFFBOARD,
    TargetMode.HOLD: FlightMode.HOLD,
    TargetMode.LOITER: FlightMode.HOLD,
}

#: Modes from which each autopilot arms and takes off as we fly it. PX4 refuses arming in
#: OFFBOARD without a setpoint stream (and after a landing flown from OFFBOARD it sits there,
#: disarmed); ArduCopter refuses in LAND, BRAKE and RTL, and takeoff needs GUIDED anyway.
PX4_ARMABLE = frozenset(
    {FlightMode.HOLD, FlightMode.POSCTL, FlightMode.ALTCTL, FlightMode.STABILIZED,
     FlightMode.MANUAL, FlightMode.ACRO}
)
ARDUCOPTER_ARMABLE = frozenset({FlightMode.OFFBOARD})


def mode_numbers(autopilot: Autopilot, mode: TargetMode) -> ModeNumbers:
    """The DO_SET_MODE numbers of ``mode`` on ``autopilot``; ValueError for an unknown one."""
    if autopilot is Autopilot.PX4:
        return _PX4_MODES[mode]
    if autopilot is Autopilot.ARDUPILOT:
        return _ARDUCOPTER_MODES[mode]
    raise ValueError(
        f"cannot select {mode.value!r} on autopilot type {autopilot.value!r}; "
        "allowed: px4, ardupilot"
    )


def mode_before_arming(autopilot: Autopilot, current: FlightMode) -> TargetMode | None:
    """The mode to select before arming from ``current``, or None when ``current`` is fine.

    PX4: HOLD unless already in a mode it arms in (it stays disarmed in OFFBOARD after a landing
    flown from OFFBOARD, and refuses to arm there). ArduCopter: GUIDED, never BRAKE (a vehicle in
    LAND after a landing cannot be armed, nor in BRAKE, which MAVSDK's ``arm()`` would select).
    """
    if autopilot is Autopilot.PX4:
        return None if current in PX4_ARMABLE else TargetMode.HOLD
    if autopilot is Autopilot.ARDUPILOT:
        return None if current in ARDUCOPTER_ARMABLE else TargetMode.OFFBOARD
    return None


def command_long(
    target_system: int, command: int, params: tuple[float, ...], target_component: int = 1
) -> str:
    """COMMAND_LONG fields as the JSON ``mavlink_direct`` takes (``params``: up to 7)."""
    if len(params) > 7:
        raise ValueError(f"COMMAND_LONG takes at most 7 params, got {len(params)}")
    values = list(params) + [0.0] * (7 - len(params))
    fields: dict[str, float | int] = {
        "target_system": int(target_system),
        "target_component": int(target_component),
        "command": int(command),
        "confirmation": 0,
    }
    for i, value in enumerate(values, start=1):
        fields[f"param{i}"] = float(value)
    return json.dumps(fields)


def set_mode_params(autopilot: Autopilot, mode: TargetMode, armed: bool) -> tuple[float, ...]:
    """DO_SET_MODE params (base mode with the custom flag, as MAVSDK sends it; then the mode)."""
    numbers = mode_numbers(autopilot, mode)
    base = MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (MAV_MODE_FLAG_SAFETY_ARMED if armed else 0)
    return (float(base), float(numbers.param2), float(numbers.param3))


def velocity_body_setpoint(
    target_system: int, command: VelocityCommand, time_boot_ms: int = 0, target_component: int = 1
) -> str:
    """SET_POSITION_TARGET_LOCAL_NED for a body velocity + yaw rate (frame 8, mask 1479), the
    message MAVSDK's ``set_velocity_body`` sends; ValueError on a non-finite value."""
    values = (command.forward_m_s, command.right_m_s, command.down_m_s, command.yawspeed_deg_s)
    if not all(math.isfinite(v) for v in values):
        raise ValueError(f"setpoint must be finite, got {command}")
    return json.dumps(
        {
            "time_boot_ms": int(time_boot_ms) & 0xFFFFFFFF,
            "target_system": int(target_system),
            "target_component": int(target_component),
            "coordinate_frame": MAV_FRAME_BODY_NED,
            "type_mask": TYPE_MASK_VELOCITY_YAWRATE,
            "x": 0.0,
            "y": 0.0,
            "z": 0.0,
            "vx": float(command.forward_m_s),
            "vy": float(command.right_m_s),
            "vz": float(command.down_m_s),
            "afx": 0.0,
            "afy": 0.0,
            "afz": 0.0,
            "yaw": 0.0,
            "yaw_rate": math.radians(float(command.yawspeed_deg_s)),
        }
    )


#: MAV_RESULT -> the result names the typed errors carry (MAVSDK's spelling where it has one).
ACK_RESULTS = {
    0: "SUCCESS",
    1: "TEMPORARILY_REJECTED",
    2: "COMMAND_DENIED",
    3: "UNSUPPORTED",
    4: "FAILED",
    5: "IN_PROGRESS",
    6: "CANCELLED",
}


def ack_result(fields_json: str) -> str:
    """The result name of a COMMAND_ACK given as ``mavlink_direct`` JSON; "NO_ACK" when the JSON
    holds no result (``send_command`` returns an empty ack when none came)."""
    try:
        fields = json.loads(fields_json) if fields_json else {}
    except json.JSONDecodeError:
        return "NO_ACK"
    result = fields.get("result") if isinstance(fields, dict) else None
    if not isinstance(result, int):
        return "NO_ACK"
    return ACK_RESULTS.get(result, f"MAV_RESULT_{result}")
