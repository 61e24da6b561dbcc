"""The firmware launcher's and the follow world's pure parts, and the link's wire helpers: no
firmware needed (these run everywhere)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from companion.missions.firmware import (
    _patch_px4_mavlink_rc,
    check_firmware,
    resolve_firmware_option,
)
from companion.types import VelocityCommand
from companion.vehicle.base import Autopilot, FlightMode
from companion.vehicle.mavlink_wire import (
    TargetMode,
    ack_result,
    mode_before_arming,
    set_mode_params,
    velocity_body_setpoint,
)
from sitl.external import mode_name, parse_follow

STOCK_RC = """#!/bin/sh
udp_offboard_port_local=$((14580+px4_instance))
udp_offboard_port_remote=$((14540+px4_instance))
[ "$px4_instance" -gt 9 ] && udp_offboard_port_remote=14549 # shared
udp_gcs_port_local=$((18570+px4_instance))
mavlink start -x -u $udp_gcs_port_local -r 4000000 -f
mavlink stream -r 50 -s ATTITUDE -u $udp_gcs_port_local
mavlink start -x -u $udp_offboard_port_local -r 4000000 -f -m onboard -o $udp_offboard_port_remote
"""


def test_px4_mavlink_rc_gets_our_ports_and_a_fixed_gcs_peer():
    ports = {"udp_offboard_port_local": 40001, "udp_offboard_port_remote": 40002,
             "udp_gcs_port_local": 40003, "udp_gcs_port_remote": 40004}
    out = _patch_px4_mavlink_rc(STOCK_RC, ports)
    assert "udp_offboard_port_remote=40002" in out and "14549" not in out
    assert "mavlink start -x -u $udp_gcs_port_local -r 4000000 -f -o 40004" in out
    assert "mavlink stream -r 50 -s ATTITUDE -u $udp_gcs_port_local\n" in out  # untouched


def test_firmware_locations_are_checked_with_what_is_missing(tmp_path: Path):
    assert "bin/px4 is not an executable" in str(check_firmware("px4", tmp_path))
    assert "arducopter is not an executable" in str(check_firmware("ardupilot", tmp_path))
    with pytest.raises(ValueError, match="needs --autopilot px4 or --autopilot ardupilot"):
        resolve_firmware_option(None, str(tmp_path))
    with pytest.raises(ValueError, match="not an executable"):
        resolve_firmware_option("px4", str(tmp_path))
    binary = tmp_path / "arducopter" / "arducopter"
    binary.parent.mkdir()
    binary.write_text("#!/bin/sh\n")
    binary.chmod(0o755)
    # the collection folder (../shared/firmware) works as well as the firmware's own folder
    assert resolve_firmware_option("ardupilot", str(tmp_path)) == binary.parent.resolve()


def test_follow_spec_and_mode_names():
    assert parse_follow("listen:14551") == ("listen", 14551)
    with pytest.raises(ValueError, match="expected listen:PORT"):
        parse_follow("14551")
    assert mode_name("px4", 0x00060000) == "OFFBOARD"
    assert mode_name("px4", 0x05040000) == "RTL"
    assert mode_name("ardupilot", 4) == "GUIDED" and mode_name("ardupilot", 99) == "MODE_99"


def test_modes_selected_before_arming():
    assert mode_before_arming(Autopilot.PX4, FlightMode.OFFBOARD) is TargetMode.HOLD
    assert mode_before_arming(Autopilot.PX4, FlightMode.LAND) is TargetMode.HOLD
    assert mode_before_arming(Autopilot.PX4, FlightMode.HOLD) is None
    for mode in (FlightMode.LAND, FlightMode.HOLD, FlightMode.STABILIZED):  # HOLD: BRAKE too
        assert mode_before_arming(Autopilot.ARDUPILOT, mode) is TargetMode.OFFBOARD
    assert mode_before_arming(Autopilot.ARDUPILOT, FlightMode.OFFBOARD) is None
    assert set_mode_params(Autopilot.ARDUPILOT, TargetMode.OFFBOARD, False) == (1.0, 4.0, 0.0)
    assert set_mode_params(Autopilot.PX4, TargetMode.HOLD, True) == (129.0, 4.0, 3.0)


def test_setpoint_and_ack_encoding():
    fields = json.loads(velocity_body_setpoint(6, VelocityCommand(1.0, -0.5, 0.2, 90.0)))
    frame = (fields["target_system"], fields["coordinate_frame"], fields["type_mask"])
    assert frame == (6, 8, 1479)
    assert (fields["vx"], fields["vy"], fields["vz"]) == (1.0, -0.5, 0.2)
    assert fields["yaw_rate"] == pytest.approx(1.5707963)
    with pytest.raises(ValueError, match="finite"):
        velocity_body_setpoint(1, VelocityCommand(float("nan"), 0.0, 0.0, 0.0))
    assert ack_result('{"command": 400, "result": 0}') == "SUCCESS"
    assert ack_result('{"command": 400, "result": 4}') == "FAILED"
    assert ack_result("") == "NO_ACK"


class _Stop(Exception):
    pass


@pytest.mark.parametrize(("autopilot", "extra"), [
    ("ardupilot", ("--arming-delay", "5")),
    ("px4", ()),
])
async def test_persona_missions_exercise_the_arducopter_arming_delay(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path, autopilot: str, extra: tuple[str, ...]
) -> None:
    """The real ArduCopter arms only ~41 s after boot: its persona refuses arming for 5 s in
    every mission, so the service's arm retries are flown each time."""
    from companion.missions import mission

    requests = []

    class FakeSitl:
        def __init__(self, request: object, ports: object, **kw: object) -> None:
            requests.append(request)

        async def start(self) -> None:
            raise _Stop

        async def close(self) -> None:
            pass

        def kill_now(self) -> None:
            pass

    monkeypatch.setattr(mission, "SitlProcess", FakeSitl)
    with pytest.raises(_Stop):
        async with mission.Flight(mission.MissionSpec(autopilot=autopilot, out_dir=tmp_path)):
            pass
    assert requests[0].extra_args == extra
