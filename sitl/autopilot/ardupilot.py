"""ArduCopter flavour: plain mode numbers, GUIDED with GUID_TIMEOUT, stream rates on request."""

from __future__ import annotations

import math

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sitl.autopilot.flavour import BatteryLevel, Refusal, TakeoffPlan
from sitl.autopilot.modes import ARDUCOPTER_MODES, Mode, ModeTable
from sitl.autopilot.params import ParamEncoding, ParamStore, float_param, int_param

_I8 = mavlink.MAV_PARAM_TYPE_INT8
_I16 = mavlink.MAV_PARAM_TYPE_INT16
m = mavlink

# ArduPilot's stream groups (GCS_MAVLINK streams) and the messages the SITL sends for each.
STREAM_GROUPS: dict[str, tuple[int, ...]] = {
    "MAV1_RAW_SENS": (),
    "MAV1_EXT_STAT": (m.MAVLINK_MSG_ID_SYS_STATUS, m.MAVLINK_MSG_ID_GPS_RAW_INT),
    "MAV1_RC_CHAN": (),
    "MAV1_POSITION": (m.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, m.MAVLINK_MSG_ID_LOCAL_POSITION_NED),
    "MAV1_EXTRA1": (m.MAVLINK_MSG_ID_ATTITUDE,),
    "MAV1_EXTRA2": (m.MAVLINK_MSG_ID_VFR_HUD,),
    "MAV1_EXTRA3": (
        m.MAVLINK_MSG_ID_BATTERY_STATUS,
        m.MAVLINK_MSG_ID_EXTENDED_SYS_STATE,
        m.MAVLINK_MSG_ID_EKF_STATUS_REPORT,
        m.MAVLINK_MSG_ID_SYSTEM_TIME,
    ),
}
# REQUEST_DATA_STREAM stream ids (MAV_DATA_STREAM) -> the group parameter they set.
DATA_STREAM_GROUPS: dict[int, tuple[str, ...]] = {
    m.MAV_DATA_STREAM_ALL: tuple(STREAM_GROUPS),
    m.MAV_DATA_STREAM_RAW_SENSORS: ("MAV1_RAW_SENS",),
    m.MAV_DATA_STREAM_EXTENDED_STATUS: ("MAV1_EXT_STAT",),
    m.MAV_DATA_STREAM_RC_CHANNELS: ("MAV1_RC_CHAN",),
    m.MAV_DATA_STREAM_POSITION: ("MAV1_POSITION",),
    m.MAV_DATA_STREAM_EXTRA1: ("MAV1_EXTRA1",),
    m.MAV_DATA_STREAM_EXTRA2: ("MAV1_EXTRA2",),
    m.MAV_DATA_STREAM_EXTRA3: ("MAV1_EXTRA3",),
}

# BATT_FS_*_ACT: 0 none, 1 land, 2 RTL, 3 SmartRTL or RTL, 4 SmartRTL or land,
# 5 terminate (flown as land).
_BATT_ACTIONS = {1: "LAND", 2: "RTL", 3: "RTL", 4: "LAND", 5: "LAND"}

ARDUCOPTER_PARAMS = (
    float_param(
        "GUID_TIMEOUT",
        3.0,
        "GUIDED velocity/acceleration targets lapse after this (s); the vehicle stops",
    ),
    int_param("FENCE_ENABLE", 0, "circular/altitude fence on (1) or off (0)", _I8),
    int_param(
        "FENCE_TYPE", 7, "fence types (bits): 1 max altitude, 2 circle, 4 polygon, 8 min alt", _I8
    ),
    float_param("FENCE_RADIUS", 300.0, "circular fence radius around home (m)"),
    float_param("FENCE_ALT_MAX", 100.0, "fence maximum altitude above home (m)"),
    int_param("FENCE_ACTION", 1, "fence breach action: 0 report, 1 RTL or land, 2 land", _I8),
    int_param(
        "BATT_FS_LOW_ACT",
        0,
        "low-battery action: 0 none, 1 land, 2 RTL, 3 SmartRTL/RTL, 4 SmartRTL/land",
        _I8,
    ),
    int_param("BATT_FS_CRT_ACT", 1, "critical-battery action (same values)", _I8),
    int_param("BATT_CAPACITY", 3300, "battery capacity (mAh)"),
    int_param("BATT_LOW_MAH", 500, "low-battery failsafe below this remaining capacity (mAh)"),
    int_param("BATT_CRT_MAH", 230, "critical-battery failsafe below this remaining capacity (mAh)"),
    int_param("DISARM_DELAY", 10, "auto-disarm delay on the ground (s)", _I8),
    int_param("LAND_SPEED", 50, "final landing descent speed (cm/s)", _I16),
    int_param("RTL_ALT", 1500, "return altitude (cm)"),
    int_param(
        "FS_GCS_ENABLE",
        0,
        "ground-station (heartbeat) loss failsafe: 0 off, 1 RTL, 3 SmartRTL/RTL, 4 SmartRTL/land,"
        " 5 land",
        _I8,
    ),
    int_param(
        "WP_YAW_BEHAVIOR",
        2,
        "yaw in GUIDED velocity control without yaw: 0 hold, else face travel",
        _I8,
    ),
    int_param("MAV_SYSID", 1, "MAVLink system id (read only here)", _I16),
    *(
        int_param(name, 0, "stream rate of this group (Hz); 0 = off until requested", _I16)
        for name in STREAM_GROUPS
    ),
)


_GUIDED_FLAG_MODES = frozenset({"GUIDED", "LOITER", "RTL", "LAND", "POSHOLD", "BRAKE"})


class ArduCopter:
    name = "ardupilot"
    mav_autopilot = mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA
    modes = ModeTable(ARDUCOPTER_MODES)
    setpoint_failsafe_kind = "guided_timeout"

    def make_params(self) -> ParamStore:
        return ParamStore(ARDUCOPTER_PARAMS, ParamEncoding.CAST)

    def initial_mode(self) -> Mode:
        return self.modes.by_name("STABILIZE")

    def decode_set_mode(self, p1: float, p2: float, p3: float) -> Mode | None:
        if not math.isfinite(p2):
            return None
        return self.modes.by_custom_mode(int(p2))

    def arm_refusal(self, mode: Mode) -> Refusal | None:
        if mode.name in ("LAND", "BRAKE", "RTL"):
            return Refusal(mavlink.MAV_RESULT_FAILED, f"Arm: {mode.name} mode not armable")
        return None

    def offboard_refusal(self, setpoint_age_s: float | None, params: ParamStore) -> Refusal | None:
        return None

    def takeoff_plan(
        self, mode: Mode, p7: float, altitude_amsl_m: float, params: ParamStore
    ) -> TakeoffPlan | Refusal:
        if mode.name != "GUIDED":
            return Refusal(mavlink.MAV_RESULT_FAILED, "Takeoff: not in GUIDED")
        if not math.isfinite(p7) or p7 <= 0.0:
            return Refusal(mavlink.MAV_RESULT_FAILED, f"Takeoff: bad altitude {p7}")
        return TakeoffPlan(mode, p7)

    def after_takeoff_mode(self, mode: Mode) -> Mode:
        return mode

    def setpoint_timeout_s(self, params: ParamStore) -> float:
        return params.get("GUID_TIMEOUT")

    def setpoint_timeout_mode(self, params: ParamStore) -> Mode | None:
        return None

    def battery_level(
        self, remaining_frac: float, capacity_mah: float, params: ParamStore
    ) -> BatteryLevel:
        remaining_mah = remaining_frac * capacity_mah
        if remaining_mah <= params.get("BATT_CRT_MAH"):
            return BatteryLevel.CRITICAL
        if remaining_mah <= params.get("BATT_LOW_MAH"):
            return BatteryLevel.LOW
        return BatteryLevel.OK

    def battery_failsafe_mode(self, level: BatteryLevel, params: ParamStore) -> Mode | None:
        if level is BatteryLevel.OK:
            return None
        param = (
            "BATT_FS_CRT_ACT" if level.value >= BatteryLevel.CRITICAL.value else "BATT_FS_LOW_ACT"
        )
        name = _BATT_ACTIONS.get(params.get_int(param))
        return self.modes.by_name(name) if name else None

    def land_disarm_delay_s(self, mode: Mode, params: ParamStore) -> float:
        if mode.name in ("LAND", "RTL"):
            return 0.0
        return params.get("DISARM_DELAY") or math.inf  # 0: disabled

    def preflight_disarm_s(self, params: ParamStore) -> float:
        return params.get("DISARM_DELAY") or math.inf

    def land_speed_m_s(self, params: ParamStore) -> float:
        return max(0.1, params.get("LAND_SPEED") / 100.0)

    def rtl_altitude_m(self, params: ParamStore) -> float:
        return params.get("RTL_ALT") / 100.0

    def yaw_follows_travel(self, params: ParamStore) -> bool:
        return params.get_int("WP_YAW_BEHAVIOR") != 0

    def default_stream_rates_hz(self) -> dict[int, float]:
        return {}

    def stream_rates_from_param(self, name: str, rate_hz: float) -> dict[int, float]:
        return {msg_id: rate_hz for msg_id in STREAM_GROUPS.get(name, ())}

    def pilot_mode(self) -> Mode:
        return self.modes.by_name("LOITER")

    def base_mode(self, mode: Mode) -> int:
        # Custom mode, stabilize and manual input always (89 seen on the real SITL in GUIDED
        # and LAND); guided in the modes that fly themselves.
        base = (
            mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
            | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
            | mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
        )
        if mode.name in _GUIDED_FLAG_MODES:
            base |= mavlink.MAV_MODE_FLAG_GUIDED_ENABLED
        return base

    def system_status(self, armed: bool, in_air: bool, failsafe: bool) -> int:
        # Seen on the real SITL: STANDBY (3) disarmed and also armed on the ground, ACTIVE (4)
        # flying; CRITICAL (5) while a failsafe is active.
        if failsafe and armed:
            return mavlink.MAV_STATE_CRITICAL
        return mavlink.MAV_STATE_ACTIVE if armed and in_air else mavlink.MAV_STATE_STANDBY

    def mode_text(self, mode: Mode, source: str, reason: str) -> str:
        # ArduCopter does not announce commanded mode changes; failsafes are announced.
        if source != "failsafe":
            return ""
        return {"fence": "Fence Breach", "battery": "Battery failsafe"}.get(reason, reason)

    def arm_text(self, armed: bool, reason: str) -> str:
        return "Arming motors" if armed else "Disarming motors"

    def mode_after_disarm(self, mode: Mode, before_auto: Mode | None, reason: str) -> Mode | None:
        return None  # it stays in LAND after a landing (and cannot be armed there)

    def setpoint_timeout_disarms(self, params: ParamStore) -> str | None:
        return None
