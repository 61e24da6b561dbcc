"""The autopilot link: a small Protocol (:mod:`.base`), the MAVSDK 4.x implementation
(:mod:`.mavsdk_link`, the only module that imports ``mavsdk``) and an in-memory fake (:mod:`.fake`).
"""

from typing import TYPE_CHECKING

from companion.vehicle.base import (
    Autopilot,
    FlightMode,
    TelemetrySnapshot,
    VehicleLink,
)

if TYPE_CHECKING:
    from companion.config import LinkConfig

__all__ = ["Autopilot", "FlightMode", "TelemetrySnapshot", "VehicleLink", "open_link"]


def open_link(config: "LinkConfig") -> VehicleLink:
    """Build the MAVSDK link for a :class:`companion.config.LinkConfig` (not yet connected)."""
    from companion.vehicle.mavsdk_link import MavsdkLink

    return MavsdkLink(config)
