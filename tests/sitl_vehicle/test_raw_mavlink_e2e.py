"""End to end over UDP with a raw pymavlink ground station: link loss, low battery, garbage,
ArduPilot stream rates. Outcomes judged from what arrives on the wire and from the truth file."""

from __future__ import annotations

import asyncio
import contextlib
import math
import time
from collections.abc import AsyncIterator

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sitl.autopilot.modes import px4_custom_mode
from sitl.runner import Sitl, run_sitl
from sitl.truth import events, read_truth
from tests.sitl_vehicle.helpers import RawGcs, options, scenario, stream_setpoints, take_off

pytestmark = pytest.mark.sitl
M = mavlink
PX4_HOLD = px4_custom_mode(4, 3)
PX4_RTL = px4_custom_mode(4, 5)
PX4_POSCTL = px4_custom_mode(3)


@contextlib.asynccontextmanager
async def sitl_and_gcs(tmp_path, flavour: str) -> AsyncIterator[tuple[Sitl, RawGcs]]:
    opts = options(tmp_path, flavour)
    gcs = await RawGcs.listen(opts.mavlink_port)
    try:
        async with run_sitl(opts, scenario=scenario()) as sitl:
            await gcs.connected()
            yield sitl, gcs
    finally:
        gcs.close()


async def test_link_loss_drops_both_directions_for_its_duration(tmp_path):
    async with sitl_and_gcs(tmp_path, "px4") as (sitl, gcs):
        await take_off(gcs, "px4")
        await gcs.wait_for("HEARTBEAT", lambda m: m.custom_mode == PX4_HOLD, timeout_s=8)
        setpoints = asyncio.create_task(stream_setpoints(gcs, 1.0, 4.5))
        await asyncio.sleep(0.5)
        assert await gcs.command(M.MAV_CMD_DO_SET_MODE, 129, 6, 0) == M.MAV_RESULT_ACCEPTED
        await asyncio.sleep(0.5)

        sent_before = sitl.endpoint.stats.messages_out
        sitl.inject("link_loss", 2.0)
        t_begin = time.monotonic()
        gcs.send(
            gcs.mav.command_long_encode(1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0, 242, 0, 0, 0, 0, 0, 0)
        )
        await asyncio.sleep(1.9)
        during = [m for t, m in gcs.received if t_begin + 0.3 < t < t_begin + 1.9]
        sent_during = sitl.endpoint.stats.messages_out - sent_before
        count_in_during = sitl.endpoint.stats.dropped_in
        await asyncio.sleep(0.4)
        hb = await gcs.wait_for("HEARTBEAT", timeout_s=2.0, since=t_begin + 2.0)
        assert await gcs.command(M.MAV_CMD_REQUEST_MESSAGE, 242) == M.MAV_RESULT_ACCEPTED
        await setpoints
        records = read_truth(sitl.truth_path)

    assert during == [] and sent_during == 0  # nothing out
    assert count_in_during >= 20  # the setpoints (and the command) were dropped on the way in
    # The vehicle lost its setpoints with the link: PX4 failed safe; COM_OBL_RC_ACT 0 (Position)
    # needs RC, without it PX4 returns (seen on PX4 SIH).
    assert hb.custom_mode == PX4_RTL
    (fs,) = events(records, "failsafe")
    assert fs["kind"] == "offboard_loss"
    begin, end = events(records, "fault_begin")[0], events(records, "fault_end")[0]
    commands_during = [
        r for r in events(records, "command") if begin["t_s"] < r["t_s"] < end["t_s"]
    ]
    assert commands_during == []  # the request sent during the loss never arrived
    assert end["t_s"] - begin["t_s"] == pytest.approx(2.0, abs=0.2)
    link = [(r["t_s"], r["link_up"]) for r in records if r["event"] == "state"]
    assert all(not up for t, up in link if begin["t_s"] + 0.05 < t < end["t_s"] - 0.05)
    assert link[-1][1]


@pytest.mark.parametrize(
    ("flavour", "mode_name", "custom"), [("px4", "RTL", PX4_RTL), ("ardupilot", "LAND", 9)]
)
async def test_low_battery_fault_triggers_the_battery_failsafe(
    tmp_path, flavour, mode_name, custom
):
    async with sitl_and_gcs(tmp_path, flavour) as (sitl, gcs):
        if flavour == "ardupilot":
            gcs.send(gcs.mav.request_data_stream_encode(1, 1, M.MAV_DATA_STREAM_ALL, 4, 1))
        await take_off(gcs, flavour)
        await gcs.wait_for("GLOBAL_POSITION_INT", lambda m: m.relative_alt > 2000, timeout_s=8)
        t = time.monotonic()
        sitl.inject("low_battery", params={"remaining_percent": 6})
        hb = await gcs.wait_for(
            "HEARTBEAT", lambda m: m.custom_mode == custom, timeout_s=3.0, since=t
        )
        batt = await gcs.wait_for("BATTERY_STATUS", timeout_s=3.0, since=t + 0.01)
        text = await gcs.wait_for(
            "STATUSTEXT", lambda m: "Battery" in m.text, timeout_s=3.0, since=t
        )
        records = read_truth(sitl.truth_path)
    assert hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
    assert batt.battery_remaining <= 6 and text.severity == M.MAV_SEVERITY_CRITICAL
    (fs,) = events(records, "failsafe")
    assert fs["kind"] == "battery" and fs["action"] == mode_name


async def test_garbage_datagrams_do_not_crash_the_vehicle(tmp_path):
    rng = np.random.default_rng(3)
    async with sitl_and_gcs(tmp_path, "px4") as (sitl, gcs):
        valid = gcs.mav.command_long_encode(
            1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0
        ).pack(gcs.mav)
        for _ in range(200):
            gcs.send_raw(
                rng.integers(0, 256, size=int(rng.integers(1, 300)), dtype=np.uint8).tobytes()
            )
        gcs.send_raw(b"\xfd" + bytes(300))  # MAVLink 2 magic then nonsense
        gcs.send_raw(valid[:7])  # truncated frame
        bad_crc = bytearray(valid)
        bad_crc[-1] ^= 0xFF
        gcs.send_raw(bytes(bad_crc))
        gcs.send_raw(bytes(60000))
        # Well-formed messages with hostile contents.
        gcs.send(gcs.mav.command_long_encode(1, 1, 65000, 0, *[math.nan] * 7))
        gcs.send(gcs.mav.set_position_target_local_ned_encode(0, 1, 1, 77, 0, *[math.inf] * 11))
        gcs.send(gcs.mav.param_set_encode(1, 1, b"\xff\xfe", math.nan, 200))
        gcs.send(gcs.mav.param_request_read_encode(1, 1, b"", 30000))
        gcs.send(gcs.mav.request_data_stream_encode(1, 1, 250, 65535, 1))
        gcs.send(
            gcs.mav.command_int_encode(
                1,
                1,
                0,
                M.MAV_CMD_DO_SET_MODE,
                0,
                0,
                math.nan,
                0,
                0,
                0,
                2**31 - 1,
                -(2**31),
                math.nan,
            )
        )
        await asyncio.sleep(0.3)
        t = time.monotonic()
        assert await gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
        assert await gcs.wait_for(
            "HEARTBEAT", lambda m: m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED, 2.0, t
        )
        unknown = [m for m in gcs.of_type("COMMAND_ACK") if m.command == 65000]
        stats = sitl.endpoint.stats
    assert unknown and unknown[0].result == M.MAV_RESULT_UNSUPPORTED
    assert stats.bad_in >= 100


async def test_ardupilot_streams_little_until_rates_are_requested(tmp_path):
    async with sitl_and_gcs(tmp_path, "ardupilot") as (sitl, gcs):
        await asyncio.sleep(1.5)
        before = {m.get_type() for _, m in gcs.received}
        t = time.monotonic()
        gcs.send(gcs.mav.request_data_stream_encode(1, 1, M.MAV_DATA_STREAM_POSITION, 10, 1))
        await gcs.wait_for("GLOBAL_POSITION_INT", timeout_s=2.0, since=t)
        assert (
            await gcs.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_SYS_STATUS, 500_000)
            == 0
        )
        status = await gcs.wait_for("SYS_STATUS", timeout_s=2.0, since=t)
    assert before == {"HEARTBEAT"}
    assert status.onboard_control_sensors_health & M.MAV_SYS_STATUS_PREARM_CHECK


async def test_one_way_link_loss_vehicle_keeps_hearing_setpoints(tmp_path):
    async with sitl_and_gcs(tmp_path, "px4") as (sitl, gcs):
        setpoints = asyncio.create_task(stream_setpoints(gcs, 0.0, 3.0))
        await asyncio.sleep(0.3)
        assert await gcs.command(M.MAV_CMD_DO_SET_MODE, 129, 6, 0) == M.MAV_RESULT_ACCEPTED
        n0 = sitl.autopilot.setpoint_count
        sitl.inject("link_loss", 1.5, {"direction": "out"})
        t = time.monotonic()
        await asyncio.sleep(1.4)
        heard = [m for s, m in gcs.received if t + 0.3 < s < t + 1.4]
        n1 = sitl.autopilot.setpoint_count
        await setpoints
        mode = sitl.autopilot.mode.name
        records = read_truth(sitl.truth_path)
    assert heard == [] and n1 - n0 >= 20  # silent, but still listening
    assert mode == "OFFBOARD" and events(records, "failsafe") == []
