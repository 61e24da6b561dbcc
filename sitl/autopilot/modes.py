"""Flight modes: their names, how they go on the wire, and what the SITL does in them.

Each mode has a name (as the autopilot's ground stations show it), the ``custom_mode`` the
heartbeat carries, and the *behaviour* the simulated vehicle runs in it. Modes that need pilot
sticks (manual, stabilized, altitude, position) are flown "sticks centred": the vehicle holds its
position, which is what a real multirotor in position mode does with no stick input.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum


class Behaviour(Enum):
    """What the simulated vehicle does in a mode."""

    HOLD = "hold"  # hold the position captured on entry (or rest on the ground)
    OFFBOARD = "offboard"  # track external setpoints (PX4 OFFBOARD, ArduPilot GUIDED)
    TAKEOFF = "takeoff"  # climb to the takeoff altitude above the current point
    LAND = "land"  # descend at the landing speed over the current point, then disarm
    RTL = "rtl"  # climb to the return altitude, fly home, land


@dataclass(frozen=True)
class Mode:
    name: str
    custom_mode: int
    behaviour: Behaviour


def px4_custom_mode(main: int, sub: int = 0) -> int:
    """PX4's ``custom_mode``: main mode in bits 16-23, sub mode in bits 24-31."""
    return (main << 16) | (sub << 24)


PX4_MAIN_MANUAL = 1
PX4_MAIN_ALTCTL = 2
PX4_MAIN_POSCTL = 3
PX4_MAIN_AUTO = 4
PX4_MAIN_ACRO = 5
PX4_MAIN_OFFBOARD = 6
PX4_MAIN_STABILIZED = 7
PX4_SUB_AUTO_TAKEOFF = 2
PX4_SUB_AUTO_LOITER = 3
PX4_SUB_AUTO_RTL = 5
PX4_SUB_AUTO_LAND = 6

PX4_MODES: tuple[Mode, ...] = (
    Mode("MANUAL", px4_custom_mode(PX4_MAIN_MANUAL), Behaviour.HOLD),
    Mode("ALTCTL", px4_custom_mode(PX4_MAIN_ALTCTL), Behaviour.HOLD),
    Mode("POSCTL", px4_custom_mode(PX4_MAIN_POSCTL), Behaviour.HOLD),
    Mode("STABILIZED", px4_custom_mode(PX4_MAIN_STABILIZED), Behaviour.HOLD),
    Mode("OFFBOARD", px4_custom_mode(PX4_MAIN_OFFBOARD), Behaviour.OFFBOARD),
    Mode("TAKEOFF", px4_custom_mode(PX4_MAIN_AUTO, PX4_SUB_AUTO_TAKEOFF), Behaviour.TAKEOFF),
    Mode("HOLD", px4_custom_mode(PX4_MAIN_AUTO, PX4_SUB_AUTO_LOITER), Behaviour.HOLD),
    Mode("RTL", px4_custom_mode(PX4_MAIN_AUTO, PX4_SUB_AUTO_RTL), Behaviour.RTL),
    Mode("LAND", px4_custom_mode(PX4_MAIN_AUTO, PX4_SUB_AUTO_LAND), Behaviour.LAND),
)

ARDUCOPTER_MODES: tuple[Mode, ...] = (
    Mode("STABILIZE", 0, Behaviour.HOLD),
    Mode("ALT_HOLD", 2, Behaviour.HOLD),
    Mode("GUIDED", 4, Behaviour.OFFBOARD),
    Mode("LOITER", 5, Behaviour.HOLD),
    Mode("RTL", 6, Behaviour.RTL),
    Mode("LAND", 9, Behaviour.LAND),
    Mode("POSHOLD", 16, Behaviour.HOLD),
    Mode("BRAKE", 17, Behaviour.HOLD),
)


class ModeTable:
    """Lookup of a flavour's modes by name and by ``custom_mode``."""

    def __init__(self, modes: tuple[Mode, ...]) -> None:
        self.modes = modes
        self._by_name = {m.name: m for m in modes}
        self._by_custom = {m.custom_mode: m for m in modes}

    def by_name(self, name: str) -> Mode:
        try:
            return self._by_name[name.upper()]
        except KeyError:
            allowed = ", ".join(self._by_name)
            raise ValueError(f"unknown flight mode {name!r}; allowed: {allowed}") from None

    def by_custom_mode(self, custom_mode: int) -> Mode | None:
        return self._by_custom.get(custom_mode)

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(self._by_name)
