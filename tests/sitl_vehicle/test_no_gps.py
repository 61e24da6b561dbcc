"""The simulated autopilot without GPS (``AutopilotConfig.gps`` False, scenario ``nogps``): what
an indoor vehicle on vision / motion-capture position sends, driven in SITL time without sockets."""

from __future__ import annotations

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sitl.autopilot.ardupilot import ArduCopter
from sitl.autopilot.px4 import Px4
from sitl.autopilot.vehicle import AutopilotConfig, SimulatedAutopilot
from sitl.scenario import load_scenario

M = mavlink
GCS = mavlink.MAVLink(None, srcSystem=245, srcComponent=190)
GPS_ONLY = {"GPS_RAW_INT", "GLOBAL_POSITION_INT", "HOME_POSITION"}
STREAMED = (
    M.MAVLINK_MSG_ID_SYS_STATUS,
    M.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
    M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
    M.MAVLINK_MSG_ID_GPS_RAW_INT,
    M.MAVLINK_MSG_ID_HOME_POSITION,
    M.MAVLINK_MSG_ID_EKF_STATUS_REPORT,
)


def _vehicle(flavour: str, gps: bool) -> tuple[SimulatedAutopilot, list]:
    sent: list = []
    ap = SimulatedAutopilot(
        Px4() if flavour == "px4" else ArduCopter(),
        AutopilotConfig(gps=gps),
        np.random.default_rng(0),
        send=sent.append,
        events=lambda name, fields: None,
    )
    return ap, sent


def _rx(ap: SimulatedAutopilot, msg, t: float) -> None:
    (decoded,) = mavlink.MAVLink(None).parse_buffer(msg.pack(GCS))
    ap.handle(decoded, t)


def _fly_client(ap: SimulatedAutopilot, sent: list) -> list:
    """What a MAVSDK-like client receives in 3 s: it asks for every stream at 10 Hz (ArduPilot
    sends nothing unasked) and requests HOME_POSITION, as MAVSDK does every 2 s."""
    for msg_id in STREAMED:
        _rx(ap, GCS.command_long_encode(1, 1, M.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                        msg_id, 100_000, 0, 0, 0, 0, 0), 0.0)
    _rx(ap, GCS.command_long_encode(1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0,
                                    M.MAVLINK_MSG_ID_HOME_POSITION, 0, 0, 0, 0, 0, 0), 0.0)
    t = 0.0
    while t < 3.0:
        t = round(t + 0.01, 6)
        ap.advance(t)
    return list(sent)


@pytest.mark.parametrize("flavour", ["px4", "ardupilot"])
def test_without_gps_only_local_position_is_sent_and_sys_status_has_no_gps(flavour):
    ap, sent = _vehicle(flavour, gps=False)
    received = _fly_client(ap, sent)
    types = {m.get_type() for m in received}
    assert "LOCAL_POSITION_NED" in types and "SYS_STATUS" in types
    assert types & GPS_ONLY == set(), "a vehicle without GPS sent GPS-derived messages"
    status = [m for m in received if m.get_type() == "SYS_STATUS"][-1]
    gps, vision = M.MAV_SYS_STATUS_SENSOR_GPS, M.MAV_SYS_STATUS_SENSOR_VISION_POSITION
    assert status.onboard_control_sensors_present & gps == 0
    for bits in (status.onboard_control_sensors_present, status.onboard_control_sensors_health):
        assert bits & vision and bits & M.MAV_SYS_STATUS_PREARM_CHECK
    # ArduPilot's EKF: relative horizontal position only (MAVSDK judges ArduPilot's global
    # position from this report: with the absolute bits it said "global position OK")
    ekf = [m for m in received if m.get_type() == "EKF_STATUS_REPORT"][-1]
    assert ekf.flags & M.EKF_POS_HORIZ_REL and ekf.flags & M.EKF_PRED_POS_HORIZ_REL
    assert ekf.flags & (M.EKF_POS_HORIZ_ABS | M.EKF_PRED_POS_HORIZ_ABS) == 0
    # and it still arms (no GPS needed to arm on local position)
    sent.clear()
    _rx(ap, GCS.command_long_encode(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0),
        3.0)
    if flavour == "ardupilot":  # not armable in its initial mode: GUIDED first, as MAVSDK does
        sent.clear()
        _rx(ap, GCS.command_long_encode(1, 1, M.MAV_CMD_DO_SET_MODE, 0,
                                        M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 4, 0, 0, 0, 0, 0), 3.0)
        _rx(ap, GCS.command_long_encode(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0,
                                        1, 0, 0, 0, 0, 0, 0), 3.0)
    assert ap.armed


def test_with_gps_the_same_client_gets_the_gps_messages():
    """The check above is not vacuous: the default vehicle sends all three, with the GPS bit."""
    ap, sent = _vehicle("px4", gps=True)
    received = _fly_client(ap, sent)
    assert {m.get_type() for m in received} >= GPS_ONLY
    status = [m for m in received if m.get_type() == "SYS_STATUS"][-1]
    assert status.onboard_control_sensors_health & M.MAV_SYS_STATUS_SENSOR_GPS
    ekf = [m for m in received if m.get_type() == "EKF_STATUS_REPORT"][-1]
    assert ekf.flags & M.EKF_POS_HORIZ_ABS


def test_nogps_scenario_is_sym2_without_gps():
    nogps, sym2 = load_scenario("nogps"), load_scenario("sym2")
    assert nogps.vehicle.gps is False and sym2.vehicle.gps is True
    assert nogps.targets == sym2.targets
