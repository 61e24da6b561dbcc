"""A vehicle without GPS (``AutopilotConfig.gps`` False): an indoor vehicle holding position on
vision / motion capture, as PX4 with external vision and no GPS receiver reports itself.

It never sends GPS_RAW_INT, GLOBAL_POSITION_INT or HOME_POSITION (no fix, so no global position
and no global home), streamed or requested; SYS_STATUS has the MAVLink "computer vision position"
bit instead of GPS (MAVSDK then reports local position OK, global position not OK); the EKF
status has relative horizontal position only (MAVSDK judges ArduPilot's global position from its
absolute bits). Applied to each message as it is sent (:func:`as_sent_without_gps`), so the
message builders stay those of the vehicle with GPS.
"""

from __future__ import annotations

from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

M = mavlink
GPS_ONLY_MESSAGES = frozenset(
    {
        M.MAVLINK_MSG_ID_GPS_RAW_INT,
        M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
        M.MAVLINK_MSG_ID_HOME_POSITION,
    }
)
_GPS = M.MAV_SYS_STATUS_SENSOR_GPS
_VISION = M.MAV_SYS_STATUS_SENSOR_VISION_POSITION
_EKF_ABSOLUTE = M.EKF_POS_HORIZ_ABS | M.EKF_PRED_POS_HORIZ_ABS
_SENSOR_FIELDS = (
    "onboard_control_sensors_present",
    "onboard_control_sensors_enabled",
    "onboard_control_sensors_health",
)


def as_sent_without_gps(msg: Any) -> Any | None:
    """``msg`` as a vehicle without GPS sends it (changed in place), or None if it sends none."""
    msg_id = msg.get_msgId()
    if msg_id in GPS_ONLY_MESSAGES:
        return None
    if msg_id == M.MAVLINK_MSG_ID_SYS_STATUS:
        for name in _SENSOR_FIELDS:
            setattr(msg, name, (int(getattr(msg, name)) & ~_GPS) | _VISION)
    elif msg_id == M.MAVLINK_MSG_ID_EKF_STATUS_REPORT:
        msg.flags = int(msg.flags) & ~_EKF_ABSOLUTE
    return msg
