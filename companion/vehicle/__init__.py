"""The autopilot link: a small Protocol (:mod:`.base`), the MAVSDK 4.x implementation
(:mod:`.mavsdk_link`, the only module that imports ``mavsdk``) and an in-memory fake (:mod:`.fake`).
"""

from companion.vehicle.base import (
    Autopilot,
    FlightMode,
    TelemetrySnapshot,
    VehicleLink,
)

__all__ = ["Autopilot", "FlightMode", "TelemetrySnapshot", "VehicleLink", "open_link"]


def open_link(config):  # noqa: ANN001, ANN201 - thin factory
    """Build the MAVSDK link for a :class:`companion.config.LinkConfig` (not yet connected);
    with ``dry_run`` wrapped in :class:`companion.vehicle.dryrun.DryRunLink` (never commands)."""
    from companion.vehicle.mavsdk_link import MavsdkLink

    link = MavsdkLink(config)
    if getattr(config, "dry_run", False):
        from companion.vehicle.dryrun import DryRunLink

        return DryRunLink(link)
    return link
