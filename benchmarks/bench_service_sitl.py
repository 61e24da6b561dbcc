"""The running service in SITL: setpoint jitter, capture-to-setpoint latency, loop latency and
memory (RSS). Starts the SITL vehicle and camera on free loopback ports, runs the whole service
in process (real MJPEG camera, HSV evidence, neural controller, recorder, MAVSDK), arms, takes
off, starts and flies for ``--seconds``. Run from the repo root::

    python -m benchmarks service_sitl [--quick] [--json]
    python benchmarks/bench_service_sitl.py [--autopilot px4|ardupilot] [--seconds 20]
        [--camera-rate HZ] [--json]

``--camera-rate``: the SITL camera's frame rate (the ``sym2`` scenario's 15 Hz unless given).

Numbers on the shared 2-core dev machine are noisy (other engineers' runs load it).
"""

from __future__ import annotations

import argparse
import asyncio
import json
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from companion.config import parse_config  # noqa: E402
from companion.service import run_service  # noqa: E402
from tests.service.sitl_fixture import running_sitl  # noqa: E402


def rss_mb() -> float:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024.0
    return float("nan")


def _scenario(tmp: Path, camera_rate_hz: float | None) -> str:
    """``sym2``, or a copy of it with the camera at ``camera_rate_hz``."""
    if camera_rate_hz is None:
        return "sym2"
    import yaml

    repo = Path(__file__).resolve().parents[1]
    data = yaml.safe_load((repo / "config" / "scenarios" / "sym2.yaml").read_text())
    data["camera"]["rate_hz"] = camera_rate_hz
    path = tmp / f"sym2-{camera_rate_hz:g}hz.yaml"
    path.write_text(yaml.safe_dump(data))
    return str(path)


async def measure(
    autopilot: str, seconds: float, camera_rate_hz: float | None = None
) -> dict[str, object]:
    with tempfile.TemporaryDirectory() as tmp:
        scenario = _scenario(Path(tmp), camera_rate_hz)
        async with running_sitl(Path(tmp), autopilot, scenario, camera=True) as info:
            cfg = parse_config(
                {
                    "link": {"address": info["mavlink_url"], "connect_timeout_s": 20.0},
                    "camera": {"kind": "mjpeg", "url": info["camera_url"],
                               "width_px": 256, "height_px": 144},
                    "recorder": {"directory": str(Path(tmp) / "logs")},
                    "control_socket": {"enabled": False},
                },
                "<bench>",
            )
            async with run_service(cfg) as svc:
                await svc.arm()
                await svc.takeoff(5.0)
                await svc.start()
                if svc.loop is None:
                    raise RuntimeError("measure: expected svc.loop is not None")
                svc.loop._latencies_s.clear()  # measure the flight only
                svc.loop._e2e_s.clear()
                svc.loop._send_t_s.clear()
                peak = rss_mb()
                for _ in range(int(seconds)):
                    await asyncio.sleep(1.0)
                    peak = max(peak, rss_mb())
                status = svc.status()
                stats = svc.loop.latency_stats_ms()
                await svc.land()
    return {
        "autopilot": autopilot,
        "seconds": seconds,
        "camera_rate_hz": camera_rate_hz if camera_rate_hz is not None else 15.0,
        "setpoints_sent": status["loop"]["setpoints_sent"],
        "overrun_ticks": status["loop"]["overrun_ticks"],
        "rss_peak_mb": round(peak, 1),
        **{k + "_ms": (round(v, 3) if v is not None else None) for k, v in stats.items()},
    }


def run(args) -> dict[str, object]:  # noqa: ANN001 - argparse.Namespace from benchmarks.__main__
    """Entry point of ``python -m benchmarks service_sitl`` (PX4, 20 s; 5 s with --quick)."""
    seconds = 5.0 if getattr(args, "quick", False) else 20.0
    result = asyncio.run(measure("px4", seconds))
    console = getattr(args, "console", None)
    if console is not None:
        console.print(
            f"service in SITL ({seconds:g} s): setpoint interval p50 "
            f"{result['setpoint_interval_p50_ms']} / p99 {result['setpoint_interval_p99_ms']} ms, "
            f"capture-to-setpoint p50 {result['capture_to_setpoint_p50_ms']} / p99 "
            f"{result['capture_to_setpoint_p99_ms']} ms, RSS {result['rss_peak_mb']} MB"
        )
    return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--autopilot", choices=("px4", "ardupilot"), default="px4")
    parser.add_argument("--seconds", type=float, default=20.0)
    parser.add_argument("--camera-rate", type=float, default=None, help="SITL camera Hz (10-30)")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    result = asyncio.run(measure(args.autopilot, args.seconds, args.camera_rate))
    if args.json:
        print(json.dumps(result))
    else:
        for key, value in result.items():
            print(f"{key:>32}: {value}")


if __name__ == "__main__":
    main()
