"""End to end: real MAVSDK (native, in-process) flies the SITL over UDP loopback; outcomes are
judged from the ground-truth file."""

from __future__ import annotations

import asyncio
import json
import math

import numpy as np
import pytest
from mavsdk.plugins.telemetry import FlightMode

from sitl.runner import run_sitl
from sitl.truth import events, read_truth
from tests.sitl_vehicle.helpers import options, scenario
from tests.sitl_vehicle.mavsdk_client import connect

pytestmark = pytest.mark.sitl
FLAVOURS = ["px4", "ardupilot"]


def states_between(records, t0, t1):
    return [r for r in records if r["event"] == "state" and t0 <= r["t_s"] <= t1]


@pytest.mark.parametrize("flavour", FLAVOURS)
async def test_offboard_forward_flight_moves_three_metres_along_heading(tmp_path, flavour):
    yaw = 60.0  # not north, so body-forward and NED differ
    opts = options(tmp_path, flavour)
    async with run_sitl(opts, scenario=scenario(start_yaw_deg=yaw, noise_m_s=0.02)) as sitl:
        async with connect(sitl.mavlink_url, ardupilot=flavour == "ardupilot") as c:
            await c.take_off()
            await c.start_offboard()
            t_start = sitl.t_s()
            await c.velocity_body(1.0)
            await asyncio.sleep(3.0)
            await c.velocity_body(0.0)
            await asyncio.sleep(1.0)  # settle (the residual drift after 1 s is ~2 cm)
            t_end = sitl.t_s()
            await c.offboard.stop()
            await c.wait_flight_mode(FlightMode.HOLD)  # MAVSDK 4.1 shows BRAKE as HOLD too
            await c.action.land()
            await c.wait_in_air(False)
            await c.action.disarm()  # PX4: before its auto-disarm; ArduCopter: already disarmed
            armed = sitl.autopilot.armed
        on_ground = sitl.autopilot.state.on_ground
        records = read_truth(sitl.truth_path)

    window = states_between(records, t_start - 0.05, t_end)
    assert {r["mode"] for r in window} == {"OFFBOARD" if flavour == "px4" else "GUIDED"}
    p0, p1 = np.array(window[0]["position_ned_m"]), np.array(window[-1]["position_ned_m"])
    heading = np.array([math.cos(math.radians(yaw)), math.sin(math.radians(yaw))])
    d = p1 - p0
    along = float(d[:2] @ heading)
    across = float(d[0] * heading[1] - d[1] * heading[0])
    assert along == pytest.approx(3.0, abs=0.3)
    assert abs(across) < 0.3 and abs(d[2]) < 0.3
    modes = [r["mode"] for r in events(records, "mode_change")]
    stop_mode = "HOLD" if flavour == "px4" else "BRAKE"
    assert modes[-2:] == [stop_mode, "LAND"]
    assert events(records, "touchdown") and on_ground and not armed


@pytest.mark.parametrize(("flavour", "timeout_s"), [("px4", 1.0), ("ardupilot", 3.0)])
async def test_setpoint_loss_failsafe_timing_from_truth(tmp_path, flavour, timeout_s):
    """Setpoints stop when the MAVSDK instance goes away (an app that died): PX4 fails safe after
    COM_OF_LOSS_T, ArduCopter's velocity target lapses after GUID_TIMEOUT (stays GUIDED)."""
    async with run_sitl(options(tmp_path, flavour), scenario=scenario()) as sitl:
        async with connect(sitl.mavlink_url, ardupilot=flavour == "ardupilot") as c:
            await c.take_off()
            await c.start_offboard()
            await c.velocity_body(1.0)
            await asyncio.sleep(1.0)
        # MAVSDK destroyed: no more setpoints. (ArduCopter then brakes over about 1.3 s, as the
        # real one: judge its speed after that.)
        await asyncio.sleep(timeout_s + (1.0 if flavour == "px4" else 1.8))
        records = read_truth(sitl.truth_path)
        mode_now = sitl.autopilot.mode.name
        speed_now = float(np.linalg.norm(sitl.autopilot.state.velocity_ned_m_s))

    (fs,) = events(records, "failsafe")
    last_setpoint = max(
        r["last_setpoint_t_s"] or 0.0
        for r in records
        if r["event"] == "state" and r["t_s"] <= fs["t_s"]
    )
    latency = fs["t_s"] - last_setpoint
    assert timeout_s <= latency <= timeout_s + 0.3, latency
    if flavour == "px4":
        # COM_OBL_RC_ACT 0 (Position) needs RC: without it PX4 returns (seen on PX4 SIH).
        assert fs["kind"] == "offboard_loss" and mode_now == "RTL"
    else:
        assert fs["kind"] == "guided_timeout" and mode_now == "GUIDED" and speed_now < 0.2


@pytest.mark.parametrize("flavour", FLAVOURS)
async def test_pilot_mode_switch_is_reported_through_the_heartbeat(tmp_path, flavour):
    async with run_sitl(options(tmp_path, flavour), scenario=scenario()) as sitl:
        async with connect(sitl.mavlink_url, ardupilot=flavour == "ardupilot") as c:
            await c.start_offboard()
            reader, writer = await asyncio.open_connection("127.0.0.1", sitl.control_port)
            writer.write(b'{"fault": "mode_switch"}\n')
            await writer.drain()
            ack = json.loads(await reader.readline())
            writer.close()
            await writer.wait_closed()
            assert ack["ok"] and ack["fault"] == "mode_switch"
            await c.wait_flight_mode(FlightMode.POSCTL if flavour == "px4" else FlightMode.HOLD)
        records = read_truth(sitl.truth_path)
    last = events(records, "mode_change")[-1]
    assert last["source"] == "pilot" and last["mode"] == (
        "POSCTL" if flavour == "px4" else "LOITER"
    )
    assert [f["kind"] for f in events(records, "fault_begin")] == ["mode_switch"]


@pytest.mark.parametrize(
    ("flavour", "floats", "ints"),
    [
        (
            "px4",
            {"COM_OF_LOSS_T": 1.0, "MIS_TAKEOFF_ALT": 2.5},
            {"COM_OBL_RC_ACT": 0, "COM_RC_OVERRIDE": 1},  # PX4's real defaults
        ),
        (
            "ardupilot",
            {"GUID_TIMEOUT": 3.0, "FENCE_RADIUS": 300.0},
            {"FENCE_ENABLE": 0, "BATT_FS_LOW_ACT": 0},  # ArduCopter's real defaults
        ),
    ],
)
async def test_failsafe_parameters_readable_and_settable_via_mavsdk(
    tmp_path, flavour, floats, ints
):
    async with run_sitl(options(tmp_path, flavour), scenario=scenario()) as sitl:
        async with connect(sitl.mavlink_url, ardupilot=flavour == "ardupilot") as c:
            for name, value in floats.items():
                assert await c.param.get_param_float(name) == pytest.approx(value)
            for name, value in ints.items():
                assert await c.param.get_param_int(name) == value
            name = next(iter(ints))
            await c.param.set_param_int(name, 4 if flavour == "px4" else 1)
            assert await c.param.get_param_int(name) == (4 if flavour == "px4" else 1)
            all_params = await c.param.get_all_params()
        assert sitl.autopilot.params.get_int(name) == (4 if flavour == "px4" else 1)
    names = {p.name for p in all_params.float_params} | {p.name for p in all_params.int_params}
    assert set(floats) | set(ints) <= names


async def test_mavsdk_telemetry_agrees_with_truth_frames_and_signs(tmp_path):
    """What MAVSDK reports (local NED, heading, lat/lon, altitude, velocity) matches the truth:
    no frame or sign convention differs between the vehicle and what it tells the client."""
    opts, sc = options(tmp_path, "px4"), scenario(start_yaw_deg=90.0)
    async with run_sitl(opts, scenario=sc) as sitl, connect(sitl.mavlink_url) as c:
        home = await anext(c.telemetry.subscribe_position())
        await c.take_off()
        await c.start_offboard()
        await c.velocity_body(1.5)  # facing east
        await asyncio.sleep(2.0)
        pv = await anext(c.telemetry.subscribe_position_velocity_ned())
        truth_p = sitl.autopilot.state.position_ned_m.copy()
        truth_v = sitl.autopilot.state.velocity_ned_m_s.copy()
        heading = await anext(c.telemetry.subscribe_heading())
        pos = await anext(c.telemetry.subscribe_position())
        vel = await anext(c.telemetry.subscribe_velocity_ned())
        euler = await anext(c.telemetry.subscribe_attitude_euler())
    p = pv.position
    assert [p.north_m, p.east_m, p.down_m] == pytest.approx(list(truth_p), abs=0.25)
    assert pv.velocity.east_m_s == pytest.approx(truth_v[1], abs=0.2) and truth_v[1] > 1.0
    assert vel.east_m_s == pytest.approx(1.5, abs=0.2) and abs(vel.north_m_s) < 0.2
    assert heading.heading_deg == pytest.approx(90.0, abs=2.0)
    assert euler.yaw_deg == pytest.approx(90.0, abs=2.0)
    assert pos.longitude_deg > home.longitude_deg  # moved east
    assert pos.latitude_deg == pytest.approx(home.latitude_deg, abs=2e-6)
    assert pos.relative_altitude_m == pytest.approx(-truth_p[2], abs=0.25)


@pytest.mark.parametrize("flavour", FLAVOURS)
async def test_mavsdk_hold_and_return_to_launch(tmp_path, flavour):
    """MAVSDK's action.hold() and action.return_to_launch() select the flavour's modes, and the
    vehicle does what they mean (stays put; climbs to the return altitude first)."""
    opts, ardupilot = options(tmp_path, flavour), flavour == "ardupilot"
    async with (
        run_sitl(opts, scenario=scenario()) as sitl,
        connect(sitl.mavlink_url, ardupilot=ardupilot) as c,
    ):
        await c.take_off()
        await c.start_offboard()
        await c.velocity_body(2.0)
        await asyncio.sleep(2.0)
        await c.action.hold()
        await c.wait_flight_mode(FlightMode.HOLD)
        await asyncio.sleep(1.0)  # braking
        held = sitl.autopilot.state.position_ned_m.copy()
        await asyncio.sleep(1.0)
        drift_m = float(np.linalg.norm(sitl.autopilot.state.position_ned_m - held))
        hold_mode = sitl.autopilot.mode.name
        away_m = float(np.linalg.norm(held[:2]))
        await c.action.return_to_launch()
        await c.wait_flight_mode(FlightMode.RETURN_TO_LAUNCH)
        await asyncio.sleep(1.5)
        rtl_mode = sitl.autopilot.mode.name
        climbed_m = float(held[2] - sitl.autopilot.state.position_ned_m[2])
    assert hold_mode == ("HOLD" if flavour == "px4" else "BRAKE")  # MAVSDK 4.1's choice
    assert away_m > 2.0 and drift_m < 0.1
    assert rtl_mode == "RTL" and climbed_m > 1.0  # RTL_RETURN_ALT 10 m / RTL_ALT 15 m first
