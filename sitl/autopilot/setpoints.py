"""Decoding SET_POSITION_TARGET_LOCAL_NED into what the vehicle should track.

``type_mask`` bits (POSITION_TARGET_TYPEMASK) say which fields to IGNORE: 1/2/4 position x/y/z,
8/16/32 velocity, 64/128/256 acceleration, 512 force, 1024 yaw, 2048 yaw rate. MAVSDK's
``set_velocity_body`` sends frame 8 (BODY_NED) with mask 1479 (velocity + yaw rate).

Frames: 1 LOCAL_NED (absolute NED position, NED velocity); 7 LOCAL_OFFSET_NED (position relative
to the vehicle, NED velocity); 8 BODY_NED and 9 BODY_OFFSET_NED (position relative to the vehicle
and velocity, both rotated by the vehicle's yaw only: level, as PX4 and ArduCopter do).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from sitl.dynamics import body_to_ned

IGNORE_POS = 0b111
IGNORE_VEL = 0b111000
IGNORE_ACC = 0b111000000
IGNORE_YAW = 1024
IGNORE_YAW_RATE = 2048
SUPPORTED_FRAMES = (1, 7, 8, 9)


@dataclass(frozen=True)
class Setpoint:
    """A decoded target in NED. Exactly one of position/velocity is set (position wins).

    ``position_ned_m``/``velocity_ned_m_s``: shape (3,) or None. ``yaw_deg``/``yaw_rate_deg_s``:
    None when ignored. ``t_s``: SITL time of arrival.
    """

    t_s: float
    position_ned_m: np.ndarray | None
    velocity_ned_m_s: np.ndarray | None
    yaw_deg: float | None
    yaw_rate_deg_s: float | None
    frame: int
    type_mask: int


class SetpointError(ValueError):
    """A setpoint this vehicle does not accept (unsupported frame, nothing usable, non-finite)."""


def decode_local_ned(
    msg_frame: int,
    type_mask: int,
    xyz: tuple[float, float, float],
    vxyz: tuple[float, float, float],
    yaw_rad: float,
    yaw_rate_rad_s: float,
    position_ned_m: np.ndarray,
    yaw_deg: float,
    t_s: float,
) -> Setpoint:
    """Decode one SET_POSITION_TARGET_LOCAL_NED against the vehicle's current position and yaw."""
    if msg_frame not in SUPPORTED_FRAMES:
        raise SetpointError(f"frame {msg_frame} not supported; allowed: {SUPPORTED_FRAMES}")
    use_pos = (type_mask & IGNORE_POS) != IGNORE_POS
    use_vel = (type_mask & IGNORE_VEL) != IGNORE_VEL
    if not (use_pos or use_vel):
        raise SetpointError(f"type_mask {type_mask} carries neither position nor velocity")
    body = msg_frame in (8, 9)
    position = velocity = None
    if use_pos:
        if not all(math.isfinite(v) for v in xyz):
            raise SetpointError("non-finite position")
        if msg_frame == 1:
            position = np.array(xyz, dtype=float)
        else:
            offset = body_to_ned(*xyz, yaw_deg) if body else np.array(xyz, dtype=float)
            position = np.asarray(position_ned_m, dtype=float) + offset
    else:
        if not all(math.isfinite(v) for v in vxyz):
            raise SetpointError("non-finite velocity")
        velocity = body_to_ned(*vxyz, yaw_deg) if body else np.array(vxyz, dtype=float)
    yaw = None
    if not type_mask & IGNORE_YAW and math.isfinite(yaw_rad):
        yaw = math.degrees(yaw_rad)
    yaw_rate = None
    if not type_mask & IGNORE_YAW_RATE and math.isfinite(yaw_rate_rad_s):
        yaw_rate = math.degrees(yaw_rate_rad_s)
    return Setpoint(t_s, position, velocity, yaw, yaw_rate, msg_frame, type_mask)
