"""End-to-end fixtures: a SITL subprocess on free ports and the real service against it.

``fly(scenario, ...)`` opens a :class:`companion.missions.mission.Flight` (SITL subprocess with
explicit free MAVLink/bind/camera/control ports, the in-process service connected over real
MAVSDK UDP loopback) in the test's tmp directory; teardown shuts the service down and kills the
SITL, whatever the test did. Outcomes are judged from the SITL's ground-truth file.
"""

from __future__ import annotations

import math
from collections.abc import AsyncIterator, Awaitable, Callable
from pathlib import Path
from typing import Any

import pytest

from companion.missions.mission import Flight, MissionSpec

FlyFactory = Callable[..., Awaitable[Flight]]


@pytest.fixture
async def fly(tmp_path: Path) -> AsyncIterator[FlyFactory]:
    flights: list[Flight] = []

    async def start(scenario: str, **spec: Any) -> Flight:
        out = tmp_path / f"{Path(scenario).stem}-{len(flights)}"
        flight = Flight(MissionSpec(scenario=scenario, out_dir=out, **spec))
        flights.append(flight)
        await flight.open()
        return flight

    yield start
    for flight in flights:
        await flight.close()
        if flight.sitl is not None:
            assert flight.sitl.returncode is not None, "the SITL subprocess outlived the test"


def speed_m_s(state: dict[str, Any]) -> float:
    """Horizontal ground speed of a truth ``state`` record."""
    v = state["velocity_ned_m_s"]
    return math.hypot(v[0], v[1])


async def wait_moving(flight: Flight, speed: float = 0.5, timeout_s: float = 20.0) -> None:
    """Wait until the truth shows the vehicle flying the mission (OFFBOARD for 2 s at least)
    faster than ``speed`` m/s."""
    start = flight.t_mission_start_s or 0.0
    ok = await flight.wait_until(
        lambda f: (
            (s := f.truth().last_state()) is not None
            and float(s["wall_time_s"]) > start + 2.0
            and s["mode"] in ("OFFBOARD", "GUIDED")
            and speed_m_s(s) > speed
        ),
        timeout_s,
        what="the vehicle moving",
    )
    assert ok, f"the vehicle never flew faster than {speed} m/s: {flight.failure}"
