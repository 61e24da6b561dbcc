"""The setpoint stream while the camera sends JPEG bombs (issue 13 item 5): the whole service in
SITL (PX4 persona, MAVSDK, recorder) flies on an MJPEG camera served here at 30 Hz (256 x 144
frames) in which every ``--every``-th part is a ~600-byte JPEG whose header declares
30000 x 30000; reports the setpoint interval (p50/p99/max), the largest frame age the service
saw, and how many parts the camera dropped for their size. Run from the repo root::

    python -m benchmarks frame_bomb [--quick] [--json]
    python benchmarks/bench_frame_bomb.py [--seconds 15] [--every 30] [--json]

Before the fix one such part stopped the control loop for 33 s in flight (the decode took 62 s
and 5.4 GB here, run alone). Numbers on the shared 2-core dev machine are noisy.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import sys
import tempfile
import time
from collections.abc import AsyncIterator
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from companion.camera.fakes import encode_jpeg  # noqa: E402
from companion.config import parse_config  # noqa: E402
from companion.service import run_service  # noqa: E402
from tests.service.sitl_fixture import running_sitl  # noqa: E402


def bomb_jpeg(side: int = 30000) -> bytes:
    """A valid 16 x 16 JPEG whose SOF header is patched to declare ``side`` x ``side``."""
    data = bytearray(encode_jpeg(np.zeros((16, 16, 3), np.uint8)))
    sof = data.find(b"\xff\xc0")
    data[sof + 5 : sof + 9] = side.to_bytes(2, "big") * 2
    return bytes(data)


@contextlib.asynccontextmanager
async def bomb_camera(every: int) -> AsyncIterator[str]:
    """An MJPEG server at 30 Hz; every ``every``-th part is a bomb. Yields its URL."""
    image = np.full((144, 256, 3), 90, np.uint8)
    good, bomb = encode_jpeg(image), bomb_jpeg()
    writers: list[asyncio.StreamWriter] = []

    async def handle(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        writers.append(writer)
        with contextlib.suppress(ConnectionError, asyncio.CancelledError):
            await reader.readuntil(b"\r\n\r\n")
            writer.write(b"HTTP/1.0 200 OK\r\n"
                         b"Content-Type: multipart/x-mixed-replace; boundary=frame\r\n\r\n")
            seq = 0
            while True:
                body = bomb if every and seq % every == every - 1 else good
                writer.write(f"--frame\r\nContent-Type: image/jpeg\r\nX-Frame-Seq: {seq}\r\n"
                             f"X-Capture-Time: {time.time():.6f}\r\n"
                             f"Content-Length: {len(body)}\r\n\r\n".encode() + body + b"\r\n")
                await writer.drain()
                seq += 1
                await asyncio.sleep(1 / 30)

    server = await asyncio.start_server(handle, "127.0.0.1", 0)
    try:
        yield f"http://127.0.0.1:{server.sockets[0].getsockname()[1]}/stream.mjpg"
    finally:
        server.close()
        for writer in writers:
            writer.close()


async def measure(seconds: float, every: int) -> dict[str, object]:
    with tempfile.TemporaryDirectory() as tmp:
        async with (
            running_sitl(Path(tmp), "px4", camera=False) as info,
            bomb_camera(every) as camera_url,
        ):
            cfg = parse_config(
                {
                    "link": {"address": info["mavlink_url"], "connect_timeout_s": 20.0},
                    "camera": {"kind": "mjpeg", "url": camera_url,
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
                    raise RuntimeError("the service runs but has no control loop")
                svc.loop._latencies_s.clear()
                svc.loop._e2e_s.clear()
                svc.loop._send_t_s.clear()
                frame_age_max_s = 0.0
                end = time.monotonic() + seconds
                while time.monotonic() < end:
                    await asyncio.sleep(0.1)
                    age = svc.status()["loop"]["frame_age_s"]
                    if age is not None:
                        frame_age_max_s = max(frame_age_max_s, age)
                stats = svc.loop.latency_stats_ms()
                status = svc.status()
                camera = svc._camera
                oversized = getattr(camera, "oversized_frames", None)
                camera_stats = camera.stats() if camera is not None else None
                await svc.land()
    return {
        "seconds": seconds,
        "bomb_every_parts": every,
        "setpoints_sent": status["loop"]["setpoints_sent"],
        "overrun_ticks": status["loop"]["overrun_ticks"],
        "frame_age_max_ms": round(frame_age_max_s * 1e3, 1),
        "oversized_frames": oversized,
        "decode_failures": None if camera_stats is None else camera_stats.decode_failures,
        **{k + "_ms": (round(v, 3) if v is not None else None) for k, v in stats.items()
           if k.startswith("setpoint_interval")},
    }


def run(args) -> dict[str, object]:  # noqa: ANN001 - argparse.Namespace from benchmarks.__main__
    """Entry point of ``python -m benchmarks frame_bomb`` (15 s; 5 s with --quick)."""
    seconds = 5.0 if getattr(args, "quick", False) else 15.0
    result = asyncio.run(measure(seconds, 30))
    console = getattr(args, "console", None)
    if console is not None:
        console.print(
            f"setpoints with a 30000 x 30000 JPEG every second ({seconds:g} s): interval p99 "
            f"{result['setpoint_interval_p99_ms']} / max {result['setpoint_interval_max_ms']} "
            f"ms; {result['oversized_frames']} parts dropped undecoded"
        )
    return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=15.0)
    parser.add_argument("--every", type=int, default=30, help="one bomb per this many parts")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    result = asyncio.run(measure(args.seconds, args.every))
    if args.json:
        print(json.dumps(result))
    else:
        for key, value in result.items():
            print(f"{key:>32}: {value}")


if __name__ == "__main__":
    main()
