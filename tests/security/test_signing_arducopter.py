"""MAVLink 2 signing against the real ArduCopter (``../shared/firmware/arducopter``).

``companion signing provision`` puts our key on a freshly wiped ArduCopter over its SERIAL1 link;
then the vehicle link (real MAVSDK behind the signing relay) arms, takes off, flies an offboard
(GUIDED) velocity and lands, every message in both directions signed and verified. Meanwhile a
sender on another of its links (SERIAL2) is ignored unless it signs with the key: an unsigned or
wrongly keyed force-arm is not executed and not even answered, a correctly signed request is.
(SERIAL0 is ArduPilot's USB port, which always accepts unsigned messages: we leave it unused.)
"""

from __future__ import annotations

import asyncio
import math
import socket
import time
from pathlib import Path
from typing import Any

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.commands.signing import provision
from companion.config import parse_config
from companion.types import VelocityCommand
from companion.vehicle.base import FlightMode
from companion.vehicle.mavsdk_link import MavsdkLink
from companion.vehicle.signing import (
    TimestampStore,
    generate_key_file,
    load_key,
    mavlink_timestamp_now,
)

from .firmware import free_udp_port, require_arducopter, running_arducopter

pytestmark = [pytest.mark.firmware, pytest.mark.slow, pytest.mark.timeout(300)]

FORCE_ARM = 21196


class Sender:
    """A third party on ArduCopter's SERIAL2: listens on its port, answers where it speaks from."""

    def __init__(self, port: int) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", port))
        self.sock.setblocking(False)
        self.peer: tuple[str, int] | None = None
        self.parser = mavlink.MAVLink(None)
        self.parser.robust_parsing = True

    def drain(self) -> list[Any]:
        out: list[Any] = []
        while True:
            try:
                data, addr = self.sock.recvfrom(65535)
            except BlockingIOError:
                return out
            self.peer = addr
            out += [m for m in self.parser.parse_buffer(data) or [] if m.get_type() != "BAD_DATA"]

    async def wait_peer(self, timeout_s: float = 30.0) -> None:
        async with asyncio.timeout(timeout_s):
            while self.peer is None:
                self.drain()
                await asyncio.sleep(0.1)

    async def ask(self, mav: mavlink.MAVLink, command: int, *params: float) -> list[Any]:
        """Send COMMAND_LONG as ``mav`` (signing or not); the replies seen within 2 s."""
        assert self.peer is not None
        p = list(params) + [0.0] * (7 - len(params))
        self.drain()
        self.sock.sendto(mav.command_long_encode(1, 1, command, 0, *p).pack(mav), self.peer)
        await asyncio.sleep(2.0)
        return self.drain()


def _mav(key: bytes | None) -> mavlink.MAVLink:
    mav = mavlink.MAVLink(None, srcSystem=200, srcComponent=190)
    if key is not None:
        mav.signing.secret_key = key
        mav.signing.link_id = 7
        mav.signing.timestamp = mavlink_timestamp_now()
        mav.signing.sign_outgoing = True
    return mav


def _acks(msgs: list[Any], command: int) -> list[Any]:
    return [m for m in msgs if m.get_type() == "COMMAND_ACK" and m.command == command]


async def _stream(link: MavsdkLink, command: VelocityCommand, seconds: float) -> None:
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        await link.set_velocity_body(command)
        await asyncio.sleep(0.05)


async def _wait_mode(link: MavsdkLink, mode: FlightMode, timeout_s: float = 10.0) -> bool:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if link.telemetry().flight_mode is mode:
            return True
        await asyncio.sleep(0.1)
    return False


async def test_signed_link_flies_arducopter_and_unsigned_senders_are_ignored(
    tmp_path: Path,
) -> None:
    require_arducopter()
    key_file = tmp_path / "link.key"
    generate_key_file(key_file)
    key = load_key(key_file)
    link_port, usb_port, other_port = free_udp_port(), free_udp_port(), free_udp_port()
    usb = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    usb.bind(("127.0.0.1", usb_port))  # SERIAL0 goes here and is never read
    sender = Sender(other_port)
    serials = {0: usb_port, 1: link_port, 2: other_port}
    address = f"udpin://127.0.0.1:{link_port}"
    try:
        with running_arducopter(tmp_path / "ardu", serials):
            stamps = TimestampStore(Path(f"{key_file}.timestamp"))
            seen = await asyncio.to_thread(provision, address, key, stamps.next(), timeout_s=60.0)
            assert seen == {"system_id": 1, "autopilot": mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
                            "signed": True}
            del stamps

            await sender.wait_peer()
            # Unsigned and wrongly keyed force-arms: ignored (no answer, still disarmed).
            for mav in (_mav(None), _mav(bytes(range(7, 39)))):
                replies = await sender.ask(mav, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1, FORCE_ARM)
                assert _acks(replies, mavlink.MAV_CMD_COMPONENT_ARM_DISARM) == []
                beats = [m for m in replies if m.get_type() == "HEARTBEAT"
                         and m.get_srcSystem() == 1]
                assert beats and all(not m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
                                     for m in beats)
            # The same channel answers a request signed with the key (the check is not vacuous).
            replies = await sender.ask(_mav(key), mavlink.MAV_CMD_REQUEST_MESSAGE,
                                       mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
            assert _acks(replies, mavlink.MAV_CMD_REQUEST_MESSAGE), replies

            cfg = parse_config({"link": {
                "address": address, "connect_timeout_s": 30.0, "health_timeout_s": 120.0,
                "arm_timeout_s": 120.0, "takeoff_timeout_s": 60.0,
                "signing": {"key_file": str(key_file)},
            }}).link
            link = MavsdkLink(cfg)
            try:
                await link.connect()
                await link.wait_healthy()
                await link.arm()
                await link.takeoff(4.0)
                assert link.telemetry().relative_altitude_m >= 3.6
                await _stream(link, VelocityCommand.zero(), 1.2)
                await link.start_offboard()
                assert await _wait_mode(link, FlightMode.OFFBOARD)
                before = link.telemetry()
                await _stream(link, VelocityCommand(1.5, 0.0, 0.0, 0.0), 3.0)
                after = link.telemetry()
                yaw = math.radians(before.yaw_deg)
                forward_m = (after.north_m - before.north_m) * math.cos(yaw) + (
                    after.east_m - before.east_m
                ) * math.sin(yaw)
                assert forward_m > 1.5, (before, after)
                await link.land()
                assert await _wait_mode(link, FlightMode.LAND)

                security = link.link_security()
                assert security is not None and security.signing
                counters = security.counters
                # Everything MAVSDK heard was signed by the autopilot and verified.
                assert counters.get("rejected_unsigned", 0) == 0, counters
                assert counters.get("rejected_bad_signature", 0) == 0, counters
                assert counters["to_mavsdk"] > 100 and counters["to_vehicle"] > 100
            finally:
                await link.close()
        # The timestamp outlives the run, ahead of everything sent.
        stamp = await asyncio.to_thread(Path(f"{key_file}.timestamp").read_text)
        assert int(stamp) > mavlink_timestamp_now()
    finally:
        usb.close()
        sender.sock.close()
