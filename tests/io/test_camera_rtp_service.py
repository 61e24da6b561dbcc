"""The whole service flying on the SITL camera received as H.264 over RTP/UDP (the SITL started
with ``--rtp-port``), through the real MAVSDK path: capture times come from RTCP sender reports
and pass the freshness deadline; the vehicle flies."""

from __future__ import annotations

import asyncio
import math
from pathlib import Path

import pytest

pytest.importorskip("av", reason="the rtp camera needs PyAV (the video extra)")

from companion.camera import CaptureTimeSource, open_camera  # noqa: E402
from companion.config import parse_config  # noqa: E402
from companion.service import run_service  # noqa: E402
from tests.io.camera_fakes import free_udp_port_pair  # noqa: E402
from tests.service.sitl_fixture import running_sitl  # noqa: E402

pytestmark = [pytest.mark.sitl, pytest.mark.timeout(180)]


async def test_service_flies_on_the_sitl_camera_over_rtp(tmp_path: Path) -> None:
    port = free_udp_port_pair()
    async with running_sitl(tmp_path, "px4", camera=True,
                            extra_args=("--rtp-port", str(port))) as info:
        cfg = parse_config(
            {
                "link": {"address": info["mavlink_url"], "connect_timeout_s": 20.0,
                         "health_timeout_s": 90.0, "arm_timeout_s": 90.0},
                "camera": {"kind": "rtp", "port": port, "width_px": 256, "height_px": 144},
                "recorder": {"enabled": False},
                "control_socket": {"enabled": False},
            },
            "<test>",
        )
        camera = open_camera(cfg.camera)
        async with run_service(cfg, camera=camera) as svc:
            await svc.arm()
            await svc.takeoff(5.0)
            await svc.start()
            await asyncio.sleep(4.0)
            status = svc.status()
            loop, link = status["loop"], status["link"]
            assert camera.capture_time_source is CaptureTimeSource.RTCP
            assert link["flight_mode"] == "offboard" and loop["mode"] == "active"
            assert loop["frame_age_s"] < cfg.freshness.deadline_s
            assert loop["corrupt_frames"] == 0
            assert loop["setpoints_sent"] > 60
            assert loop["eigenvalue"] is not None and loop["phase"] != "no_evidence"
            assert math.hypot(link["north_m"], link["east_m"]) > 1.0  # it flies
            assert camera.stats().decode_failures == 0
            await svc.land()
