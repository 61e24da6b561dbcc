"""MAVLink 2 signing against the real PX4 (``../shared/firmware/px4-sih``, PX4 main 962db50ce7).

This build signs and verifies once its working directory holds ``mavlink/mavlink-signing-key.bin``
(the 32-byte key, then the 64-bit timestamp) and ``MAV_SIGN_CFG`` is 1; it does not take
SETUP_SIGNING over UDP (see docs/threat-model.md), so the key is installed as that file. Then the
vehicle link (real MAVSDK behind the signing relay, on PX4's GCS port) flies it: connect, arm,
take off, OFFBOARD velocity, land; an unsigned and a wrongly keyed force-arm sent to its onboard
port are not executed.
"""

from __future__ import annotations

import asyncio
import math
import socket
import struct
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.config import parse_config
from companion.types import VelocityCommand
from companion.vehicle.base import FlightMode
from companion.vehicle.mavsdk_link import MavsdkLink
from companion.vehicle.signing import generate_key_file, load_key, mavlink_timestamp_now

from .firmware import free_px4_instance, require_px4, running_px4
from .test_signing_arducopter import FORCE_ARM, _mav, _stream, _wait_mode

pytestmark = [pytest.mark.firmware, pytest.mark.slow, pytest.mark.timeout(240)]


async def test_signed_link_flies_px4_and_unsigned_force_arm_is_ignored(tmp_path: Path) -> None:
    require_px4()
    key_file = tmp_path / "link.key"
    generate_key_file(key_file)
    key = load_key(key_file)
    instance = free_px4_instance()
    run_dir = tmp_path / "px4work" / "run"
    (run_dir / "mavlink").mkdir(parents=True, mode=0o700)
    (run_dir / "mavlink" / "mavlink-signing-key.bin").write_bytes(
        key + struct.pack("<Q", mavlink_timestamp_now())
    )
    with running_px4(tmp_path / "px4work", instance, {"PX4_PARAM_MAV_SIGN_CFG": "1"}):
        cfg = parse_config({"link": {
            "address": f"udpout://127.0.0.1:{18570 + instance}", "connect_timeout_s": 30.0,
            "health_timeout_s": 90.0, "arm_timeout_s": 60.0, "takeoff_timeout_s": 60.0,
            "signing": {"key_file": str(key_file)},
        }}).link
        link = MavsdkLink(cfg)
        attacker = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            await link.connect()
            await link.wait_healthy()
            # Unsigned and wrongly keyed force-arms into PX4's onboard port: not executed.
            for mav in (_mav(None), _mav(bytes(range(7, 39)))):
                arm = mav.command_long_encode(instance + 1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM,
                                              0, 1, FORCE_ARM, 0, 0, 0, 0, 0)
                attacker.sendto(arm.pack(mav), ("127.0.0.1", 14580 + instance))
            await asyncio.sleep(2.5)  # the armed flag shows within a second of an accepted arm
            assert not link.telemetry().armed

            await link.arm()
            await link.takeoff(4.0)
            assert link.telemetry().relative_altitude_m >= 3.6
            await _stream(link, VelocityCommand.zero(), 1.2)
            await link.start_offboard()
            assert await _wait_mode(link, FlightMode.OFFBOARD)
            before = link.telemetry()
            await _stream(link, VelocityCommand(1.5, 0.0, 0.0, 0.0), 2.0)
            after = link.telemetry()
            yaw = math.radians(before.yaw_deg)
            forward_m = (after.north_m - before.north_m) * math.cos(yaw) + (
                after.east_m - before.east_m
            ) * math.sin(yaw)
            assert forward_m > 1.0, (before, after)
            await link.land()
            assert await _wait_mode(link, FlightMode.LAND)

            security = link.link_security()
            assert security is not None and security.signing
            counters = security.counters
            assert counters.get("rejected_unsigned", 0) == 0, counters
            assert counters.get("rejected_bad_signature", 0) == 0, counters
            assert counters["to_mavsdk"] > 100 and counters["to_vehicle"] > 50
        finally:
            attacker.close()
            await link.close()
