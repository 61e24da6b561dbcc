"""The personas behave as the real firmware does (../shared/firmware, its README, and what we saw
flying PX4 SIH and ArduCopter SITL): each test here pins one difference the old persona had.

Driven in SITL time without sockets (the autopilot unit harness), except the system id, which is
checked on the wire.
"""

from __future__ import annotations

import asyncio
import math
import socket

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sitl.runner import run_sitl
from tests.sitl_vehicle.helpers import loopback_options
from tests.sitl_vehicle.test_autopilot_unit import Harness

M = mavlink


def _heartbeats(h: Harness) -> list:
    return [m for m in h.sent if m.get_type() == "HEARTBEAT"]


def _texts(h: Harness) -> list[str]:
    return [m.text for m in h.sent if m.get_type() == "STATUSTEXT"]


@pytest.mark.parametrize("flavour", ["px4", "ardupilot"])
def test_heartbeat_at_a_fixed_rate_with_no_extra_one_on_arming_or_mode_changes(flavour):
    h = Harness(flavour)
    h.run(0.5)
    h.sent.clear()
    if flavour == "ardupilot":
        h.set_mode_ap(4)
    h.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert _heartbeats(h) == []  # the armed flag waits for the next one
    beats = 0
    for _ in range(10):
        h.run(0.45)
        beats += len(_heartbeats(h))
        h.command(M.MAV_CMD_DO_SET_MODE, *((129, 4, 3) if flavour == "px4" else (1, 5)))
        beats += len(_heartbeats(h))
        h.run(0.45)
        beats += len(_heartbeats(h))
        h.command(M.MAV_CMD_DO_SET_MODE, *((129, 3, 0) if flavour == "px4" else (1, 4)))
        beats += len(_heartbeats(h))
    # 9 s of 1 Hz heartbeats, whatever happened meanwhile (the old persona: one per change).
    assert beats == 9


def test_px4_base_mode_and_system_status_as_px4_sih():
    h = Harness("px4")
    h.run(1.05)
    hb = _heartbeats(h)[-1]
    assert (hb.base_mode, hb.system_status) == (29, M.MAV_STATE_STANDBY)  # HOLD, disarmed
    h.fly_px4()
    h.sent.clear()
    h.run(1.0)
    hb = _heartbeats(h)[-1]
    assert (hb.base_mode, hb.system_status) == (29 | 128, M.MAV_STATE_ACTIVE)
    h.stream(0.5)
    h.set_mode_px4(6)
    h.sent.clear()
    h.stream(1.0)
    assert _heartbeats(h)[-1].base_mode == 17 | 128  # OFFBOARD: custom + stabilize
    h.sent.clear()
    h.run(2.5)  # offboard loss: RTL, a failsafe
    hb = _heartbeats(h)[-1]
    assert hb.system_status == M.MAV_STATE_CRITICAL and h.ap.mode.name == "RTL"


def test_arducopter_base_mode_and_system_status_as_the_real_sitl():
    h = Harness("ardupilot")
    h.set_mode_ap(4)
    h.run(1.05)
    hb = _heartbeats(h)[-1]
    assert (hb.base_mode, hb.system_status) == (89, M.MAV_STATE_STANDBY)  # GUIDED, disarmed
    h.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    h.sent.clear()
    h.run(1.0)
    hb = _heartbeats(h)[-1]
    assert (hb.base_mode, hb.system_status) == (217, M.MAV_STATE_STANDBY)  # armed, on the ground
    h.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 2.5)
    h.sent.clear()
    h.run(2.0)
    assert _heartbeats(h)[-1].system_status == M.MAV_STATE_ACTIVE


@pytest.mark.parametrize(
    ("action", "mode", "armed"),
    [(0, "RTL", True), (1, "RTL", True), (2, "RTL", True), (5, "HOLD", True),
     (6, None, False), (7, None, False)],
)
def test_px4_offboard_loss_actions_as_px4_maps_them_without_rc(action, mode, armed):
    h = Harness("px4")
    h.ap.params.set("COM_OBL_RC_ACT", action)
    h.fly_px4()
    h.stream(0.5)
    h.set_mode_px4(6)
    h.stream(0.5, fwd=1.0)
    h.run(1.5)
    (fs,) = h.events_of("failsafe")
    assert h.ap.armed is armed
    if mode is not None:
        assert fs["action"] == mode and h.ap.mode.name == mode
    else:  # 6 Terminate, 7 Disarm: the motors stop and it falls
        assert fs["action"] == {6: "TERMINATE", 7: "DISARM"}[action]
        h.run(3.0)
        assert not h.ap.in_air


def test_px4_rtl_climbs_to_rtl_return_alt_30_m():
    h = Harness("px4")
    assert h.ap.params.get("RTL_RETURN_ALT") == 30.0
    h.fly_px4()
    h.stream(0.5)
    h.set_mode_px4(6)
    h.stream(3.0, fwd=2.0)
    assert h.command(M.MAV_CMD_NAV_RETURN_TO_LAUNCH) == M.MAV_RESULT_ACCEPTED
    top_m = 0.0
    for _ in range(25):
        h.run(1.0)
        top_m = max(top_m, -float(h.ap.state.position_ned_m[2]))
    assert top_m == pytest.approx(30.0, abs=0.6)  # the old persona: 10 m


def test_px4_after_a_landing_flown_from_offboard_it_sits_disarmed_in_offboard():
    h = Harness("px4")
    h.fly_px4()
    h.stream(0.5)
    h.set_mode_px4(6)
    h.stream(0.5)
    assert h.command(M.MAV_CMD_NAV_LAND) == M.MAV_RESULT_ACCEPTED
    h.run(8.0)
    assert not h.ap.armed and h.ap.mode.name == "OFFBOARD"
    h.sent.clear()
    h.run(1.05)
    hb = _heartbeats(h)[-1]
    assert (hb.base_mode, hb.custom_mode) == (17, 0x00060000)  # as seen on PX4 SIH
    sys_status = [m for m in h.sent if m.get_type() == "SYS_STATUS"][-1]
    assert not sys_status.onboard_control_sensors_health & M.MAV_SYS_STATUS_PREARM_CHECK
    assert h.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_DENIED
    # Out of OFFBOARD (Hold), it arms again.
    assert h.set_mode_px4(4, 3) == M.MAV_RESULT_ACCEPTED
    assert h.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED


def test_px4_after_a_landing_from_hold_it_is_in_hold():
    h = Harness("px4")
    h.fly_px4()
    assert h.command(M.MAV_CMD_NAV_LAND) == M.MAV_RESULT_ACCEPTED
    h.run(8.0)
    assert not h.ap.armed and h.ap.mode.name == "HOLD"


def test_arducopter_stays_in_land_and_refuses_arming_there_in_its_own_words():
    h = Harness("ardupilot")
    h.fly_ap()
    assert h.set_mode_ap(9) == M.MAV_RESULT_ACCEPTED
    h.run(8.0)
    assert not h.ap.armed and h.ap.mode.name == "LAND"
    assert h.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_FAILED
    assert "Arm: LAND mode not armable" in _texts(h)
    assert h.set_mode_ap(17) == M.MAV_RESULT_ACCEPTED  # BRAKE: what MAVSDK's arm() selects
    assert h.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_FAILED
    assert "Arm: BRAKE mode not armable" in _texts(h)


def test_arducopter_status_texts_on_arming_and_disarming():
    h = Harness("ardupilot")
    h.set_mode_ap(4)
    h.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert _texts(h) == ["Arming motors"]
    h.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0)
    assert _texts(h) == ["Disarming motors"]
    h.set_mode_ap(5)
    assert _texts(h) == []  # a commanded mode change is not announced


def test_real_defaults_and_types():
    px4 = Harness("px4").ap.params
    assert px4.get("RTL_RETURN_ALT") == 30.0
    assert px4.get("COM_RC_OVERRIDE") == 1
    assert px4.get("MAV_SYS_ID") == 1
    ap = Harness("ardupilot").ap.params
    assert ap.get("BATT_FS_LOW_ACT") == 0
    assert ap.get("FENCE_TYPE") == 7
    assert ap.get("FS_GCS_ENABLE") == 0
    assert ap.get("MAV_SYSID") == 1 and "SYSID_THISMAV" not in ap
    assert ap.spec(ap.index_of("RTL_ALT")).param_type == M.MAV_PARAM_TYPE_INT32
    assert ap.set("RTL_ALT", 60000) == 60000  # INT16 would refuse it


def test_arducopter_brakes_over_about_1_3_s_after_guid_timeout():
    h = Harness("ardupilot")
    h.fly_ap()
    for _ in range(40):  # 2 s at 20 Hz, 1 m/s forward (yaw 30 deg)
        h.velocity_body(1.0)
        h.run(0.05)
    h.run(3.0)  # GUID_TIMEOUT: the last velocity is kept
    (fs,) = h.events_of("failsafe")
    assert fs["kind"] == "guided_timeout"
    speeds = []
    start = h.ap.state.position_ned_m.copy()
    for _ in range(20):
        h.run(0.1)
        speeds.append(float(np.hypot(*h.ap.state.velocity_ned_m_s[:2])))
    travelled = float(np.hypot(*(h.ap.state.position_ned_m - start)[:2]))
    assert speeds[3] > 0.5  # still moving 0.4 s into the braking (the old persona: stopped)
    assert speeds[14] < 0.15  # about stopped 1.3-1.5 s after the timeout
    assert 0.6 < travelled < 1.0  # (the old persona: < 0.4 m)
    assert h.ap.mode.name == "GUIDED"


@pytest.mark.parametrize("flavour", ["px4", "ardupilot"])
def test_home_resets_where_it_arms(flavour):
    h = Harness(flavour)
    h.fly_px4() if flavour == "px4" else h.fly_ap()
    h.stream(0.5)
    h.set_mode_px4(6) if flavour == "px4" else None
    h.stream(3.0, fwd=2.0)
    h.command(M.MAV_CMD_NAV_LAND)
    h.run(10.0)
    assert not h.ap.armed and not h.ap.in_air
    landed = h.ap.state.position_ned_m.copy()
    assert np.hypot(*landed[:2]) > 3.0
    if flavour == "px4":
        h.set_mode_px4(4, 3)
    else:
        h.set_mode_ap(4)
    assert h.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
    assert np.allclose(h.ap.home_ned_m, landed)
    h.rx(mavlink.MAVLink(None).command_long_encode(1, 1, 512, 0, 242, 0, 0, 0, 0, 0, 0))
    (home,) = [m for m in h.sent if m.get_type() == "HOME_POSITION"][-1:]
    assert math.hypot(home.x - landed[0], home.y - landed[1]) < 0.01


async def test_px4_system_id_is_instance_plus_one(tmp_path):
    opts = loopback_options(tmp_path / "truth.jsonl", camera=False, instance=5)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as rx:
        rx.bind(("127.0.0.1", opts.mavlink_port))
        rx.setblocking(False)
        async with run_sitl(opts) as sitl:
            assert sitl.autopilot.params.get("MAV_SYS_ID") == 6
            loop = asyncio.get_running_loop()
            parser = mavlink.MAVLink(None)
            async with asyncio.timeout(5.0):
                while True:
                    data = await loop.sock_recv(rx, 4096)
                    msgs = parser.parse_buffer(data) or []
                    beats = [m for m in msgs if m.get_type() == "HEARTBEAT"]
                    if beats:
                        break
    assert beats[0].get_srcSystem() == 6
