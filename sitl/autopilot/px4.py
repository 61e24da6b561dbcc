"""PX4 flavour: custom modes main<<16|sub<<24, OFFBOARD, COM_OF_LOSS_T offboard-loss failsafe."""

from __future__ import annotations

import math

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sitl.autopilot.flavour import BatteryLevel, Refusal, TakeoffPlan
from sitl.autopilot.modes import PX4_MODES, Mode, ModeTable, px4_custom_mode
from sitl.autopilot.params import ParamEncoding, ParamStore, float_param, int_param

# COM_OBL_RC_ACT values (offboard loss action) -> PX4 mode, as PX4 maps them with no RC (the
# SITL has none, as PX4 SIH): 0 Position, 1 Altitude and 2 Stabilized need sticks, so PX4's
# failsafe falls back to Return (seen on the real PX4 SIH: RTL, climbing to RTL_RETURN_ALT).
# 6 (Terminate) and 7 (Disarm) cut the motors: see _OBL_CUT.
_OBL_ACTIONS = {
    0: "RTL",
    1: "RTL",
    2: "RTL",
    3: "RTL",
    4: "LAND",
    5: "HOLD",
}
_OBL_CUT = {6: "TERMINATE", 7: "DISARM"}

# HEARTBEAT.base_mode flags PX4 sets per mode (custom mode always; auto/guided/stabilize in its
# auto modes: 29 seen on PX4 SIH in HOLD; OFFBOARD: custom + stabilize, 17 seen).
_F = mavlink
_BASE_AUTO = (
    _F.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    | _F.MAV_MODE_FLAG_AUTO_ENABLED
    | _F.MAV_MODE_FLAG_GUIDED_ENABLED
    | _F.MAV_MODE_FLAG_STABILIZE_ENABLED
)
_BASE_OFFBOARD = _F.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | _F.MAV_MODE_FLAG_STABILIZE_ENABLED
_BASE_MANUAL = (
    _F.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    | _F.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
    | _F.MAV_MODE_FLAG_STABILIZE_ENABLED
)

PX4_PARAMS = (
    float_param(
        "COM_OF_LOSS_T",
        1.0,
        "offboard setpoints older than this (s) trigger the offboard-loss failsafe",
    ),
    int_param(
        "COM_OBL_RC_ACT",
        0,
        "offboard-loss action: 0 Position, 1 Altitude, 2 Stabilized (all three: Return without "
        "RC), 3 Return, 4 Land, 5 Hold, 6 Terminate, 7 Disarm",
    ),
    int_param(
        "COM_RC_OVERRIDE",
        1,
        "stick override (bit 0 auto modes, bit 1 offboard); PX4's default 1; no sticks here",
    ),
    int_param(
        "COM_LOW_BAT_ACT",
        3,
        "low-battery action: 0 warn, 2 land at critical, 3 return at critical, land at emergency",
    ),
    float_param("BAT_LOW_THR", 0.15, "low battery warning level (fraction)"),
    float_param("BAT_CRIT_THR", 0.07, "critical battery level (fraction)"),
    float_param("BAT_EMERGEN_THR", 0.05, "emergency battery level (fraction)"),
    float_param("COM_DISARM_LAND", 2.0, "auto-disarm this long after landing (s; < 0 off)"),
    float_param(
        "COM_DISARM_PRFLT", 10.0, "auto-disarm if armed on the ground and no takeoff (s; <= 0 off)"
    ),
    float_param("MIS_TAKEOFF_ALT", 2.5, "takeoff altitude above the takeoff point (m)"),
    float_param("MPC_LAND_SPEED", 0.7, "landing descent speed (m/s)"),
    float_param("RTL_RETURN_ALT", 30.0, "return altitude above home (m; PX4's default)"),
    int_param("MAV_SYS_ID", 1, "MAVLink system id (read only here)"),
)


class Px4:
    name = "px4"
    mav_autopilot = mavlink.MAV_AUTOPILOT_PX4
    modes = ModeTable(PX4_MODES)
    setpoint_failsafe_kind = "offboard_loss"

    def make_params(self) -> ParamStore:
        return ParamStore(PX4_PARAMS, ParamEncoding.BYTEWISE)

    def initial_mode(self) -> Mode:
        return self.modes.by_name("HOLD")

    def decode_set_mode(self, p1: float, p2: float, p3: float) -> Mode | None:
        if not (math.isfinite(p2) and math.isfinite(p3)):
            return None
        main, sub = int(p2), int(p3)
        if main != 4:  # only AUTO modes have sub modes
            sub = 0
        return self.modes.by_custom_mode(px4_custom_mode(main, sub))

    def arm_refusal(self, mode: Mode) -> Refusal | None:
        # Disarmed in OFFBOARD (after a landing flown from OFFBOARD), PX4's pre-arm checks fail
        # until the mode is changed: arming is denied.
        if mode.name in ("RTL", "LAND", "OFFBOARD"):
            return Refusal(mavlink.MAV_RESULT_DENIED, f"Arming denied: not in {mode.name}")
        return None

    def offboard_refusal(self, setpoint_age_s: float | None, params: ParamStore) -> Refusal | None:
        timeout = params.get("COM_OF_LOSS_T")
        if setpoint_age_s is None or setpoint_age_s > timeout:
            return Refusal(
                mavlink.MAV_RESULT_DENIED,
                "Switching to Offboard is currently not available: no setpoint stream",
            )
        return None

    def takeoff_plan(
        self, mode: Mode, p7: float, altitude_amsl_m: float, params: ParamStore
    ) -> TakeoffPlan | Refusal:
        # PX4's takeoff param7 is an AMSL altitude; NaN means MIS_TAKEOFF_ALT above here.
        alt = p7 - altitude_amsl_m if math.isfinite(p7) else params.get("MIS_TAKEOFF_ALT")
        if alt <= 0.5:
            return Refusal(
                mavlink.MAV_RESULT_DENIED, f"Takeoff denied: altitude {alt:.1f} m too low"
            )
        return TakeoffPlan(self.modes.by_name("TAKEOFF"), alt)

    def after_takeoff_mode(self, mode: Mode) -> Mode:
        return self.modes.by_name("HOLD")

    def setpoint_timeout_s(self, params: ParamStore) -> float:
        return params.get("COM_OF_LOSS_T")

    def setpoint_timeout_mode(self, params: ParamStore) -> Mode | None:
        action = params.get_int("COM_OBL_RC_ACT")
        if action in _OBL_CUT:
            return None
        return self.modes.by_name(_OBL_ACTIONS.get(action, "RTL"))

    def setpoint_timeout_disarms(self, params: ParamStore) -> str | None:
        return _OBL_CUT.get(params.get_int("COM_OBL_RC_ACT"))

    def battery_level(
        self, remaining_frac: float, capacity_mah: float, params: ParamStore
    ) -> BatteryLevel:
        if remaining_frac <= params.get("BAT_EMERGEN_THR"):
            return BatteryLevel.EMERGENCY
        if remaining_frac <= params.get("BAT_CRIT_THR"):
            return BatteryLevel.CRITICAL
        if remaining_frac <= params.get("BAT_LOW_THR"):
            return BatteryLevel.LOW
        return BatteryLevel.OK

    def battery_failsafe_mode(self, level: BatteryLevel, params: ParamStore) -> Mode | None:
        action = params.get_int("COM_LOW_BAT_ACT")
        if action == 2 and level.value >= BatteryLevel.CRITICAL.value:
            return self.modes.by_name("LAND")
        if action == 3 and level is BatteryLevel.EMERGENCY:
            return self.modes.by_name("LAND")
        if action in (1, 3) and level is BatteryLevel.CRITICAL:
            return self.modes.by_name("RTL")
        return None

    def land_disarm_delay_s(self, mode: Mode, params: ParamStore) -> float:
        delay = params.get("COM_DISARM_LAND")
        return delay if delay >= 0 else math.inf  # negative: disabled

    def preflight_disarm_s(self, params: ParamStore) -> float:
        delay = params.get("COM_DISARM_PRFLT")
        return delay if delay > 0 else math.inf  # 0 or negative: disabled

    def land_speed_m_s(self, params: ParamStore) -> float:
        return max(0.1, params.get("MPC_LAND_SPEED"))

    def rtl_altitude_m(self, params: ParamStore) -> float:
        return params.get("RTL_RETURN_ALT")

    def yaw_follows_travel(self, params: ParamStore) -> bool:
        return False

    def default_stream_rates_hz(self) -> dict[int, float]:
        m = mavlink
        return {
            m.MAVLINK_MSG_ID_SYS_STATUS: 1.0,
            m.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 1.0,
            m.MAVLINK_MSG_ID_ATTITUDE: 20.0,
            m.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: 10.0,
            m.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 10.0,
            m.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 10.0,
            m.MAVLINK_MSG_ID_GPS_RAW_INT: 1.0,
            m.MAVLINK_MSG_ID_BATTERY_STATUS: 1.0,
            m.MAVLINK_MSG_ID_HOME_POSITION: 0.5,
            m.MAVLINK_MSG_ID_VFR_HUD: 4.0,
        }

    def stream_rates_from_param(self, name: str, rate_hz: float) -> dict[int, float]:
        return {}

    def pilot_mode(self) -> Mode:
        return self.modes.by_name("POSCTL")

    def base_mode(self, mode: Mode) -> int:
        if mode.name == "OFFBOARD":
            return _BASE_OFFBOARD
        if mode.name in ("MANUAL", "ALTCTL", "POSCTL", "STABILIZED"):
            return _BASE_MANUAL
        return _BASE_AUTO

    def system_status(self, armed: bool, in_air: bool, failsafe: bool) -> int:
        if failsafe:
            return mavlink.MAV_STATE_CRITICAL
        return mavlink.MAV_STATE_ACTIVE if armed else mavlink.MAV_STATE_STANDBY

    def mode_text(self, mode: Mode, source: str, reason: str) -> str:
        # PX4 reports arming and mode changes through its events protocol, not STATUSTEXT
        # (MAVSDK saw none from PX4 SIH over a whole flight); failsafes do get one.
        return f"Failsafe activated: {reason}" if source == "failsafe" else ""

    def arm_text(self, armed: bool, reason: str) -> str:
        return ""

    def mode_after_disarm(self, mode: Mode, before_auto: Mode | None, reason: str) -> Mode | None:
        # After an auto landing PX4 goes back to the mode the land/return left: OFFBOARD when it
        # was flown from OFFBOARD (seen on PX4 SIH: disarmed in OFFBOARD, base_mode 17), else
        # Hold (AUTO.LOITER).
        if reason != "landed" or mode.name not in ("LAND", "RTL"):
            return None
        if before_auto is not None and before_auto.name == "OFFBOARD":
            return before_auto
        return self.modes.by_name("HOLD")
