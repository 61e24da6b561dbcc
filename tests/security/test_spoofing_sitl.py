"""Issue 13, item 1, as an attacker on the link: spoofed MAVLink from another UDP port, against
the whole service (real MAVSDK, real relay) flying the SITL vehicle (PX4 persona).

Before the relay, three spoofed HEARTBEATs claiming system 1 in POSCTL made the service declare a
pilot override; spoofed GLOBAL_POSITION_INT at altitude 0 reached the safety envelope; MAVSDK added
the spoofer as a peer and sent it setpoints and commands. Now all of that is dropped before MAVSDK,
the attempt is a security event in ``status``, and the vehicle is held.
"""

from __future__ import annotations

import asyncio
import socket
import time
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.config import parse_config
from companion.service import run_service
from tests.service.sitl_fixture import running_sitl

pytestmark = [pytest.mark.sitl, pytest.mark.timeout(180)]

PX4_POSCTL = 0x00030000  # main mode 3
ARMED_CUSTOM = mavlink.MAV_MODE_FLAG_SAFETY_ARMED | mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED


class Spoofer(asyncio.DatagramProtocol):
    """Sends as system 1, component 1 from its own UDP port; counts what comes back to it."""

    def __init__(self) -> None:
        self.mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
        self.received = 0
        self.transport: asyncio.DatagramTransport | None = None

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self.transport = transport  # type: ignore[assignment]

    def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:
        self.received += 1

    def send_lies(self, port: int) -> None:
        assert self.transport is not None
        hb = self.mav.heartbeat_encode(
            mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, ARMED_CUSTOM, PX4_POSCTL,
            mavlink.MAV_STATE_ACTIVE,
        )
        gpi = self.mav.global_position_int_encode(
            int(time.monotonic() * 1e3) % 2**32, 473977420, 85455940, 488000, 0, 0, 0, 0, 0)
        for msg in (hb, gpi):
            self.transport.sendto(msg.pack(self.mav), ("127.0.0.1", port))


async def test_spoofed_autopilot_is_dropped_reported_and_the_vehicle_held(tmp_path: Path) -> None:
    async with running_sitl(tmp_path, "px4", camera=True) as info:
        cfg = parse_config(
            {
                "link": {"address": info["mavlink_url"], "connect_timeout_s": 20.0,
                         "health_timeout_s": 90.0, "arm_timeout_s": 90.0},
                "camera": {"kind": "mjpeg", "url": info["camera_url"],
                           "width_px": 256, "height_px": 144},
                "recorder": {"enabled": False},
                "control_socket": {"enabled": False},
            },
            "<test>",
        )
        port = int(info["mavlink_url"].rsplit(":", 1)[1])
        loop = asyncio.get_running_loop()
        transport, spoofer = await loop.create_datagram_endpoint(
            Spoofer, local_addr=("127.0.0.1", 0), family=socket.AF_INET
        )
        try:
            async with run_service(cfg) as svc:
                await svc.arm()
                await svc.takeoff(5.0)
                await svc.start()
                await asyncio.sleep(1.0)
                assert svc.status()["link"]["flight_mode"] == "offboard"
                before = svc.status().get("link_security") or {}  # (absent before the relay)
                assert before.get("security_events", 0) == 0

                # Two seconds of lies at 20 Hz (the attack needed three heartbeats).
                altitudes, limits = [], set()
                for _ in range(40):
                    spoofer.send_lies(port)
                    for _ in range(10):  # a real GLOBAL_POSITION_INT follows within 50 ms
                        await asyncio.sleep(0.005)
                        status = svc.status()
                        altitudes.append(status["link"]["relative_altitude_m"])
                        limits.update(status["loop"]["limits"])

                events = [e.name for e in svc.loop.events]  # type: ignore[union-attr]
                assert "pilot_override" not in events, events
                # The spoofed altitude 0 never reached telemetry, so never the envelope.
                assert min(a for a in altitudes if a is not None) > 3.0, altitudes
                assert "altitude_floor" not in limits
                # MAVSDK never learnt about the spoofer: nothing was ever sent to it.
                assert spoofer.received == 0

                # A security event, shown in status; the service stopped commanding and held.
                status = svc.status()
                security = status["link_security"]
                assert security["security_events"] >= 3
                assert security["event"]["kind"] == "spoofed_autopilot"
                spoofer_port = transport.get_extra_info("sockname")[1]
                assert security["event"]["source"] == f"127.0.0.1:{spoofer_port}"
                assert security["locked_source"] != security["event"]["source"]
                assert "security_event" in events
                async with asyncio.timeout(10.0):
                    while svc.status()["link"]["flight_mode"] != "hold":
                        await asyncio.sleep(0.1)
                assert svc.status()["loop"]["mode"] == "idle"
                with pytest.raises(Exception, match="security event"):
                    await svc.start()
                await svc.land()
        finally:
            transport.close()
