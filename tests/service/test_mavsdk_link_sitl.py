"""The real MAVSDK 4.x link against the SITL vehicle over UDP loopback (PX4 and ArduPilot)."""

from __future__ import annotations

import asyncio
import math
import time
from pathlib import Path

import pytest

from companion.config import FailsafeAuditConfig, LinkConfig
from companion.errors import VehicleTimeoutError
from companion.missions.truth import Truth, read_truth
from companion.safety import audit_failsafes, audit_params
from companion.types import VelocityCommand
from companion.vehicle.base import Autopilot, FlightMode
from companion.vehicle.mavsdk_link import MavsdkLink

from .sitl_fixture import free_udp_port, running_sitl, sitl_control

pytestmark = [pytest.mark.sitl, pytest.mark.timeout(180)]


async def stream(link: MavsdkLink, command: VelocityCommand, duration_s: float) -> None:
    for _ in range(int(duration_s * 20)):
        await link.set_velocity_body(command)
        await asyncio.sleep(0.05)


def truth_between(tmp_path: Path, wall_from_s: float) -> list[dict]:
    return Truth(read_truth(tmp_path / "truth.jsonl")).states_between(wall_from_s)


async def wait_mode(link: MavsdkLink, predicate, timeout_s: float = 10.0) -> FlightMode:
    async with asyncio.timeout(timeout_s):
        while not predicate(link.telemetry().flight_mode):
            await asyncio.sleep(0.05)
    return link.telemetry().flight_mode


@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
async def test_connect_audit_arm_takeoff_offboard_override_land(
    tmp_path: Path, autopilot: str
) -> None:
    async with running_sitl(tmp_path, autopilot) as info:
        link = MavsdkLink(
            LinkConfig(address=info["mavlink_url"], connect_timeout_s=20.0, health_timeout_s=90.0,
                       arm_timeout_s=90.0, takeoff_timeout_s=60.0)
        )
        try:
            await link.connect()
            tel = link.telemetry()
            assert tel.connected
            assert tel.autopilot is Autopilot(autopilot)
            await link.wait_healthy()
            params = await link.read_params(audit_params(tel.autopilot))
            assert all(v is not None for v in params.values()), params
            assert audit_failsafes(tel.autopilot, params, FailsafeAuditConfig(), 50.0) == []

            await link.arm()
            await link.takeoff(4.0)
            tel = link.telemetry()
            assert tel.armed and tel.in_air and tel.relative_altitude_m >= 3.6
            assert tel.home_set

            await stream(link, VelocityCommand.zero(), 1.2)  # pre-stream > 1 s
            await link.start_offboard()
            assert await wait_mode(link, lambda m: m is FlightMode.OFFBOARD) is FlightMode.OFFBOARD
            before = link.telemetry()
            await stream(link, VelocityCommand(1.5, 0.0, 0.0, 0.0), 2.0)
            after = link.telemetry()
            yaw = math.radians(before.yaw_deg)
            forward_m = (after.north_m - before.north_m) * math.cos(yaw) + (
                after.east_m - before.east_m
            ) * math.sin(yaw)
            assert forward_m > 1.0  # flew forward along its heading (body FRD)

            # stop_setpoints ends what MAVSDK re-sends at 20 Hz, without a word to the vehicle:
            # no setpoint arrives (the SITL's counter), the mode stays (well inside the
            # offboard-loss timeout, 1 s PX4 / 3 s ArduCopter), and a new setpoint streams again.
            await link.stop_setpoints()
            stopped_s = time.time()
            await asyncio.sleep(0.6)
            quiet = truth_between(tmp_path, stopped_s + 0.15)
            assert quiet and {s["mode"] for s in quiet} == {"OFFBOARD" if autopilot == "px4"
                                                            else "GUIDED"}
            assert quiet[-1]["setpoint_count"] == quiet[0]["setpoint_count"], quiet
            resumed_s = time.time()
            await stream(link, VelocityCommand.zero(), 0.5)
            again = truth_between(tmp_path, resumed_s)
            assert again[-1]["setpoint_count"] > quiet[-1]["setpoint_count"]
            assert again[-1]["mode"] == quiet[0]["mode"]
            # The fresh instance also leaves offboard (the hold retry after a link loss: HOLD /
            # BRAKE) and starts it again (a new `start`).
            await link.stop_setpoints()
            await link.hold()
            assert await wait_mode(link, lambda m: m is FlightMode.HOLD) is FlightMode.HOLD
            await stream(link, VelocityCommand.zero(), 1.2)
            await link.start_offboard()
            assert await wait_mode(link, lambda m: m is FlightMode.OFFBOARD) is FlightMode.OFFBOARD

            # The pilot flips the mode switch: seen in the heartbeat's flight mode.
            reply = await sitl_control(info["control_port"], {"fault": "mode_switch"})
            assert reply["ok"], reply
            mode = await wait_mode(link, lambda m: m is not FlightMode.OFFBOARD)
            assert mode is not FlightMode.OFFBOARD

            await link.land()
            assert await wait_mode(link, lambda m: m is FlightMode.LAND) is FlightMode.LAND
        finally:
            await link.close()
            await link.close()  # idempotent


async def test_connect_times_out_with_a_typed_error() -> None:
    link = MavsdkLink(
        LinkConfig(address=f"udpin://127.0.0.1:{free_udp_port()}", connect_timeout_s=1.0)
    )
    with pytest.raises(VehicleTimeoutError, match="no autopilot heartbeat"):
        await link.connect()
    await link.close()
