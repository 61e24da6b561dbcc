"""The service's answer to a security event on the link, on fakes (fast; the real MAVSDK path is
test_spoofing_sitl.py): stop commanding, zero, hold an offboard vehicle, refuse start, show it."""

from __future__ import annotations

import asyncio
import time
from collections.abc import Callable
from typing import Any

import pytest

from companion.errors import SafetyError
from companion.loop import LoopMode
from companion.service import run_service
from companion.vehicle.base import FlightMode
from companion.vehicle.fake import FakeLink
from companion.vehicle.relay import RelayStatus, SecurityEvent
from tests.service.conftest import (
    FakeCamera,
    FakeController,
    FakeEvidence,
    ListRecorder,
    make_frame,
    service_config,
)


class GuardedLink(FakeLink):
    """A FakeLink behind a (fake) relay whose security events the test raises."""

    def __init__(self) -> None:
        super().__init__()
        self.events: list[SecurityEvent] = []

    def spoof(self) -> None:
        self.events.append(SecurityEvent(time.time(), "spoofed_autopilot", "127.0.0.1:4242",
                                         "claims system 1 (HEARTBEAT)"))

    def link_security(self) -> RelayStatus:
        return RelayStatus("udpin://127.0.0.1:14540", 40000, "127.0.0.1:14580", 1, False,
                           len(self.events), self.events[-1] if self.events else None, {})


async def _feed(link: FakeLink, camera: FakeCamera) -> None:
    seq = 0
    while True:
        seq += 1
        camera.push(make_frame(seq, time.time()))
        link.refresh()
        await asyncio.sleep(1 / 30)


async def _until(predicate: Callable[[], bool], timeout_s: float = 5.0) -> None:
    async with asyncio.timeout(timeout_s):
        while not predicate():
            await asyncio.sleep(0.01)


async def test_security_event_holds_and_refuses_start() -> None:
    link, camera, recorder = GuardedLink(), FakeCamera(), ListRecorder()
    feeding = asyncio.create_task(_feed(link, camera))
    try:
        async with run_service(service_config(), link=link, camera=camera,
                               evidence=FakeEvidence(), controller=FakeController(),
                               recorder=recorder) as svc:
            await svc.arm()
            await svc.takeoff(5.0)
            await _until(lambda: svc.loop.status.frame_seq is not None)  # type: ignore[union-attr]
            await svc.start()
            assert svc.status()["link_security"]["event"] is None
            link.spoof()
            await _until(lambda: link.telemetry().flight_mode is FlightMode.HOLD)
            assert svc.flight is not None and svc.flight.mode is LoopMode.IDLE
            assert link.setpoints[-1].command.is_zero()
            assert "hold" in link.calls
            status = svc.status()["link_security"]
            assert status["event"]["kind"] == "spoofed_autopilot"
            assert status["event"]["source"] == "127.0.0.1:4242"
            assert "security_event" in recorder.events()
            with pytest.raises(SafetyError, match="security event"):
                await svc.start()
            await svc.land()  # the operator still lands
            assert link.telemetry().flight_mode is FlightMode.LAND
    finally:
        feeding.cancel()


async def test_the_refusal_and_status_tell_the_operator_what_to_do() -> None:
    """An autopilot that restarted onto a new port (no signing): held as before, and the start
    refusal, ``status`` and the status table carry the relay's advice."""
    from companion.commands.service import status_table

    advice = "if it is your autopilot (it just rebooted): restart the service"
    link, camera = GuardedLink(), FakeCamera()
    feeding = asyncio.create_task(_feed(link, camera))
    try:
        async with run_service(service_config(), link=link, camera=camera,
                               evidence=FakeEvidence(), controller=FakeController(),
                               recorder=ListRecorder()) as svc:
            await svc.arm()
            await svc.takeoff(5.0)
            await _until(lambda: svc.loop.status.frame_seq is not None)  # type: ignore[union-attr]
            await svc.start()
            link.events.append(SecurityEvent(
                time.time(), "autopilot_new_source", "127.0.0.1:5151",
                "an autopilot HEARTBEAT for system 1 now comes from 127.0.0.1:5151", advice))
            await _until(lambda: link.telemetry().flight_mode is FlightMode.HOLD)
            event = svc.status()["link_security"]["event"]
            assert event["kind"] == "autopilot_new_source" and event["advice"] == advice
            with pytest.raises(SafetyError, match="now comes from 127.0.0.1:5151") as refused:
                await svc.start()
            assert advice in str(refused.value)
            rows = {row[0]: row[1] for row in _rows(status_table(svc.status()))}
            assert rows["what to do"] == advice
            await svc.land()
    finally:
        feeding.cancel()


def _rows(table: Any) -> list[tuple[str, str]]:
    columns = [list(c.cells) for c in table.columns]
    return [(str(k), str(v)) for k, v in zip(columns[0], columns[1], strict=True)]
