"""GPS-denied flight through the real MAVSDK link: the SITL vehicle without GPS (scenario
``nogps``: LOCAL_POSITION_NED only, no GPS_RAW_INT / GLOBAL_POSITION_INT / HOME_POSITION) over UDP
loopback, with ``link.position_source: local``."""

from __future__ import annotations

import asyncio
import math
import time
from pathlib import Path

import pytest

from companion.config import LinkConfig, SafetyConfig
from companion.errors import VehicleTimeoutError
from companion.missions.truth import Truth, read_truth
from companion.safety import LimitReason, SafetyEnvelope
from companion.types import VelocityCommand
from companion.vehicle.base import FlightMode
from companion.vehicle.mavsdk_link import MavsdkLink

from .sitl_fixture import running_sitl

pytestmark = [pytest.mark.sitl, pytest.mark.timeout(180)]


async def _stream(link: MavsdkLink, command: VelocityCommand, duration_s: float) -> None:
    for _ in range(int(duration_s * 20)):
        await link.set_velocity_body(command)
        await asyncio.sleep(0.05)


def _link(url: str, source: str, **extra: float) -> MavsdkLink:
    return MavsdkLink(LinkConfig(
        address=url, connect_timeout_s=20.0, arm_timeout_s=60.0, takeoff_timeout_s=60.0,
        position_source=source, **extra,  # type: ignore[arg-type]
    ))


@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
async def test_without_gps_global_refuses_with_the_fix_and_local_flies(
    tmp_path: Path, autopilot: str
) -> None:
    async with running_sitl(tmp_path, autopilot, scenario="nogps") as info:
        # position_source global (the default) waits for a GPS fix that never comes, and says how
        link = _link(info["mavlink_url"], "global", health_timeout_s=4.0)
        try:
            await link.connect()
            with pytest.raises(VehicleTimeoutError, match="global position") as err:
                await link.wait_healthy()
            assert "position_source: local" in str(err.value)
            tel = link.telemetry()
            assert not tel.home_set and math.isnan(tel.north_m)  # nothing global arrived
        finally:
            await link.close()

        link = _link(info["mavlink_url"], "local", health_timeout_s=30.0)
        try:
            await link.connect()
            await link.wait_healthy()
            await link.arm()
            await link.takeoff(3.0)
            tel = link.telemetry()
            # height above where it armed, from the local frame alone
            assert tel.in_air and tel.home_set and tel.relative_altitude_m >= 2.7
            await _stream(link, VelocityCommand.zero(), 1.2)
            await link.start_offboard()
            async with asyncio.timeout(10.0):
                while link.telemetry().flight_mode is not FlightMode.OFFBOARD:
                    await asyncio.sleep(0.05)
            await _stream(link, VelocityCommand(1.5, 0.0, 0.0, 0.0), 2.5)
            tel = link.telemetry()
            now = time.time()
            assert now - tel.t_position_s < 0.5  # fresh, from LOCAL_POSITION_NED
            assert tel.north_m > 2.0 and abs(tel.east_m) < 0.5  # flew north (start yaw 0)
            # north/east agree with the SITL's ground truth (home: the start point, where it armed)
            truth = Truth(read_truth(tmp_path / "truth.jsonl"))
            true_ned = truth.position_at(tel.t_position_s)
            assert true_ned is not None
            assert math.hypot(tel.north_m - true_ned[0], tel.east_m - true_ned[1]) < 0.5
            assert abs(tel.relative_altitude_m + true_ned[2]) < 0.3
            # the envelope works on it: not stale, and the geofence bites past its radius
            envelope = SafetyEnvelope(SafetyConfig(geofence_radius_m=1.0), 0.5)
            limited = envelope.limit(VelocityCommand(1.0, 0.0, 0.0, 0.0), tel, now)
            assert LimitReason.TELEMETRY_STALE not in limited.reasons
            assert LimitReason.GEOFENCE in limited.reasons
            assert limited.command.forward_m_s < 0.0  # back inside, toward home
            await link.land()
        finally:
            await link.close()
