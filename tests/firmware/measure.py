"""The issue-12 figures on real firmware, rerunnable:

    python -m tests.firmware.measure --autopilot px4 --rounds 10 --kills 3
    python -m tests.firmware.measure --autopilot ardupilot --rounds 10 --kills 3

Boots the firmware once (COMPANION_PX4_SIH / COMPANION_ARDUCOPTER or ../shared/firmware), then:
``rounds`` times arm -> takeoff back to back through the service (as ``companion arm &&
companion takeoff``), a second of offboard/guided flight, land, wait disarmed (every round after
the first is a re-arm after a landing flown from OFFBOARD/GUIDED); then ``kills`` times the
service stand-in (tests/firmware/companion_child.py) killed with SIGKILL in flight, with the
firmware's own reaction timed on its second link. Prints one JSON line per event and a summary.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import signal
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from companion.missions.firmware import FirmwareRequest, find_firmware, firmware_process
from companion.types import VelocityCommand
from tests.firmware.test_firmware_flight import REPO, service, wait_until
from tests.firmware.watch import horizontal_speed_m_s, watch


def emit(record: dict[str, Any]) -> None:
    print(json.dumps(record), flush=True)


async def rounds(fw: Any, n: int, tmp: Path) -> dict[str, int]:
    ok = {"arm_takeoff_ok": 0, "rearm_after_landing_ok": 0, "rounds": n}
    async with service(fw, tmp) as svc:
        link = svc._link
        for i in range(n):
            t0 = time.monotonic()
            try:
                await svc.arm()
                await svc.takeoff(3.0)
                ok["arm_takeoff_ok"] += 1
                if i > 0:
                    ok["rearm_after_landing_ok"] += 1
                for _ in range(25):
                    await link.set_velocity_body(VelocityCommand.zero())
                    await asyncio.sleep(0.05)
                await link.start_offboard()
                for _ in range(20):
                    await link.set_velocity_body(VelocityCommand(0.5, 0.0, 0.0, 0.0))
                    await asyncio.sleep(0.05)
                emit({"round": i, "armed_and_airborne_s": round(time.monotonic() - t0, 2),
                      "mode": link.telemetry().flight_mode.value})
            except Exception as exc:  # a failed round is a figure too
                emit({"round": i, "error": f"{type(exc).__name__}: {exc}"})
            finally:
                if link.telemetry().armed:
                    await svc.land()
                    await wait_until(lambda: not link.telemetry().armed, 120.0)
    return ok


async def kill_once(fw: Any, tmp: Path, i: int) -> dict[str, Any]:
    px4 = fw.request.kind == "px4"
    out: dict[str, Any] = {"kill": i}
    async with watch(fw) as watcher:
        child = await asyncio.create_subprocess_exec(
            sys.executable, "-m", "tests.firmware.companion_child", fw.mavlink_url,
            cwd=str(REPO), stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.DEVNULL,
            start_new_session=True,
        )
        assert child.stdout is not None
        async with asyncio.timeout(120.0):
            while (await child.stdout.readline()).strip() != b"flying":
                pass
        await asyncio.sleep(1.5)
        t_kill = time.monotonic()
        os.kill(child.pid, signal.SIGKILL)
        await child.wait()
        if px4:
            t, hb = await watcher.wait_for(
                "HEARTBEAT", lambda m: not watcher.in_offboard(m, "px4"), 10.0, t_kill
            )
            out.update(left_offboard_s=round(t - t_kill, 3), custom_mode=hex(hb.custom_mode))
        else:
            t, _ = await watcher.wait_for(
                "LOCAL_POSITION_NED", lambda m: horizontal_speed_m_s(m) < 0.1, 10.0, t_kill
            )
            _, hb = await watcher.wait_for("HEARTBEAT", lambda m: True, 2.0, t)
            out.update(stopped_s=round(t - t_kill, 3), custom_mode=hb.custom_mode)
    async with service(fw, tmp) as svc:
        link = svc._link
        await asyncio.sleep(2.0)
        if link.telemetry().in_air:
            await svc.land()
        await wait_until(lambda: not link.telemetry().armed, 180.0)
    emit(out)
    return out


async def main(kind: str, n_rounds: int, n_kills: int) -> None:
    location = find_firmware(kind)  # type: ignore[arg-type]
    if location is None:
        raise SystemExit(f"no {kind} firmware found")
    tmp = Path(tempfile.mkdtemp(prefix="fw-measure-"))
    t0 = time.monotonic()
    async with firmware_process(FirmwareRequest(kind, location)) as fw:  # type: ignore[arg-type]
        emit({"booted_s": round(time.monotonic() - t0, 1), "instance": fw.instance})
        summary: dict[str, Any] = {"autopilot": kind}
        if n_rounds:
            summary.update(await rounds(fw, n_rounds, tmp))
        kills = [await kill_once(fw, tmp, i) for i in range(n_kills)]
        summary["kills"] = kills
    emit({"summary": summary})


if __name__ == "__main__":
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--autopilot", choices=("px4", "ardupilot"), required=True)
    p.add_argument("--rounds", type=int, default=10)
    p.add_argument("--kills", type=int, default=3)
    a = p.parse_args()
    asyncio.run(main(a.autopilot, a.rounds, a.kills))
