"""MAVLink telemetry messages built from the simulated autopilot's state.

:class:`TelemetryMessages` is mixed into :class:`sitl.autopilot.vehicle.SimulatedAutopilot`;
its builders only read the vehicle (``state``, ``mode``, ``armed``, ``home_ned_m``, battery,
``config.origin``) and encode with its ``_mav`` codec. ``BUILDERS`` maps message ids to
builders (what SET_MESSAGE_INTERVAL and REQUEST_MESSAGE can ask for); ``DEFAULT_RATES_HZ`` are
the rates a "0 = default" interval restores.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sitl.autopilot.modes import Behaviour
from sitl.autopilot.telemetry import (
    INT16_MAX,
    PREARM_CHECK,
    SENSORS_OK,
    UINT16_MAX,
    euler_to_quaternion,
)
from sitl.dynamics import tilt_deg


class TelemetryMessages:
    """Message builders (mixin; see the module docstring for what it reads)."""

    _mav: Any
    state: Any
    mode: Any
    armed: bool
    config: Any
    home_ned_m: Any

    def _prearm_blocked(self) -> bool:
        """True while the pre-arm checks would fail in the current mode (SYS_STATUS bit)."""
        return False
    flavour: Any
    _battery_frac: float
    _rtl_landing: bool

    @property
    def in_air(self) -> bool:  # overridden by SimulatedAutopilot.in_air
        raise NotImplementedError

    def _altitude_amsl_m(self) -> float:
        return self.config.origin.alt_amsl_m - float(self.state.position_ned_m[2])

    def _landed_state(self) -> int:
        M = mavlink
        if self.state.on_ground:
            return M.MAV_LANDED_STATE_ON_GROUND
        b = self.mode.behaviour
        if b is Behaviour.TAKEOFF:
            return M.MAV_LANDED_STATE_TAKEOFF
        if b is Behaviour.LAND or (b is Behaviour.RTL and self._rtl_landing):
            return M.MAV_LANDED_STATE_LANDING
        return M.MAV_LANDED_STATE_IN_AIR

    def _battery_voltage_mv(self) -> int:
        return int(1000 * (13.2 + 3.6 * self._battery_frac))

    def _current_ca(self) -> int:
        if not self.armed:
            return 50
        return 1800 if self.in_air else 300

    def _msg_sys_status(self, now_s: float) -> Any:
        healthy = SENSORS_OK
        if not self.armed and self._prearm_blocked():
            healthy &= ~PREARM_CHECK  # e.g. PX4 disarmed in OFFBOARD: pre-arm checks fail
        return self._mav.sys_status_encode(
            SENSORS_OK,
            SENSORS_OK,
            healthy,
            250,
            self._battery_voltage_mv(),
            self._current_ca(),
            int(round(100 * self._battery_frac)),
            0,
            0,
            0,
            0,
            0,
            0,
        )

    def _msg_global_position(self, now_s: float) -> Any:
        p, v = self.state.position_ned_m, self.state.velocity_ned_m_s
        lat, lon, alt = self.config.origin.to_global(float(p[0]), float(p[1]), float(p[2]))
        rel = float(self.home_ned_m[2] - p[2])
        hdg = int(round((self.state.yaw_deg % 360.0) * 100)) % 36000
        return self._mav.global_position_int_encode(
            int(now_s * 1000),
            int(round(lat * 1e7)),
            int(round(lon * 1e7)),
            int(round(alt * 1000)),
            int(round(rel * 1000)),
            int(round(v[0] * 100)),
            int(round(v[1] * 100)),
            int(round(v[2] * 100)),
            hdg,
        )

    def _msg_local_position(self, now_s: float) -> Any:
        p, v = self.state.position_ned_m, self.state.velocity_ned_m_s
        return self._mav.local_position_ned_encode(
            int(now_s * 1000),
            float(p[0]),
            float(p[1]),
            float(p[2]),
            float(v[0]),
            float(v[1]),
            float(v[2]),
        )

    def _attitude_rad(self) -> tuple[float, float, float]:
        pitch_deg, roll_deg = tilt_deg(self.state)
        return math.radians(roll_deg), math.radians(pitch_deg), math.radians(self.state.yaw_deg)

    def _msg_attitude(self, now_s: float) -> Any:
        roll, pitch, yaw = self._attitude_rad()
        return self._mav.attitude_encode(
            int(now_s * 1000), roll, pitch, yaw, 0.0, 0.0, math.radians(self.state.yaw_rate_deg_s)
        )

    def _msg_attitude_quaternion(self, now_s: float) -> Any:
        roll, pitch, yaw = self._attitude_rad()
        q = euler_to_quaternion(roll, pitch, yaw)
        return self._mav.attitude_quaternion_encode(
            int(now_s * 1000), *q, 0.0, 0.0, math.radians(self.state.yaw_rate_deg_s)
        )

    def _msg_extended_sys_state(self, now_s: float) -> Any:
        return self._mav.extended_sys_state_encode(
            mavlink.MAV_VTOL_STATE_UNDEFINED, self._landed_state()
        )

    def _msg_battery_status(self, now_s: float) -> Any:
        volts = [self._battery_voltage_mv()] + [UINT16_MAX] * 9
        capacity_mah = 3300.0
        consumed = int(capacity_mah * (1.0 - self._battery_frac))
        return self._mav.battery_status_encode(
            0,
            mavlink.MAV_BATTERY_FUNCTION_ALL,
            mavlink.MAV_BATTERY_TYPE_LIPO,
            INT16_MAX,
            volts,
            self._current_ca(),
            consumed,
            -1,
            int(round(100 * self._battery_frac)),
        )

    def _msg_home_position(self, now_s: float) -> Any:
        h = self.home_ned_m
        lat, lon, alt = self.config.origin.to_global(float(h[0]), float(h[1]), float(h[2]))
        return self._mav.home_position_encode(
            int(round(lat * 1e7)),
            int(round(lon * 1e7)),
            int(round(alt * 1000)),
            float(h[0]),
            float(h[1]),
            float(h[2]),
            [1.0, 0.0, 0.0, 0.0],
            0.0,
            0.0,
            0.0,
        )

    def _msg_gps_raw(self, now_s: float) -> Any:
        p, v = self.state.position_ned_m, self.state.velocity_ned_m_s
        lat, lon, alt = self.config.origin.to_global(float(p[0]), float(p[1]), float(p[2]))
        speed = math.hypot(v[0], v[1])
        cog = (
            int(round((math.degrees(math.atan2(v[1], v[0])) % 360.0) * 100)) % 36000
            if speed > 0.2
            else UINT16_MAX
        )
        return self._mav.gps_raw_int_encode(
            int(now_s * 1e6),
            3,
            int(round(lat * 1e7)),
            int(round(lon * 1e7)),
            int(round(alt * 1000)),
            80,
            120,
            int(round(speed * 100)),
            cog,
            14,
        )

    def _msg_vfr_hud(self, now_s: float) -> Any:
        v = self.state.velocity_ned_m_s
        speed = float(math.hypot(v[0], v[1]))
        throttle = 0 if not self.armed else (50 if self.in_air else 10)
        return self._mav.vfr_hud_encode(
            speed,
            speed,
            int(self.state.yaw_deg % 360.0),
            throttle,
            self._altitude_amsl_m(),
            float(-v[2]),
        )

    def _msg_ekf_status(self, now_s: float) -> Any:
        M = mavlink
        flags = (
            M.EKF_ATTITUDE
            | M.EKF_VELOCITY_HORIZ
            | M.EKF_VELOCITY_VERT
            | M.EKF_POS_HORIZ_REL
            | M.EKF_POS_HORIZ_ABS
            | M.EKF_POS_VERT_ABS
            | M.EKF_PRED_POS_HORIZ_REL
            | M.EKF_PRED_POS_HORIZ_ABS
        )
        return self._mav.ekf_status_report_encode(flags, 0.05, 0.05, 0.05, 0.05, 0.0)

    def _msg_system_time(self, now_s: float) -> Any:
        return self._mav.system_time_encode(int(time.time() * 1e6), int(now_s * 1000))

    def _autopilot_version(self) -> Any:
        M = mavlink
        caps = (
            M.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT
            | M.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
            | M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
            | M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
            | M.MAV_PROTOCOL_CAPABILITY_MAVLINK2
        )
        if self.flavour.name == "px4":
            caps |= M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
            version = (1 << 24) | (15 << 16) | (0 << 8) | 255
        else:
            caps |= M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
            version = (4 << 24) | (6 << 16) | (0 << 8) | 255
        return self._mav.autopilot_version_encode(
            caps, version, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, 0x5117_0000_0000_0001
        )


DEFAULT_RATES_HZ = {
    mavlink.MAVLINK_MSG_ID_SYS_STATUS: 1.0,
    mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 1.0,
    mavlink.MAVLINK_MSG_ID_ATTITUDE: 20.0,
    mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: 10.0,
    mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 10.0,
    mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 10.0,
    mavlink.MAVLINK_MSG_ID_GPS_RAW_INT: 1.0,
    mavlink.MAVLINK_MSG_ID_BATTERY_STATUS: 1.0,
    mavlink.MAVLINK_MSG_ID_HOME_POSITION: 0.5,
    mavlink.MAVLINK_MSG_ID_VFR_HUD: 4.0,
    mavlink.MAVLINK_MSG_ID_SYSTEM_TIME: 1.0,
}

BUILDERS: dict[int, Callable[[Any, float], Any]] = {
    mavlink.MAVLINK_MSG_ID_SYS_STATUS: TelemetryMessages._msg_sys_status,
    mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: TelemetryMessages._msg_global_position,
    mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED: TelemetryMessages._msg_local_position,
    mavlink.MAVLINK_MSG_ID_ATTITUDE: TelemetryMessages._msg_attitude,
    mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: TelemetryMessages._msg_attitude_quaternion,
    mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: TelemetryMessages._msg_extended_sys_state,
    mavlink.MAVLINK_MSG_ID_BATTERY_STATUS: TelemetryMessages._msg_battery_status,
    mavlink.MAVLINK_MSG_ID_HOME_POSITION: TelemetryMessages._msg_home_position,
    mavlink.MAVLINK_MSG_ID_GPS_RAW_INT: TelemetryMessages._msg_gps_raw,
    mavlink.MAVLINK_MSG_ID_VFR_HUD: TelemetryMessages._msg_vfr_hud,
    mavlink.MAVLINK_MSG_ID_SYSTEM_TIME: TelemetryMessages._msg_system_time,
    mavlink.MAVLINK_MSG_ID_EKF_STATUS_REPORT: TelemetryMessages._msg_ekf_status,
}
