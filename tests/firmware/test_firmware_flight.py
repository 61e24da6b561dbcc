"""The product against real firmware (PX4 SIH, ArduCopter SITL) over UDP loopback: what the
personas hid (issue 12). One booted firmware per flavour for the whole module (``fw``)."""

from __future__ import annotations

import asyncio
import contextlib
import os
import signal
import sys
import time
from collections.abc import AsyncIterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from companion.config import ServiceConfig, parse_config
from companion.errors import SafetyError
from companion.missions.firmware import FirmwareProcess
from companion.missions.mission import MissionSpec, run_mission
from companion.service import CompanionService, run_service
from companion.types import VelocityCommand
from companion.vehicle.base import FlightMode
from companion.vehicle.mavsdk_link import MavsdkLink
from sitl.stream import MjpegServer
from tests.firmware.watch import horizontal_speed_m_s, watch

pytestmark = [
    pytest.mark.firmware,
    pytest.mark.asyncio(loop_scope="module"),
    pytest.mark.timeout(240),
]
REPO = Path(__file__).resolve().parents[2]


def service_config(fw: FirmwareProcess, tmp_path: Path, camera_url: str) -> ServiceConfig:
    return parse_config(
        {
            "link": {"address": fw.mavlink_url, "connect_timeout_s": 30.0,
                     "health_timeout_s": 90.0, "arm_timeout_s": 90.0,
                     "takeoff_timeout_s": 60.0},
            "camera": {"kind": "mjpeg", "url": camera_url,
                       "width_px": 256, "height_px": 144},
            "recorder": {"directory": str(tmp_path / "logs")},
            "control_socket": {"enabled": False},
        },
        "<firmware test>",
    )


@contextlib.asynccontextmanager
async def service(fw: FirmwareProcess, tmp_path: Path) -> AsyncIterator[CompanionService]:
    """The service against the firmware, with a plain grey camera stream (these tests do not
    fly missions; the service only needs a camera to start)."""
    async with MjpegServer() as camera:
        async def publish() -> None:
            image = np.full((144, 256, 3), 128, np.uint8)
            seq = 0
            while True:
                camera.publish(seq, time.time(), image)
                seq += 1
                await asyncio.sleep(0.1)

        task = asyncio.create_task(publish())
        try:
            async with run_service(service_config(fw, tmp_path, camera.url)) as svc:
                yield svc
        finally:
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await task


async def wait_until(predicate: Any, timeout_s: float) -> None:
    async with asyncio.timeout(timeout_s):
        while not predicate():
            await asyncio.sleep(0.1)


async def land_and_wait(link: Any, timeout_s: float = 90.0) -> None:
    tel = link.telemetry()
    if tel.armed and tel.in_air:
        await link.land()
    await wait_until(lambda: not link.telemetry().armed, timeout_s)


async def test_demo_flight_to_a_target_judged_from_the_firmware_pose(fw, tmp_path):
    """The demo mission against the firmware: the SITL world, camera and truth follow the
    firmware's own telemetry (python -m sitl --follow), the service flies it."""
    spec = MissionSpec(
        scenario="sym2", autopilot=fw.request.kind, out_dir=tmp_path / "demo",
        firmware=fw.request.location,
    )
    summary = await run_mission(spec, firmware=fw, make_report=False)
    assert summary.success, summary.failure
    assert summary.targets_reached and summary.decision_time_s is not None
    assert summary.autopilot == fw.request.kind


async def test_arm_and_takeoff_back_to_back_then_land_arm_again_and_fly(fw, tmp_path):
    """`companion arm && companion takeoff`, twice, with a landing flown from OFFBOARD/GUIDED
    in between (PX4 then sits disarmed in OFFBOARD, ArduCopter in LAND)."""
    async with service(fw, tmp_path) as svc:
        link = svc._link
        assert link is not None
        for flight in range(2):
            await svc.arm()
            await svc.takeoff(3.0)  # refused "not armed" if arm returned before the heartbeat
            assert link.telemetry().in_air
            # Offboard/guided, as a mission flies: the landing below is flown from it.
            for _ in range(30):
                await link.set_velocity_body(VelocityCommand.zero())
                await asyncio.sleep(0.05)
            await link.start_offboard()
            for _ in range(20):
                await link.set_velocity_body(VelocityCommand.zero())
                await asyncio.sleep(0.05)
            assert link.telemetry().flight_mode is FlightMode.OFFBOARD, flight
            await svc.land()
            await wait_until(lambda: not link.telemetry().armed, 90.0)


async def test_the_audit_refuses_unsafe_parameters_set_on_the_firmware(fw, tmp_path):
    unsafe = (
        {"COM_OF_LOSS_T": 5.0, "RTL_RETURN_ALT": 60.0}
        if fw.request.kind == "px4"
        else {"GUID_TIMEOUT": 8.0, "RTL_ALT": 6000}
    )
    async with service(fw, tmp_path) as svc:
        link = svc._link
        assert isinstance(link, MavsdkLink)
        saved = await link.read_params(tuple(unsafe))
        try:
            for name, value in unsafe.items():
                await link.write_param(name, value)
            with pytest.raises(SafetyError) as refused:
                await svc.arm()
            assert not link.telemetry().armed
            text = str(refused.value)
            for name in unsafe:
                assert f"{name} = " in text, text
        finally:
            for name, value in saved.items():
                if value is not None:
                    await link.write_param(name, value)


async def test_service_killed_in_flight_the_firmware_fails_safe(fw, tmp_path):
    """kill -9 of the process that flies offboard/guided: PX4 leaves OFFBOARD (COM_OF_LOSS_T 1 s;
    then its COM_OBL_RC_ACT action: Return without RC; the 1.5 s figure is measured by
    tests/firmware/measure.py); ArduCopter stops within 5 s (GUID_TIMEOUT 3 s, then it brakes)
    and stays in GUIDED."""
    px4 = fw.request.kind == "px4"
    async with watch(fw) as watcher:
        child = await asyncio.create_subprocess_exec(
            sys.executable, "-m", "tests.firmware.companion_child", fw.mavlink_url,
            cwd=str(REPO), stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.DEVNULL,
            start_new_session=True,
        )
        try:
            assert child.stdout is not None
            async with asyncio.timeout(120.0):
                while (await child.stdout.readline()).strip() != b"flying":
                    pass
            await asyncio.sleep(1.5)  # flying forward at 1 m/s
            moving = watcher.latest("LOCAL_POSITION_NED")
            assert moving is not None and horizontal_speed_m_s(moving) > 0.5
            t_kill = time.monotonic()
            os.kill(child.pid, signal.SIGKILL)
            await child.wait()
            if px4:
                t_left, hb = await watcher.wait_for(
                    "HEARTBEAT", lambda m: not watcher.in_offboard(m, "px4"), 5.0, t_kill
                )
                # PX4 fails safe on its own: out of OFFBOARD into AUTO.RTL. How fast is a figure,
                # measured by tests/firmware/measure.py (issue 12 asks for 1.5 s; COM_OF_LOSS_T is
                # 1 s; 1.07-4.38 s measured at load 9-11, 2.13 s in a CI run): PX4 SIH itself
                # lags on a loaded machine, so the test bounds it by the watcher's 5 s.
                assert t_left - t_kill <= 5.0, t_left - t_kill
                assert hb.custom_mode == (4 << 16 | 5 << 24)  # AUTO.RTL: COM_OBL_RC_ACT 0, no RC
            else:
                t_stop, _ = await watcher.wait_for(
                    "LOCAL_POSITION_NED", lambda m: horizontal_speed_m_s(m) < 0.1, 8.0, t_kill
                )
                assert t_stop - t_kill <= 5.0, t_stop - t_kill
                assert t_stop - t_kill >= 3.0  # it kept the last velocity for GUID_TIMEOUT
                _, hb = await watcher.wait_for("HEARTBEAT", lambda m: True, 2.0, t_stop)
                assert watcher.in_offboard(hb, "ardupilot")  # still GUIDED, hovering
        finally:
            if child.returncode is None:
                child.kill()
                await child.wait()
    # Bring it down for the next test.
    async with service(fw, tmp_path) as svc:
        link = svc._link
        assert link is not None
        await wait_until(lambda: link.telemetry().connected, 30.0)
        await asyncio.sleep(1.5)
        if link.telemetry().in_air:
            await svc.land()
        await land_and_wait(link)
