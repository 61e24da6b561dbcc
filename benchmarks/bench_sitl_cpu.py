"""CPU use of the SITL vehicle process, idle and flying (``./dev bench sitl_cpu``).

Spawns ``python -m sitl`` (vehicle only by default, ``--camera`` to include the renderer and
stream), waits for its ready line, then measures the process's CPU time (user + system, from
``/proc/<pid>/stat``) over ``--seconds``: first idle (no client), then flying (MAVSDK connected,
offboard, body-velocity setpoints at 20 Hz, as the product does). Linux only. Numbers from a
shared, loaded machine are noisy: run it a few times.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import os
import signal
import socket
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def cpu_seconds(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    ticks = os.sysconf("SC_CLK_TCK")
    return (int(fields[11]) + int(fields[12])) / ticks  # utime + stime


async def measure(pid: int, seconds: float) -> float:
    c0, t0 = cpu_seconds(pid), time.monotonic()
    await asyncio.sleep(seconds)
    return 100.0 * (cpu_seconds(pid) - c0) / (time.monotonic() - t0)


async def fly(url: str, autopilot: str, seconds: float, pid: int) -> float:
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.action import ActionAsync
    from mavsdk.asyncio.plugins.offboard import OffboardAsync, VelocityBodyYawspeed
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

    config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(config) as mavsdk:
        await mavsdk.add_any_connection(url)
        system = await mavsdk.first_autopilot(timeout_s=10.0)
        if system is None:
            raise RuntimeError(f"no autopilot on {url}")
        action, offboard, telemetry = (
            ActionAsync(system),
            OffboardAsync(system),
            TelemetryAsync(system),
        )
        if autopilot == "ardupilot":
            await telemetry.set_rate_position(10.0)
            await telemetry.set_rate_health(2.0)
            await telemetry.set_rate_attitude_euler(10.0)
        async for ok in telemetry.subscribe_health_all_ok():
            if ok:
                break
        await action.arm()
        await action.takeoff()
        await asyncio.sleep(4.0)
        await offboard.set_velocity_body(VelocityBodyYawspeed(0.0, 0.0, 0.0, 0.0))
        await offboard.start()

        async def circle() -> None:
            t0 = time.monotonic()
            while True:
                t = time.monotonic() - t0
                await offboard.set_velocity_body(
                    VelocityBodyYawspeed(1.0, 0.5 * math.sin(t), 0.0, 10.0)
                )
                await asyncio.sleep(0.05)

        task = asyncio.create_task(circle())
        try:
            return await measure(pid, seconds)
        finally:
            task.cancel()


async def main_async(args: argparse.Namespace) -> dict[str, float]:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    cmd = [sys.executable, "-m", "sitl", "--autopilot", args.autopilot, "--mavlink-port", str(port),
           "--bind-port", "0", "--camera-port", "0", "--control-port", "0",
           "--truth", str(Path(args.truth))]  # fmt: skip
    if not args.camera:
        cmd.append("--no-camera")
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    proc = await asyncio.create_subprocess_exec(
        *cmd, cwd=REPO, env=env, stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.DEVNULL
    )
    try:
        if proc.stdout is None:
            raise RuntimeError("the SITL process has no stdout pipe")
        info = json.loads(await proc.stdout.readline())
        await asyncio.sleep(1.0)
        idle = await measure(proc.pid, args.seconds)
        flying = await fly(info["mavlink_url"], args.autopilot, args.seconds, proc.pid)
        return {"idle_cpu_percent": round(idle, 2), "flying_cpu_percent": round(flying, 2)}
    finally:
        proc.send_signal(signal.SIGTERM)
        await proc.wait()


def run(args: argparse.Namespace) -> dict[str, object]:
    """Under ``python -m benchmarks``: PX4 persona, no camera, 20 s per phase (``--quick`` 5 s,
    ``--repeat N``: N s). Standalone ``python -m benchmarks.bench_sitl_cpu --help`` has options."""
    import tempfile

    seconds = float(getattr(args, "repeat", None) or (5 if getattr(args, "quick", False) else 20))
    with tempfile.TemporaryDirectory() as tmp:
        opts = argparse.Namespace(
            autopilot="px4", seconds=seconds, camera=False, truth=str(Path(tmp) / "truth.jsonl")
        )
        result = asyncio.run(main_async(opts))
    args.console.print(
        f"sitl_cpu: SITL vehicle (px4, no camera) over {seconds:g} s: idle "
        f"{result['idle_cpu_percent']:.1f} % CPU, flying {result['flying_cpu_percent']:.1f} % CPU"
    )
    return {"autopilot": "px4", "camera": False, "seconds": seconds, **result}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks.bench_sitl_cpu", description=__doc__)
    p.add_argument("--autopilot", choices=("px4", "ardupilot"), default="px4")
    p.add_argument("--seconds", type=float, default=20.0)
    p.add_argument("--camera", action="store_true", help="include the renderer and MJPEG stream")
    p.add_argument("--truth", default="/tmp/sitl-vehicle-bench-truth.jsonl")
    args = p.parse_args(argv)
    result = asyncio.run(main_async(args))
    print(json.dumps({"autopilot": args.autopilot, "camera": args.camera, **result}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
