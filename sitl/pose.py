"""The vehicle pose handed from the dynamics to the camera renderer."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Pose:
    """Vehicle pose in the world.

    ``position_ned_m``: (north, east, down) in metres from the world origin.
    ``yaw_deg``: heading, degrees clockwise from north. ``pitch_deg`` (nose up positive) and
    ``roll_deg`` (right wing down positive) describe the body FRD frame relative to level.
    """

    position_ned_m: tuple[float, float, float]
    yaw_deg: float
    pitch_deg: float = 0.0
    roll_deg: float = 0.0
