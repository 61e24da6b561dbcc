"""The simulated autopilot's rules, driven in SITL time without sockets (fast, deterministic)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sitl.autopilot.ardupilot import ArduCopter
from sitl.autopilot.modes import px4_custom_mode
from sitl.autopilot.px4 import Px4
from sitl.autopilot.vehicle import AutopilotConfig, SimulatedAutopilot

M = mavlink
GCS = mavlink.MAVLink(None, srcSystem=245, srcComponent=190)


class Harness:
    def __init__(self, flavour: str) -> None:
        self.sent: list = []
        self.events: list[tuple[str, dict]] = []
        self.ap = SimulatedAutopilot(
            Px4() if flavour == "px4" else ArduCopter(),
            AutopilotConfig(start_yaw_deg=30.0),
            np.random.default_rng(0),
            send=self.sent.append,
            events=lambda name, fields: self.events.append((name, fields)),
        )
        self.t = 0.0

    def rx(self, msg) -> None:
        """Deliver a message as it would arrive off the wire (packed by a GCS, parsed back)."""
        parser = mavlink.MAVLink(None)
        (decoded,) = parser.parse_buffer(msg.pack(GCS))
        self.ap.handle(decoded, self.t)

    def run(self, seconds: float) -> None:
        end = self.t + seconds
        while self.t < end - 1e-9:
            self.t = round(self.t + 0.01, 6)
            self.ap.advance(self.t)

    def command(self, cmd: int, *p: float) -> int:
        self.sent.clear()
        params = list(p) + [0.0] * (7 - len(p))
        self.rx(GCS.command_long_encode(1, 1, cmd, 0, *params))
        acks = [m for m in self.sent if m.get_type() == "COMMAND_ACK"]
        assert len(acks) == 1 and acks[0].command == cmd
        assert (acks[0].target_system, acks[0].target_component) == (245, 190)
        return acks[0].result

    def velocity_body(
        self, fwd: float, right: float = 0.0, down: float = 0.0, yaw_rate: float = 0.0
    ):
        self.rx(
            GCS.set_position_target_local_ned_encode(
                0, 1, 1, 8, 1479, 0, 0, 0, fwd, right, down, 0, 0, 0, 0, yaw_rate
            )
        )

    def stream(self, seconds: float, fwd: float = 0.0) -> None:
        """Setpoints at 20 Hz (as MAVSDK does) for ``seconds``."""
        for _ in range(int(round(seconds * 20))):
            self.velocity_body(fwd)
            self.run(0.05)

    def events_of(self, name: str) -> list[dict]:
        return [f for n, f in self.events if n == name]

    def set_mode_px4(self, main: int, sub: int = 0) -> int:
        return self.command(M.MAV_CMD_DO_SET_MODE, 129, main, sub)

    def set_mode_ap(self, number: int) -> int:
        return self.command(M.MAV_CMD_DO_SET_MODE, 1, number)

    def fly_px4(self) -> None:
        assert self.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
        assert self.command(M.MAV_CMD_NAV_TAKEOFF, *[math.nan] * 7) == M.MAV_RESULT_ACCEPTED
        self.run(4.0)
        assert self.ap.mode.name == "HOLD" and self.ap.in_air

    def fly_ap(self) -> None:
        assert self.set_mode_ap(4) == M.MAV_RESULT_ACCEPTED
        assert self.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
        assert self.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 2.5) == M.MAV_RESULT_ACCEPTED
        self.run(4.0)
        assert self.ap.in_air and self.ap.state.position_ned_m[2] == pytest.approx(-2.5, abs=0.1)


def test_px4_heartbeat_carries_custom_mode_and_armed_bit():
    h = Harness("px4")
    h.run(1.1)
    hb = [m for m in h.sent if m.get_type() == "HEARTBEAT"][-1]
    assert hb.autopilot == M.MAV_AUTOPILOT_PX4 and hb.type == M.MAV_TYPE_QUADROTOR
    assert hb.custom_mode == 0x03040000 and hb.base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert not hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
    h.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    # As the real PX4: no extra heartbeat on arming; the next one (fixed 1 Hz) shows it.
    assert not [m for m in h.sent if m.get_type() == "HEARTBEAT"]
    h.run(1.0)
    hb = [m for m in h.sent if m.get_type() == "HEARTBEAT"][-1]
    assert hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED


def test_px4_offboard_denied_without_setpoint_stream_then_accepted():
    h = Harness("px4")
    assert h.set_mode_px4(6) == M.MAV_RESULT_DENIED
    h.stream(0.5)
    assert h.set_mode_px4(6) == M.MAV_RESULT_ACCEPTED
    assert h.ap.mode.custom_mode == px4_custom_mode(6)


def test_px4_stale_setpoints_deny_offboard():
    h = Harness("px4")
    h.stream(0.5)
    h.run(1.5)  # older than COM_OF_LOSS_T
    assert h.set_mode_px4(6) == M.MAV_RESULT_DENIED


# 0 (Position) needs RC: without it PX4 falls back to Return (seen on PX4 SIH).
@pytest.mark.parametrize(("action", "mode"), [(0, "RTL"), (4, "LAND"), (5, "HOLD"), (3, "RTL")])
def test_px4_offboard_loss_after_com_of_loss_t(action, mode):
    h = Harness("px4")
    h.ap.params.set("COM_OBL_RC_ACT", action)
    h.fly_px4()
    h.stream(0.5)
    assert h.set_mode_px4(6) == M.MAV_RESULT_ACCEPTED
    h.stream(1.0, fwd=1.0)
    last = h.ap.last_setpoint_t_s
    h.run(2.0)
    (fs,) = h.events_of("failsafe")
    assert fs["kind"] == "offboard_loss" and fs["action"] == mode and h.ap.mode.name == mode
    assert 1.0 < fs["t_s"] - last <= 1.0 + 0.011  # COM_OF_LOSS_T plus at most one step


def test_px4_offboard_loss_timeout_follows_parameter():
    h = Harness("px4")
    h.ap.params.set("COM_OF_LOSS_T", 0.5)
    h.fly_px4()
    h.stream(0.5)
    h.set_mode_px4(6)
    last = h.ap.last_setpoint_t_s
    h.run(1.0)
    (fs,) = h.events_of("failsafe")
    assert 0.5 < fs["t_s"] - last <= 0.511


def test_px4_body_velocity_is_yaw_rotated():
    h = Harness("px4")  # start yaw 30 deg
    h.fly_px4()
    h.stream(0.5)
    h.set_mode_px4(6)
    p0 = h.ap.state.position_ned_m.copy()
    h.stream(3.0, fwd=1.0)
    h.stream(2.0, fwd=0.0)
    d = h.ap.state.position_ned_m - p0
    heading = np.array([math.cos(math.radians(30)), math.sin(math.radians(30))])
    assert float(d[:2] @ heading) == pytest.approx(3.0, abs=0.05)
    assert abs(float(d[0] * heading[1] - d[1] * heading[0])) < 0.02
    assert abs(d[2]) < 0.05


def test_ardupilot_guided_velocity_lapses_after_guid_timeout_and_stays_guided():
    h = Harness("ardupilot")
    h.fly_ap()
    h.stream(2.0, fwd=1.0)
    last = h.ap.last_setpoint_t_s
    h.run(4.0)
    (fs,) = h.events_of("failsafe")
    assert fs["kind"] == "guided_timeout" and fs["action"] == "stop_and_hold"
    assert 3.0 < fs["t_s"] - last <= 3.011
    assert h.ap.mode.name == "GUIDED"
    h.run(2.0)
    assert np.linalg.norm(h.ap.state.velocity_ned_m_s) < 0.05  # stopped and holding
    p = h.ap.state.position_ned_m.copy()
    h.run(2.0)
    assert np.linalg.norm(h.ap.state.position_ned_m - p) < 0.02  # holding, not drifting
    h.stream(2.0, fwd=1.0)  # fresh targets: GUIDED flies them again
    assert np.linalg.norm(h.ap.state.velocity_ned_m_s[:2]) == pytest.approx(1.0, abs=0.05)
    h.run(4.0)
    assert len(h.events_of("failsafe")) == 2  # and lapses again


def test_ardupilot_velocity_keeps_flying_until_guid_timeout():
    h = Harness("ardupilot")
    h.fly_ap()
    h.stream(1.0, fwd=1.0)
    h.run(2.5)  # less than GUID_TIMEOUT: still moving
    assert np.linalg.norm(h.ap.state.velocity_ned_m_s[:2]) == pytest.approx(1.0, abs=0.05)


def test_ardupilot_refuses_arming_in_land_and_brake():
    h = Harness("ardupilot")
    assert h.set_mode_ap(9) == M.MAV_RESULT_ACCEPTED
    assert h.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_FAILED
    assert h.set_mode_ap(17) == M.MAV_RESULT_ACCEPTED
    assert h.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_FAILED
    assert h.set_mode_ap(4) == M.MAV_RESULT_ACCEPTED
    assert h.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED


def test_ardupilot_takeoff_needs_guided_and_arming():
    h = Harness("ardupilot")
    assert h.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 2.5) == M.MAV_RESULT_DENIED
    h.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)  # STABILIZE
    assert h.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 2.5) == M.MAV_RESULT_FAILED


def test_ardupilot_ignores_setpoints_outside_guided():
    h = Harness("ardupilot")
    h.stream(0.5, fwd=1.0)
    assert h.ap.setpoint_count == 0


def test_ardupilot_streams_nothing_but_heartbeat_until_asked():
    h = Harness("ardupilot")
    h.run(3.0)
    assert {m.get_type() for m in h.sent} == {"HEARTBEAT"}
    h.rx(GCS.request_data_stream_encode(1, 1, M.MAV_DATA_STREAM_ALL, 4, 1))
    h.sent.clear()
    h.run(1.0)
    kinds = {m.get_type() for m in h.sent}
    assert {"SYS_STATUS", "GLOBAL_POSITION_INT", "ATTITUDE", "EXTENDED_SYS_STATE"} <= kinds
    assert h.ap.params.get("MAV1_POSITION") == 4


def test_set_message_interval_controls_a_stream():
    h = Harness("px4")
    assert h.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ATTITUDE, 200_000) == 0
    h.sent.clear()
    h.run(2.0)
    n = len([m for m in h.sent if m.get_type() == "ATTITUDE"])
    assert 9 <= n <= 11
    assert h.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ATTITUDE, -1) == 0
    h.sent.clear()
    h.run(1.0)
    assert not [m for m in h.sent if m.get_type() == "ATTITUDE"]
    assert h.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, 9999, 1000) == M.MAV_RESULT_UNSUPPORTED


def test_request_message_home_and_version():
    h = Harness("ardupilot")
    assert h.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_HOME_POSITION) == 0
    assert [m for m in h.sent if m.get_type() == "HOME_POSITION"]
    assert h.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION) == 0
    (v,) = [m for m in h.sent if m.get_type() == "AUTOPILOT_VERSION"]
    assert v.capabilities & M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
    assert h.command(M.MAV_CMD_REQUEST_MESSAGE, 12345) == M.MAV_RESULT_UNSUPPORTED


def test_unknown_and_malformed_commands_are_nacked():
    h = Harness("px4")
    assert h.command(31337) == M.MAV_RESULT_UNSUPPORTED
    assert h.command(M.MAV_CMD_DO_SET_MODE, math.nan, math.nan, math.nan) == M.MAV_RESULT_DENIED
    assert h.command(M.MAV_CMD_DO_SET_MODE, 1, 99, 0) == M.MAV_RESULT_DENIED
    assert h.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 7) == M.MAV_RESULT_DENIED
    assert h.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, math.inf, 1) == M.MAV_RESULT_DENIED
    assert not h.ap.armed


def test_disarm_in_air_denied_unless_forced():
    h = Harness("px4")
    h.fly_px4()
    assert h.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0) == M.MAV_RESULT_DENIED
    assert h.ap.armed
    assert h.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 21196) == M.MAV_RESULT_ACCEPTED
    assert not h.ap.armed
    h.run(3.0)
    assert not h.ap.in_air  # motors off: it fell


def test_disarm_on_the_ground_with_unset_params_as_mavsdk_sends_them():
    h = Harness("px4")
    assert h.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1, math.nan) == M.MAV_RESULT_ACCEPTED
    assert h.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0, *[math.nan] * 6) == M.MAV_RESULT_ACCEPTED
    assert not h.ap.armed


def test_px4_lands_and_disarms_after_com_disarm_land():
    h = Harness("px4")
    h.fly_px4()
    assert h.command(M.MAV_CMD_NAV_LAND) == M.MAV_RESULT_ACCEPTED
    h.run(6.0)
    assert not h.ap.in_air
    (d,) = h.events_of("disarmed")
    (touch,) = h.events_of("touchdown")
    assert d["reason"] == "landed" and d["t_s"] - touch["t_s"] == pytest.approx(2.0, abs=0.02)


def test_auto_disarm_when_not_taking_off():
    h = Harness("px4")
    h.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    h.run(10.5)
    assert not h.ap.armed and h.events_of("disarmed")[0]["reason"] == "no takeoff"


def test_param_protocol_px4_bytewise_ints():
    h = Harness("px4")
    h.sent.clear()
    h.rx(GCS.param_request_list_encode(1, 1))
    values = [m for m in h.sent if m.get_type() == "PARAM_VALUE"]
    assert len(values) == len(h.ap.params) and {v.param_count for v in values} == {len(h.ap.params)}
    by_name = {v.param_id: v for v in values}
    assert by_name["COM_OF_LOSS_T"].param_value == pytest.approx(1.0)
    obl = by_name["COM_OBL_RC_ACT"]
    assert obl.param_type == M.MAV_PARAM_TYPE_INT32
    h.sent.clear()
    from sitl.autopilot.params import bytewise_int_to_float

    h.rx(GCS.param_set_encode(1, 1, b"COM_OBL_RC_ACT", bytewise_int_to_float(4, 6), 6))
    assert h.ap.params.get_int("COM_OBL_RC_ACT") == 4
    (echo,) = [m for m in h.sent if m.get_type() == "PARAM_VALUE"]
    assert echo.param_value == pytest.approx(bytewise_int_to_float(4, 6))


def test_param_protocol_ardupilot_cast_and_bad_values():
    h = Harness("ardupilot")
    h.sent.clear()
    h.rx(GCS.param_request_read_encode(1, 1, b"GUID_TIMEOUT", -1))
    (v,) = [m for m in h.sent if m.get_type() == "PARAM_VALUE"]
    assert v.param_id == "GUID_TIMEOUT" and v.param_value == pytest.approx(3.0)
    h.rx(GCS.param_set_encode(1, 1, b"FENCE_ENABLE", 1.0, M.MAV_PARAM_TYPE_INT8))
    assert h.ap.params.get_int("FENCE_ENABLE") == 1
    h.rx(GCS.param_set_encode(1, 1, b"FENCE_ENABLE", 1000.0, M.MAV_PARAM_TYPE_INT8))
    assert h.ap.params.get_int("FENCE_ENABLE") == 1  # out of range: refused, old value echoed
    h.sent.clear()
    h.rx(GCS.param_request_read_encode(1, 1, b"NO_SUCH_PARAM", -1))
    h.rx(GCS.param_set_encode(1, 1, b"NO_SUCH_PARAM", 1.0, 9))
    assert not [m for m in h.sent if m.get_type() == "PARAM_VALUE"]


def test_fence_breach_triggers_rtl():
    h = Harness("ardupilot")
    h.ap.params.set("FENCE_ENABLE", 1)
    h.ap.params.set("FENCE_RADIUS", 3.0)
    h.fly_ap()
    h.stream(5.0, fwd=1.0)
    (fs,) = h.events_of("failsafe")
    assert fs["kind"] == "fence" and h.ap.mode.name == "RTL"


def test_rtl_returns_home_and_lands():
    h = Harness("px4")
    h.ap.params.set("RTL_RETURN_ALT", 10.0)  # a short climb (PX4's default is 30 m)
    h.fly_px4()
    h.stream(0.5)
    h.set_mode_px4(6)
    h.stream(4.0, fwd=2.0)
    assert np.linalg.norm(h.ap.state.position_ned_m[:2]) > 5
    assert h.command(M.MAV_CMD_NAV_RETURN_TO_LAUNCH) == M.MAV_RESULT_ACCEPTED
    h.run(40.0)
    assert not h.ap.in_air and np.linalg.norm(h.ap.state.position_ned_m[:2]) < 0.5


@pytest.mark.parametrize(("flavour", "expected"), [("px4", "RTL"), ("ardupilot", "LAND")])
def test_low_battery_triggers_the_flavours_action(flavour, expected):
    h = Harness(flavour)
    h.fly_px4() if flavour == "px4" else h.fly_ap()
    h.ap.drain_battery_to(0.06)
    h.run(0.1)
    (fs,) = h.events_of("failsafe")
    assert fs["kind"] == "battery" and h.ap.mode.name == expected


def test_pilot_switch_changes_mode_with_source_pilot():
    h = Harness("ardupilot")
    h.fly_ap()
    h.ap.pilot_switch()
    assert h.ap.mode.name == "LOITER"
    assert h.events_of("mode_change")[-1]["source"] == "pilot"
    with pytest.raises(ValueError, match="allowed"):
        h.ap.pilot_switch("NOPE")


def test_setpoint_frames_and_bad_setpoints():
    h = Harness("px4")
    h.fly_px4()
    h.stream(0.5)
    h.set_mode_px4(6)
    p = h.ap.state.position_ned_m.copy()
    # frame 1 LOCAL_NED velocity (north) with yaw ignored, yaw rate 0
    for _ in range(40):
        h.rx(
            GCS.set_position_target_local_ned_encode(
                0, 1, 1, 1, 0b110111000111, 0, 0, 0, 1.0, 0, 0, 0, 0, 0, 0, 0
            )
        )
        h.run(0.05)
    h.stream(1.5)
    d = h.ap.state.position_ned_m - p
    assert d[0] == pytest.approx(2.0, abs=0.1) and abs(d[1]) < 0.05
    n = h.ap.setpoint_count
    h.rx(
        GCS.set_position_target_local_ned_encode(0, 1, 1, 99, 1479, 0, 0, 0, 1, 0, 0, 0, 0, 0, 0, 0)
    )
    h.rx(
        GCS.set_position_target_local_ned_encode(
            0, 1, 1, 8, 1479, 0, 0, 0, math.nan, 0, 0, 0, 0, 0, 0, 0
        )
    )
    h.rx(
        GCS.set_position_target_local_ned_encode(0, 1, 1, 8, 0xFFF, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0)
    )
    assert h.ap.setpoint_count == n and len(h.events_of("setpoint_rejected")) == 3
    # position target, frame 9 (BODY_OFFSET_NED): 2 m forward at yaw 30 deg
    p = h.ap.state.position_ned_m.copy()
    for _ in range(100):
        h.rx(
            GCS.set_position_target_local_ned_encode(
                0, 1, 1, 9, 0b110111111000, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0
            )
        )
        h.run(0.05)
    assert np.linalg.norm(h.ap.state.position_ned_m - p) < 0.05  # zero offset each time = hold


def test_messages_for_other_systems_are_ignored():
    h = Harness("px4")
    h.sent.clear()
    h.rx(GCS.command_long_encode(42, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0))
    assert not h.sent and not h.ap.armed


def test_arming_delay_refuses_arming_while_prearm_reads_healthy():
    h = Harness("ardupilot")
    h.ap.config = AutopilotConfig(arming_delay_s=2.0)
    h.rx(GCS.request_data_stream_encode(1, 1, M.MAV_DATA_STREAM_EXTENDED_STATUS, 2, 1))
    h.run(1.0)
    status = [m for m in h.sent if m.get_type() == "SYS_STATUS"][-1]
    assert status.onboard_control_sensors_health & M.MAV_SYS_STATUS_PREARM_CHECK
    assert h.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_FAILED
    h.run(1.1)
    assert h.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED


@pytest.mark.parametrize(
    ("flavour", "param"), [("px4", "COM_DISARM_PRFLT"), ("ardupilot", "DISARM_DELAY")]
)
def test_auto_disarm_can_be_disabled(flavour, param):
    h = Harness(flavour)
    h.ap.params.set(param, 0)
    if flavour == "ardupilot":
        h.set_mode_ap(4)
    h.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    h.run(12.0)
    assert h.ap.armed


def _per_second(sent: list, seconds: float) -> dict[str, float]:
    counts: dict[str, int] = {}
    for m in sent:
        counts[m.get_type()] = counts.get(m.get_type(), 0) + 1
    return {k: n / seconds for k, n in counts.items()}


# PX4's telemetry as documented in docs/sitl.md (Hz); realistic for a PX4 UDP link.
PX4_RATES_HZ = {
    "HEARTBEAT": 1.0,
    "ATTITUDE": 20.0,
    "ATTITUDE_QUATERNION": 10.0,
    "LOCAL_POSITION_NED": 10.0,
    "GLOBAL_POSITION_INT": 10.0,
    "VFR_HUD": 4.0,
    "SYS_STATUS": 1.0,
    "EXTENDED_SYS_STATE": 1.0,
    "BATTERY_STATUS": 1.0,
    "GPS_RAW_INT": 1.0,
    "HOME_POSITION": 0.5,
}


def test_px4_streams_every_telemetry_message_at_its_rate_unasked():
    h = Harness("px4")
    h.run(1.0)
    h.sent.clear()
    h.run(10.0)
    rates = _per_second(h.sent, 10.0)
    assert set(rates) == set(PX4_RATES_HZ)  # nothing else unasked (no STATUSTEXT while idle)
    for name, hz in PX4_RATES_HZ.items():
        assert rates[name] == pytest.approx(hz, rel=0.12, abs=0.1), name
    hb = [m for m in h.sent if m.get_type() == "HEARTBEAT"][-1]
    assert hb.system_status == M.MAV_STATE_STANDBY
    h.sent.clear()
    h.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    # The real PX4 reports arming through its events protocol, no STATUSTEXT.
    assert [m.text for m in h.sent if m.get_type() == "STATUSTEXT"] == []


def test_ardupilot_streams_each_group_at_the_requested_rate():
    h = Harness("ardupilot")
    h.rx(GCS.request_data_stream_encode(1, 1, M.MAV_DATA_STREAM_ALL, 4, 1))
    h.rx(GCS.param_set_encode(1, 1, b"MAV1_POSITION", 10.0, M.MAV_PARAM_TYPE_INT16))
    h.run(1.0)
    h.sent.clear()
    h.run(10.0)
    rates = _per_second(h.sent, 10.0)
    expected = {
        "HEARTBEAT": 1.0,
        "GLOBAL_POSITION_INT": 10.0,
        "LOCAL_POSITION_NED": 10.0,
        **dict.fromkeys(
            [
                "SYS_STATUS",
                "GPS_RAW_INT",
                "ATTITUDE",
                "VFR_HUD",
                "BATTERY_STATUS",
                "EXTENDED_SYS_STATE",
                "EKF_STATUS_REPORT",
                "SYSTEM_TIME",
            ],
            4.0,
        ),
    }
    assert set(rates) == set(expected)
    for name, hz in expected.items():
        assert rates[name] == pytest.approx(hz, rel=0.12), name
    h.rx(GCS.request_data_stream_encode(1, 1, M.MAV_DATA_STREAM_ALL, 0, 0))  # stop them all
    h.run(0.5)
    h.sent.clear()
    h.run(3.0)
    assert {m.get_type() for m in h.sent} == {"HEARTBEAT"}


# custom_mode values on the wire, written out (not computed with the code under test).
PX4_WIRE_MODES = [
    ("MANUAL", 1, 0, 0x00010000),
    ("ALTCTL", 2, 0, 0x00020000),
    ("POSCTL", 3, 0, 0x00030000),
    ("STABILIZED", 7, 0, 0x00070000),
    ("OFFBOARD", 6, 0, 0x00060000),
    ("HOLD", 4, 3, 0x03040000),
    ("RTL", 4, 5, 0x05040000),
    ("LAND", 4, 6, 0x06040000),
    ("TAKEOFF", 4, 2, 0x02040000),
]
ARDUCOPTER_WIRE_MODES = [
    ("ALT_HOLD", 2),
    ("GUIDED", 4),
    ("LOITER", 5),
    ("RTL", 6),
    ("LAND", 9),
    ("POSHOLD", 16),
    ("BRAKE", 17),
    ("STABILIZE", 0),
]


def _last_heartbeat(h: Harness):
    return [m for m in h.sent if m.get_type() == "HEARTBEAT"][-1]


def test_px4_modes_by_main_and_sub_mode_on_the_wire():
    h = Harness("px4")
    assert _last_heartbeat_after(h, 1.1).custom_mode == 0x03040000  # boots in HOLD
    h.fly_px4()
    for name, main, sub, wire in PX4_WIRE_MODES:
        if name == "OFFBOARD":
            h.stream(0.3)
        assert h.set_mode_px4(main, sub) == M.MAV_RESULT_ACCEPTED, name
        # The next fixed-rate (1 Hz) heartbeat shows it (OFFBOARD: with the stream going on).
        if name == "OFFBOARD":
            h.sent.clear()
            h.stream(1.0)
            hb = _last_heartbeat(h)
        else:
            hb = _last_heartbeat_after(h, 1.0)
        assert (hb.custom_mode, h.ap.mode.name) == (wire, name)
        assert hb.autopilot == M.MAV_AUTOPILOT_PX4
        assert hb.base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED


def test_arducopter_mode_numbers_on_the_wire():
    h = Harness("ardupilot")
    hb = _last_heartbeat_after(h, 1.1)
    assert (hb.custom_mode, hb.autopilot) == (0, M.MAV_AUTOPILOT_ARDUPILOTMEGA)  # STABILIZE
    h.fly_ap()
    for name, number in ARDUCOPTER_WIRE_MODES:
        assert h.set_mode_ap(number) == M.MAV_RESULT_ACCEPTED, name
        hb = _last_heartbeat_after(h, 1.0)
        assert (hb.custom_mode, h.ap.mode.name) == (number, name)
    assert h.set_mode_ap(3) == M.MAV_RESULT_DENIED  # AUTO: not simulated, refused


def _last_heartbeat_after(h: Harness, seconds: float):
    h.run(seconds)
    return _last_heartbeat(h)


def _flown_path(seed: int, wind_ned_m_s=(0.0, 0.0, 0.0), noise_m_s: float = 0.0) -> np.ndarray:
    """PX4: take off, hover in OFFBOARD at zero body velocity for 3 s; positions at 10 Hz."""
    h = Harness("px4")
    h.ap = SimulatedAutopilot(
        Px4(),
        AutopilotConfig(wind_ned_m_s=wind_ned_m_s, velocity_noise_m_s=noise_m_s),
        np.random.default_rng(seed),
        send=h.sent.append,
        events=lambda name, fields: h.events.append((name, fields)),
    )
    h.fly_px4()
    h.stream(0.5)
    assert h.set_mode_px4(6) == M.MAV_RESULT_ACCEPTED
    path = []
    for _ in range(30):
        h.stream(0.1)
        path.append(h.ap.state.position_ned_m.copy())
    return np.array(path)


def test_vehicle_noise_is_deterministic_from_the_seed_and_wind_pushes_it():
    calm = _flown_path(0)
    assert np.ptp(calm, axis=0).max() < 0.01  # no noise, no wind: it sits still
    a, b, c = (_flown_path(s, noise_m_s=0.3) for s in (7, 7, 8))
    np.testing.assert_array_equal(a, b)
    assert np.abs(a - c).max() > 0.05 and np.abs(a - calm).max() > 0.05
    windy = _flown_path(0, wind_ned_m_s=(0.0, 5.0, 0.0))
    drift_m_s = (windy[-1] - windy[9]) / 2.0  # over the last 2 s
    assert drift_m_s[1] == pytest.approx(0.5, abs=0.02)  # 10 % of the wind leaks through
    assert abs(drift_m_s[0]) < 0.01 and abs(drift_m_s[2]) < 0.01


def test_ardupilot_request_data_stream_with_hostile_values_is_handled_not_raised():
    h = Harness("ardupilot")
    h.rx(GCS.request_data_stream_encode(1, 1, M.MAV_DATA_STREAM_POSITION, 4, 2))  # not 0/1
    assert h.ap.params.get("MAV1_POSITION") == 0  # ignored, as ArduPilot does
    h.rx(GCS.request_data_stream_encode(1, 1, M.MAV_DATA_STREAM_ALL, 65535, 1))
    assert h.ap.params.get("MAV1_POSITION") == 100  # clamped to the fastest stream rate
    h.run(1.0)
    h.sent.clear()
    h.run(1.0)
    rates = _per_second(h.sent, 1.0)
    assert rates["GLOBAL_POSITION_INT"] == pytest.approx(100, abs=2)


def test_setpoint_frames_decode_offsets_and_body_rotation():
    from sitl.autopilot.setpoints import decode_local_ned

    here, yaw = np.array([5.0, -2.0, -3.0]), 90.0  # facing east
    pos_only, vel_only = 0b110111111000, 0b110111000111

    def decode(frame, mask, xyz=(0, 0, 0), vxyz=(0, 0, 0)):
        return decode_local_ned(frame, mask, xyz, vxyz, 0.0, 0.0, here, yaw, 1.0)

    np.testing.assert_allclose(decode(1, pos_only, (2, 1, -4)).position_ned_m, [2, 1, -4])
    np.testing.assert_allclose(decode(7, pos_only, (2, 1, 0)).position_ned_m, [7, -1, -3])
    np.testing.assert_allclose(decode(9, pos_only, (2, 1, 0)).position_ned_m, [4, 0, -3])
    np.testing.assert_allclose(decode(8, pos_only, (2, 0, 0)).position_ned_m, [5, 0, -3])
    np.testing.assert_allclose(decode(1, vel_only, vxyz=(1, 0, 0)).velocity_ned_m_s, [1, 0, 0])
    np.testing.assert_allclose(decode(7, vel_only, vxyz=(1, 0, 0)).velocity_ned_m_s, [1, 0, 0])
    np.testing.assert_allclose(
        decode(8, vel_only, vxyz=(1, 0.5, 0.2)).velocity_ned_m_s, [-0.5, 1, 0.2], atol=1e-12
    )
    both = decode(1, 0b110111000000, (2, 1, -4), (9, 9, 9))  # position wins
    assert both.velocity_ned_m_s is None and both.position_ned_m is not None
