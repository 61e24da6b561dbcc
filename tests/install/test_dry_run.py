"""Dry run (``link.dry_run`` / ``companion run --dry-run``): setpoints computed, logged and
recorded; nothing that commands the vehicle ever sent; the pilot still wins; status says so."""

from __future__ import annotations

import asyncio
import time
from collections.abc import Callable
from pathlib import Path

import pytest

from companion.loop import LoopMode
from companion.service import run_service
from companion.vehicle import open_link
from companion.vehicle.base import FlightMode
from companion.vehicle.dryrun import DryRunLink
from companion.vehicle.fake import FakeLink
from tests.service.conftest import (
    FakeCamera,
    FakeController,
    FakeEvidence,
    ListRecorder,
    make_frame,
    service_config,
)

COMMANDS = {"arm", "takeoff", "start_offboard", "hold", "land", "return_to_launch"}


async def wait_until(predicate: Callable[[], bool], timeout_s: float = 5.0) -> None:
    async with asyncio.timeout(timeout_s):
        while not predicate():
            await asyncio.sleep(0.01)


def test_open_link_wraps_only_when_configured() -> None:
    assert not isinstance(open_link(service_config().link), DryRunLink)
    link = open_link(service_config(link={"dry_run": True}).link)
    assert isinstance(link, DryRunLink) and link.dry_run


async def test_dry_run_flies_the_service_without_commanding_the_vehicle() -> None:
    fake = FakeLink()
    link = DryRunLink(fake)
    camera = FakeCamera()
    recorder = ListRecorder()

    async def feed() -> None:
        seq = 0
        while True:
            seq += 1
            camera.push(make_frame(seq, time.time()))
            fake.refresh()
            await asyncio.sleep(1 / 30)

    feeding = asyncio.create_task(feed())
    try:
        async with run_service(
            service_config(), link=link, camera=camera, evidence=FakeEvidence(),
            controller=FakeController(), recorder=recorder,
        ) as svc:  # fmt: skip
            assert svc.status()["dry_run"] is True
            await svc.arm()
            await svc.takeoff(5.0)
            await wait_until(lambda: svc.loop is not None and svc.loop.status.frame_seq is not None)
            await svc.start()
            assert svc.loop is not None
            await wait_until(lambda: link.setpoints_withheld > 40)
            status = svc.status()
            assert (
                status["loop"]["mode"] == "active" and status["link"]["flight_mode"] == "offboard"
            )
            assert status["link"]["armed"] and status["link"]["relative_altitude_m"] == 5.0
            assert link.last_setpoint is not None and link.last_setpoint.forward_m_s > 0.0
            # Computed and recorded (the flight log shows what would have been commanded) ...
            assert any(ch == "/control/step" for ch, _, _ in recorder.messages)
            # ... but the vehicle got none of it.
            assert not COMMANDS & set(fake.calls) and fake.setpoints == []
            assert not fake.telemetry().armed and fake.telemetry().flight_mode is not (
                FlightMode.OFFBOARD
            )

            # The pilot still wins: a real mode change ends the virtual offboard.
            fake.pilot_sets_mode(FlightMode.POSCTL)
            await wait_until(lambda: svc.flight is not None and svc.flight.mode is LoopMode.IDLE)
            assert svc.status()["loop"]["guard"] == "overridden"
            await svc.land()
        assert not COMMANDS & set(fake.calls) and fake.setpoints == []
        assert link.withheld[:3] == ["arm", "takeoff to 5 m", "offboard start"]
        assert "land" in link.withheld
    finally:
        feeding.cancel()
        with pytest.raises(asyncio.CancelledError):
            await feeding


@pytest.mark.sitl
@pytest.mark.timeout(180)
async def test_dry_run_against_the_sitl_never_arms_it(tmp_path: Path) -> None:
    """Real MAVSDK, real SITL vehicle: arm, takeoff and start succeed for the service, the
    vehicle's own ground truth shows it never armed and never entered offboard."""
    from companion.config import parse_config
    from companion.missions.sitl_process import SitlProcess, SitlRequest
    from companion.missions.truth import read_truth

    truth = tmp_path / "truth.jsonl"
    async with SitlProcess(SitlRequest(truth_path=truth)) as sitl:
        ready = sitl.ready
        cfg = parse_config(
            {
                "link": {"address": ready.mavlink_url, "dry_run": True,
                         "connect_timeout_s": 20.0, "health_timeout_s": 90.0},
                "camera": {"kind": "mjpeg", "url": ready.camera_url,
                           "width_px": 256, "height_px": 144},
                "recorder": {"directory": str(tmp_path / "logs")},
                "control_socket": {"enabled": False},
            },
            "<test>",
        )  # fmt: skip
        async with run_service(cfg) as svc:
            await svc.arm()
            await svc.takeoff(5.0)
            await svc.start()
            await asyncio.sleep(2.5)
            status = svc.status()
            assert status["dry_run"] is True and status["loop"]["mode"] == "active"
            assert status["loop"]["frame_age_s"] < cfg.freshness.deadline_s
            link = svc._link
            assert isinstance(link, DryRunLink) and link.setpoints_withheld > 30
            vehicle = await sitl.status()
            assert vehicle["armed"] is False and vehicle["mode"] != "OFFBOARD", vehicle
    records = read_truth(truth)
    states = [r for r in records if r["event"] == "state"]
    assert states and not [r for r in records if r["event"] == "armed"]
    for r in states:  # the vehicle's own view, every 0.1 s: never armed, no setpoint received
        assert (r["armed"], r["in_air"], r["setpoint_count"]) == (False, False, 0), r
        assert r["mode"] != "OFFBOARD", r
