"""Telemetry messages built from the vehicle's state, and their stream scheduler."""

from __future__ import annotations

import math
from dataclasses import dataclass

from pymavlink.dialects.v20 import ardupilotmega as mavlink

EARTH_RADIUS_M = 6_378_137.0
UINT16_MAX = 65535
INT16_MAX = 32767
MAX_STREAM_RATE_HZ = 100.0  # the fastest any message is streamed

PREARM_CHECK = mavlink.MAV_SYS_STATUS_PREARM_CHECK
# Sensors reported present, enabled and healthy: gyro, accel, mag, baro, GPS, pre-arm check.
SENSORS_OK = (
    mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO
    | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG
    | mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
    | mavlink.MAV_SYS_STATUS_SENSOR_GPS
    | mavlink.MAV_SYS_STATUS_PREARM_CHECK
)


@dataclass(frozen=True)
class GeoOrigin:
    """Latitude/longitude/altitude (AMSL) of the world NED origin. Default: PX4 SITL's Zurich."""

    lat_deg: float = 47.397742
    lon_deg: float = 8.545594
    alt_amsl_m: float = 488.0

    def to_global(self, n_m: float, e_m: float, d_m: float) -> tuple[float, float, float]:
        """Flat-earth NED -> (lat_deg, lon_deg, alt_amsl_m); fine for a few km."""
        lat = self.lat_deg + math.degrees(n_m / EARTH_RADIUS_M)
        lon = self.lon_deg + math.degrees(
            e_m / (EARTH_RADIUS_M * math.cos(math.radians(self.lat_deg)))
        )
        return lat, lon, self.alt_amsl_m - d_m


def euler_to_quaternion(
    roll_rad: float, pitch_rad: float, yaw_rad: float
) -> tuple[float, float, float, float]:
    """ZYX Euler angles -> quaternion (w, x, y, z)."""
    cr, sr = math.cos(roll_rad / 2), math.sin(roll_rad / 2)
    cp, sp = math.cos(pitch_rad / 2), math.sin(pitch_rad / 2)
    cy, sy = math.cos(yaw_rad / 2), math.sin(yaw_rad / 2)
    return (
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    )


class StreamScheduler:
    """Per-message-id stream intervals and their next due times (SITL seconds)."""

    def __init__(self, rates_hz: dict[int, float], defaults_hz: dict[int, float]) -> None:
        self._defaults = dict(defaults_hz)
        self._interval: dict[int, float] = {}
        self._due: dict[int, float] = {}
        for msg_id, rate in rates_hz.items():
            self.set_rate(msg_id, rate, 0.0)

    def set_rate(self, msg_id: int, rate_hz: float, now_s: float) -> None:
        """Stream ``msg_id`` at ``rate_hz``; 0 or less stops it."""
        if rate_hz <= 0 or not math.isfinite(rate_hz):
            self._interval.pop(msg_id, None)
            self._due.pop(msg_id, None)
            return
        interval = 1.0 / min(rate_hz, MAX_STREAM_RATE_HZ)
        self._interval[msg_id] = interval
        self._due[msg_id] = min(self._due.get(msg_id, now_s), now_s + interval)

    def set_interval_us(self, msg_id: int, interval_us: float, now_s: float) -> None:
        """MAV_CMD_SET_MESSAGE_INTERVAL semantics: -1 stop, 0 default rate, else the interval."""
        if interval_us < 0:
            self.set_rate(msg_id, 0.0, now_s)
        elif interval_us == 0:
            self.set_rate(msg_id, self._defaults.get(msg_id, 0.0), now_s)
        else:
            self.set_rate(msg_id, 1e6 / interval_us, now_s)

    def interval_us(self, msg_id: int) -> int:
        """Current interval (us) as MESSAGE_INTERVAL reports it; -1 when not streamed."""
        interval = self._interval.get(msg_id)
        return -1 if interval is None else int(round(interval * 1e6))

    def due(self, now_s: float) -> list[int]:
        """Message ids due now; advances their due times."""
        out = []
        for msg_id, due in self._due.items():
            if now_s >= due:
                out.append(msg_id)
                interval = self._interval[msg_id]
                nxt = due + interval
                self._due[msg_id] = nxt if nxt > now_s else now_s + interval
        return out
