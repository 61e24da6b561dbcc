"""A stand-in for the service, to be killed with SIGKILL in flight: connects the product's
MAVSDK link, arms, takes off, starts offboard/guided and streams 1 m/s forward at 20 Hz until
killed. Prints "flying" once streaming in offboard. Usage: python -m tests.firmware.companion_child
URL"""

from __future__ import annotations

import asyncio
import sys

from companion.config import LinkConfig
from companion.types import VelocityCommand
from companion.vehicle.base import FlightMode
from companion.vehicle.mavsdk_link import MavsdkLink


async def main(url: str) -> None:
    link = MavsdkLink(LinkConfig(address=url, connect_timeout_s=30.0, arm_timeout_s=60.0,
                                 takeoff_timeout_s=60.0))
    await link.connect()
    await link.wait_healthy()
    await link.arm()
    await link.takeoff(5.0)
    for _ in range(30):
        await link.set_velocity_body(VelocityCommand.zero())
        await asyncio.sleep(0.05)
    await link.start_offboard()
    announced = False
    while True:
        await link.set_velocity_body(VelocityCommand(1.0, 0.0, 0.0, 0.0))
        if not announced and link.telemetry().flight_mode is FlightMode.OFFBOARD:
            print("flying", flush=True)
            announced = True
        await asyncio.sleep(0.05)


if __name__ == "__main__":
    asyncio.run(main(sys.argv[1]))
