"""A plain MAVSDK client for the end-to-end tests (NOT the product: only public MAVSDK calls)."""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import AsyncIterator

from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.offboard import OffboardAsync, VelocityBodyYawspeed
from mavsdk.asyncio.plugins.param import ParamAsync
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync
from mavsdk.plugins.telemetry import FlightMode


class Client:
    def __init__(self, system: object) -> None:
        self.system = system
        self.action = ActionAsync(system)
        self.offboard = OffboardAsync(system)
        self.telemetry = TelemetryAsync(system)
        self.param = ParamAsync(system)

    async def request_ardupilot_streams(self) -> None:
        """ArduPilot streams nothing until asked: ask as a ground station would."""
        t = self.telemetry
        for setter, rate in (
            (t.set_rate_position, 10.0),
            (t.set_rate_health, 2.0),
            (t.set_rate_attitude_euler, 10.0),
            (t.set_rate_battery, 1.0),
            (t.set_rate_landed_state, 2.0),
        ):
            await setter(rate)

    async def wait_healthy(self, timeout_s: float = 15.0) -> None:
        async with asyncio.timeout(timeout_s):
            async for ok in self.telemetry.subscribe_health_all_ok():
                if ok:
                    return

    async def wait_flight_mode(self, mode: FlightMode, timeout_s: float = 5.0) -> None:
        async with asyncio.timeout(timeout_s):
            async for fm in self.telemetry.subscribe_flight_mode():
                if fm == mode:
                    return

    async def wait_in_air(self, in_air: bool, timeout_s: float = 15.0) -> None:
        async with asyncio.timeout(timeout_s):
            async for flag in self.telemetry.subscribe_in_air():
                if flag == in_air:
                    return

    async def take_off(self) -> None:
        altitude_m = await self.action.get_takeoff_altitude()
        await self.action.arm()
        await self.action.takeoff()
        async with asyncio.timeout(15.0):
            async for pos in self.telemetry.subscribe_position():
                if pos.relative_altitude_m > altitude_m - 0.3:
                    return

    async def start_offboard(self) -> None:
        await self.offboard.set_velocity_body(VelocityBodyYawspeed(0.0, 0.0, 0.0, 0.0))
        await asyncio.sleep(0.3)  # pre-stream (MAVSDK re-sends every 50 ms)
        await self.offboard.start()
        await self.wait_flight_mode(FlightMode.OFFBOARD)

    async def velocity_body(self, forward_m_s: float, right_m_s: float = 0.0) -> None:
        await self.offboard.set_velocity_body(
            VelocityBodyYawspeed(forward_m_s, right_m_s, 0.0, 0.0)
        )


@contextlib.asynccontextmanager
async def connect(url: str, ardupilot: bool = False) -> AsyncIterator[Client]:
    config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(config) as mavsdk:
        await mavsdk.add_any_connection(url)
        system = await mavsdk.first_autopilot(timeout_s=10.0)
        assert system is not None, f"no autopilot on {url}"
        client = Client(system)
        if ardupilot:
            await client.request_ardupilot_streams()
        await client.wait_healthy()
        yield client
