"""A MAVLink watcher on the firmware's second link (PX4's GCS port, ArduCopter's ``--serial1``):
what the firmware itself says about its mode, arming and position, independent of the service.

It asks for LOCAL_POSITION_NED and ATTITUDE at 10 Hz, polls the HEARTBEAT every 0.1 s (PX4
keeps sending it at 1 Hz) and never sends a HEARTBEAT itself (it must not look like a ground
station).
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import time
from collections.abc import AsyncIterator, Callable
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.missions.firmware import FirmwareProcess

M = mavlink
LOOPBACK = "127.0.0.1"
RATES_HZ = {
    M.MAVLINK_MSG_ID_HEARTBEAT: 10.0,
    M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 10.0,
    M.MAVLINK_MSG_ID_ATTITUDE: 10.0,
}
PX4_OFFBOARD = 6 << 16
ARDUCOPTER_GUIDED = 4


class Watcher(asyncio.DatagramProtocol):
    def __init__(self, peer: tuple[str, int] | None) -> None:
        self.mav = M.MAVLink(None, srcSystem=251, srcComponent=M.MAV_COMP_ID_ONBOARD_COMPUTER)
        self.peer = peer
        self.target_system: int | None = None
        self.received: list[tuple[float, Any]] = []
        self.transport: asyncio.DatagramTransport | None = None
        self.changed = asyncio.Event()

    def connection_made(self, transport: Any) -> None:
        self.transport = transport

    def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:
        if self.peer is None:
            self.peer = addr
        parser = M.MAVLink(None)
        parser.robust_parsing = True
        now = time.monotonic()
        for msg in parser.parse_buffer(data) or []:
            if msg.get_type() == "BAD_DATA" or msg.get_srcComponent() != 1:
                continue
            if msg.get_type() == "HEARTBEAT" and self.target_system is None:
                self.target_system = msg.get_srcSystem()
            self.received.append((now, msg))
        self.changed.set()
        self.changed.clear()

    def send(self, msg: Any) -> None:
        if self.transport is not None and self.peer is not None:
            self.transport.sendto(msg.pack(self.mav), self.peer)

    def request_rates(self) -> None:
        target = self.target_system or 1
        for msg_id, hz in RATES_HZ.items():
            self.send(
                self.mav.command_long_encode(
                    target, 1, M.MAV_CMD_SET_MESSAGE_INTERVAL, 0, msg_id, 1e6 / hz, 0, 0, 0, 0, 0
                )
            )

    def latest(self, msg_type: str, since: float = 0.0) -> Any | None:
        for t, msg in reversed(self.received):
            if t < since:
                break
            if msg.get_type() == msg_type:
                return msg
        return None

    def of_type(self, msg_type: str, since: float = 0.0) -> list[tuple[float, Any]]:
        return [(t, m) for t, m in self.received if t >= since and m.get_type() == msg_type]

    async def wait_for(
        self, msg_type: str, predicate: Callable[[Any], bool], timeout_s: float, since: float = 0.0
    ) -> tuple[float, Any]:
        async with asyncio.timeout(timeout_s):
            while True:
                for t, msg in self.of_type(msg_type, since):
                    if predicate(msg):
                        return t, msg
                since = max(since, time.monotonic() - 0.001)
                await self.changed.wait()

    def in_offboard(self, msg: Any, kind: str) -> bool:
        if kind == "px4":
            return (msg.custom_mode & 0x00FF0000) == PX4_OFFBOARD
        return msg.custom_mode == ARDUCOPTER_GUIDED


def horizontal_speed_m_s(msg: Any) -> float:
    return math.hypot(float(msg.vx), float(msg.vy))


@contextlib.asynccontextmanager
async def watch(fw: FirmwareProcess) -> AsyncIterator[Watcher]:
    """Watch the firmware's second link for the duration of the block (10 Hz telemetry)."""
    assert fw.ports is not None
    loop = asyncio.get_running_loop()
    if fw.ports.second_mode == "listen":
        local, peer = (LOOPBACK, fw.ports.second_port), None
    else:
        local, peer = (LOOPBACK, 0), (LOOPBACK, fw.ports.second_port)
    transport, watcher = await loop.create_datagram_endpoint(
        lambda: Watcher(peer), local_addr=local
    )
    async def poll_heartbeat() -> None:
        # PX4 keeps its heartbeat at 1 Hz whatever SET_MESSAGE_INTERVAL says: ask for one every
        # 0.1 s (REQUEST_MESSAGE), so a mode change is seen within about 0.1 s.
        while True:
            watcher.send(
                watcher.mav.command_long_encode(
                    watcher.target_system or 1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0,
                    M.MAVLINK_MSG_ID_HEARTBEAT, 0, 0, 0, 0, 0, 0,
                )
            )
            await asyncio.sleep(0.1)

    poller = asyncio.create_task(poll_heartbeat())
    try:
        async with asyncio.timeout(15.0):
            while True:
                if watcher.peer is not None:
                    watcher.request_rates()
                await asyncio.sleep(0.5)
                now = time.monotonic()
                beats = watcher.of_type("HEARTBEAT", now - 1.0)
                if len(beats) >= 4 and watcher.of_type("LOCAL_POSITION_NED", now - 0.5):
                    break
        yield watcher
    finally:
        poller.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await poller
        transport.close()
