"""Test helpers: a tiny raw-MAVLink ground station, free ports, scenario variants."""

from __future__ import annotations

import asyncio
import math
import socket
import time
from pathlib import Path
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sitl.runner import SitlOptions
from sitl.scenario import Scenario, VehicleSpec, load_scenario

GCS_SYSTEM = 245
GCS_COMPONENT = 190


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def loopback_options(truth_path: Path, *, camera: bool = True, **kw: Any) -> SitlOptions:
    """Options with every port free (MAVLink) or chosen by the OS (0), never an instance's
    default ports, so tests run side by side; the camera on port 0 unless ``camera=False``."""
    ports = {"camera_port": 0} if camera else {}
    return SitlOptions(
        mavlink_port=free_udp_port(),
        bind_port=0,
        control_port=0,
        camera=camera,
        truth_path=truth_path,
        **ports,
        **kw,
    )


def options(tmp_path: Path, autopilot: str, **kw: Any) -> SitlOptions:
    """Options with every port free/explicit and no camera (vehicle-only tests)."""
    return loopback_options(
        tmp_path / f"truth-{autopilot}.jsonl",
        camera=False,
        autopilot=autopilot,  # type: ignore[arg-type]
        **kw,
    )


def scenario(start_yaw_deg: float = 0.0, noise_m_s: float = 0.0, **vehicle: Any) -> Scenario:
    """The default scenario with its vehicle start changed (no faults)."""
    base = load_scenario("sym2")
    spec = VehicleSpec(start_yaw_deg=start_yaw_deg, velocity_noise_m_s=noise_m_s, **vehicle)
    return base.model_copy(update={"vehicle": spec, "faults": ()})


class RawGcs(asyncio.DatagramProtocol):
    """A minimal MAVLink ground station on a UDP port: records what it receives, sends to the
    vehicle's address (learnt from the first datagram, as MAVSDK's udpin does)."""

    def __init__(self) -> None:
        self.mav = mavlink.MAVLink(None, srcSystem=GCS_SYSTEM, srcComponent=GCS_COMPONENT)
        self.received: list[tuple[float, Any]] = []
        self.peer: tuple[str, int] | None = None
        self.transport: asyncio.DatagramTransport | None = None
        self._new = asyncio.Event()

    @classmethod
    async def listen(cls, port: int) -> RawGcs:
        loop = asyncio.get_running_loop()
        _, proto = await loop.create_datagram_endpoint(cls, local_addr=("127.0.0.1", port))
        return proto

    def connection_made(self, transport: Any) -> None:
        self.transport = transport

    def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:
        self.peer = addr
        parser = mavlink.MAVLink(None)
        parser.robust_parsing = True
        for msg in parser.parse_buffer(data) or []:
            if msg.get_type() != "BAD_DATA":
                self.received.append((time.monotonic(), msg))
        self._new.set()

    def close(self) -> None:
        if self.transport is not None:
            self.transport.close()

    def send(self, msg: Any) -> None:
        assert self.transport is not None and self.peer is not None
        self.transport.sendto(msg.pack(self.mav), self.peer)

    def send_raw(self, data: bytes) -> None:
        assert self.transport is not None and self.peer is not None
        self.transport.sendto(data, self.peer)

    def of_type(self, msg_type: str, since: float = 0.0) -> list[Any]:
        return [m for t, m in self.received if t >= since and m.get_type() == msg_type]

    async def wait_for(
        self, msg_type: str, pred: Any = None, timeout_s: float = 5.0, since: float = 0.0
    ) -> Any:
        async with asyncio.timeout(timeout_s):
            while True:
                for t, m in self.received:
                    if t >= since and m.get_type() == msg_type and (pred is None or pred(m)):
                        return m
                self._new.clear()
                await self._new.wait()

    async def command(self, command: int, *params: float, timeout_s: float = 3.0) -> int:
        """Send a COMMAND_LONG and return the result of its COMMAND_ACK."""
        p = list(params) + [0.0] * (7 - len(params))
        since = time.monotonic()
        self.send(self.mav.command_long_encode(1, 1, command, 0, *p))
        ack = await self.wait_for("COMMAND_ACK", lambda m: m.command == command, timeout_s, since)
        return int(ack.result)

    async def connected(self, timeout_s: float = 5.0) -> None:
        await self.wait_for("HEARTBEAT", timeout_s=timeout_s)


async def take_off(gcs: RawGcs, flavour: str) -> None:
    """Arm and take off with plain commands (ArduPilot: GUIDED first, 2.5 m)."""
    ok = mavlink.MAV_RESULT_ACCEPTED
    if flavour == "ardupilot":
        assert await gcs.command(mavlink.MAV_CMD_DO_SET_MODE, 1, 4) == ok
    assert await gcs.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == ok
    p7 = 2.5 if flavour == "ardupilot" else math.nan
    assert await gcs.command(mavlink.MAV_CMD_NAV_TAKEOFF, *[math.nan] * 6, p7) == ok


async def stream_setpoints(gcs: RawGcs, forward_m_s: float, seconds: float) -> None:
    """Body-velocity setpoints (frame 8, mask 1479) at 20 Hz, as MAVSDK sends them."""
    for _ in range(int(seconds * 20)):
        gcs.send(
            gcs.mav.set_position_target_local_ned_encode(
                0, 1, 1, 8, 1479, 0, 0, 0, forward_m_s, 0, 0, 0, 0, 0, 0, 0
            )
        )
        await asyncio.sleep(0.05)
