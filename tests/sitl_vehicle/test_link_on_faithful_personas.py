"""The product's MAVSDK link against the personas, on what real firmware showed (issue 12):
``arm`` returns once the heartbeat shows armed; re-arming after a landing; one setpoint stream at
the caller's rate; MAVSDK identifying itself as a companion computer.

Real MAVSDK over UDP loopback; outcomes judged from the SITL (its truth and its state)."""

from __future__ import annotations

import asyncio
import time
from typing import Any

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.config import LinkConfig
from companion.types import VelocityCommand
from companion.vehicle.base import FlightMode
from companion.vehicle.mavsdk_link import MavsdkLink
from sitl.runner import run_sitl
from sitl.truth import events, read_truth
from tests.sitl_vehicle.helpers import options, scenario

pytestmark = [pytest.mark.sitl, pytest.mark.timeout(180)]
FLAVOURS = ["px4", "ardupilot"]


def link_for(url: str) -> MavsdkLink:
    return MavsdkLink(
        LinkConfig(address=url, connect_timeout_s=20.0, health_timeout_s=60.0,
                   arm_timeout_s=60.0, takeoff_timeout_s=60.0)
    )


async def stream(link: MavsdkLink, command: VelocityCommand, duration_s: float) -> None:
    for _ in range(int(duration_s * 20)):
        await link.set_velocity_body(command)
        await asyncio.sleep(0.05)


async def wait_until(predicate: Any, timeout_s: float = 30.0) -> None:
    async with asyncio.timeout(timeout_s):
        while not predicate():
            await asyncio.sleep(0.05)


@pytest.mark.parametrize("flavour", FLAVOURS)
async def test_arm_returns_armed_then_land_rearm_and_fly_again(tmp_path, flavour):
    """arm -> takeoff back to back (the heartbeat, at its fixed 1 Hz, shows armed up to a second
    after the ACK); land from OFFBOARD/GUIDED; arm again (PX4 sits disarmed in OFFBOARD,
    ArduCopter in LAND) and fly."""
    async with run_sitl(options(tmp_path, flavour), scenario=scenario()) as sitl:
        link = link_for(sitl.mavlink_url)
        try:
            await link.connect()
            await link.wait_healthy()
            for flight in range(2):
                await link.arm()
                assert link.telemetry().armed, f"flight {flight}: arm returned before armed"
                await link.takeoff(3.0)
                await stream(link, VelocityCommand.zero(), 1.2)
                await link.start_offboard()
                await stream(link, VelocityCommand(1.0, 0.0, 0.0, 0.0), 1.0)
                assert link.telemetry().flight_mode is FlightMode.OFFBOARD
                await link.land()
                await wait_until(lambda: not sitl.autopilot.armed)
                await wait_until(lambda: not link.telemetry().armed)
                if flight == 0:
                    expected = "OFFBOARD" if flavour == "px4" else "LAND"
                    assert sitl.autopilot.mode.name == expected
        finally:
            await link.close()
        records = read_truth(sitl.truth_path)
    assert len(events(records, "takeoff")) == 2
    # Never BRAKE before arming on ArduCopter (not armable); GUIDED instead.
    if flavour == "ardupilot":
        modes = [m["mode"] for m in events(records, "mode_change")]
        assert "BRAKE" not in modes


@pytest.mark.parametrize("flavour", FLAVOURS)
async def test_setpoints_reach_the_vehicle_at_the_callers_rate_only(tmp_path, flavour):
    """20 calls a second put 20 setpoints a second on the wire (MAVSDK's own 20 Hz re-send
    timer on top made about 26-40), and none once the calls stop."""
    async with run_sitl(options(tmp_path, flavour), scenario=scenario()) as sitl:
        link = link_for(sitl.mavlink_url)
        try:
            await link.connect()
            await link.wait_healthy()
            await link.arm()
            await link.takeoff(3.0)
            await stream(link, VelocityCommand.zero(), 1.2)
            await link.start_offboard()
            before = sitl.autopilot.setpoint_count
            t0 = time.monotonic()
            await stream(link, VelocityCommand(0.5, 0.0, 0.0, 0.0), 3.0)
            sent_s = time.monotonic() - t0
            count = sitl.autopilot.setpoint_count - before
            await link.stop_setpoints()
            idle = sitl.autopilot.setpoint_count
            await asyncio.sleep(0.5)
            after_idle = sitl.autopilot.setpoint_count
        finally:
            await link.close()
    assert count == 60  # one per call: 3 s x 20 Hz
    assert count / sent_s <= 21.0
    assert after_idle == idle  # nothing re-sent behind our back


async def test_mavsdk_identifies_itself_as_a_companion_computer(tmp_path):
    """The autopilot must not take the companion for a ground station (its heartbeat would stand
    in for the operator's and mask the data-link-loss failsafe)."""
    async with run_sitl(options(tmp_path, "px4"), scenario=scenario()) as sitl:
        seen: list[Any] = []
        handle = sitl.autopilot.handle

        def spy(msg: Any, now_s: float) -> None:
            if msg.get_type() == "HEARTBEAT":
                seen.append(msg)
            handle(msg, now_s)

        sitl.autopilot.handle = spy  # type: ignore[method-assign]
        link = link_for(sitl.mavlink_url)
        try:
            await link.connect()
            await wait_until(lambda: bool(seen), 5.0)
        finally:
            await link.close()
    assert {m.type for m in seen} == {mavlink.MAV_TYPE_ONBOARD_CONTROLLER}
    assert mavlink.MAV_TYPE_GCS not in {m.type for m in seen}
