"""The whole service (real camera stream, HSV evidence, neural controller, recorder, MAVSDK)
against the SITL vehicle: fly, then the pilot takes over and the service stays out."""

from __future__ import annotations

import asyncio
import math
from pathlib import Path

import pytest

from companion.config import parse_config
from companion.service import run_service

from .sitl_fixture import running_sitl, sitl_control

pytestmark = [pytest.mark.sitl, pytest.mark.timeout(180)]


@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
async def test_service_flies_in_sitl_and_yields_to_the_pilot(
    tmp_path: Path, autopilot: str
) -> None:
    async with running_sitl(tmp_path, autopilot, camera=True) as info:
        cfg = parse_config(
            {
                "link": {"address": info["mavlink_url"], "connect_timeout_s": 20.0,
                         "health_timeout_s": 90.0, "arm_timeout_s": 90.0},
                "camera": {"kind": "mjpeg", "url": info["camera_url"],
                           "width_px": 256, "height_px": 144},
                "recorder": {"directory": str(tmp_path / "logs")},
                "control_socket": {"enabled": False},
            },
            "<test>",
        )
        async with run_service(cfg) as svc:
            await svc.arm()
            await svc.takeoff(5.0)
            await svc.start()
            await asyncio.sleep(4.0)
            status = svc.status()
            loop, link = status["loop"], status["link"]
            assert link["flight_mode"] == "offboard" and loop["mode"] == "active"
            assert loop["frame_age_s"] < cfg.freshness.deadline_s
            assert loop["corrupt_frames"] == 0
            assert loop["setpoints_sent"] > 60
            assert loop["eigenvalue"] is not None and loop["phase"] != "no_evidence"
            assert math.hypot(link["north_m"], link["east_m"]) > 1.0  # it flies

            reply = await sitl_control(info["control_port"], {"fault": "mode_switch"})
            assert reply["ok"], reply
            async with asyncio.timeout(5.0):
                while svc.status()["loop"]["guard"] != "overridden":
                    await asyncio.sleep(0.05)
            sent = svc.status()["loop"]["setpoints_sent"]
            await asyncio.sleep(1.0)
            after = svc.status()
            assert after["loop"]["mode"] == "idle"
            assert after["loop"]["setpoints_sent"] == sent  # silent: not fighting the pilot
            assert after["link"]["flight_mode"] != "offboard"
            await svc.land()
            log_path = svc.log_path
        assert log_path is not None and any(log_path.glob("*.mcap"))
