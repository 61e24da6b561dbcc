"""The setpoint stream while the control socket is loaded (issue 13 item 4): the whole service in
SITL (PX4 persona, real MJPEG camera, HSV evidence, neural controller, recorder, MAVSDK) flies
while ``--clients`` concurrent clients in another process ask ``status`` back to back (and
``--idle`` more connect and say nothing); reports the setpoint interval (p50/p99/max), the status
round trip seen by the clients, and how many connections the socket refused. Run from the repo
root::

    python -m benchmarks socket_load [--quick] [--json]
    python benchmarks/bench_socket_load.py [--clients 200] [--idle 0] [--seconds 20] [--json]

The clients run in a child process (as real CLI clients would), so they do not share the
service's event loop. Numbers on the shared 2-core dev machine are noisy.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from companion.config import parse_config  # noqa: E402
from companion.service import run_service  # noqa: E402
from tests.service.sitl_fixture import running_sitl  # noqa: E402


async def _clients(path: str, busy: int, idle: int, seconds: float) -> dict[str, object]:
    """The child process: ``busy`` clients asking status back to back, ``idle`` silent ones."""
    import resource

    _soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)  # the clients' own fds
    resource.setrlimit(resource.RLIMIT_NOFILE, (hard, hard))
    rtts: list[float] = []
    refused = 0
    errors = 0
    held: list[socket.socket] = []

    def connect() -> socket.socket:
        # A blocking connect (no timeout: Python's timeouts make it non-blocking) waits while
        # the listen backlog is full; a non-blocking one fails with EAGAIN on a Unix socket.
        sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        sock.connect(path)
        sock.setblocking(False)
        return sock

    busy_socks: list[socket.socket] = []
    for _ in range(busy):  # the busy clients first: they are admitted, the idle ones may not be
        try:
            busy_socks.append(await asyncio.to_thread(connect))
        except OSError:
            refused += 1
    for _ in range(idle):
        try:
            held.append(await asyncio.to_thread(connect))
        except OSError:
            refused += 1
    end = time.monotonic() + seconds

    async def one(sock: socket.socket) -> None:
        nonlocal refused, errors
        try:
            reader, writer = await asyncio.open_unix_connection(sock=sock, limit=1 << 20)
        except OSError:
            refused += 1
            return
        n = 0
        try:
            while time.monotonic() < end:
                n += 1
                t0 = time.perf_counter()
                writer.write(json.dumps({"id": n, "cmd": "status"}).encode() + b"\n")
                await writer.drain()
                async with asyncio.timeout(5.0):
                    line = await reader.readline()
                if not line:
                    refused += 1
                    return
                if not json.loads(line).get("ok"):
                    errors += 1
                rtts.append(time.perf_counter() - t0)
        except (ConnectionError, TimeoutError):
            errors += 1  # the service dropped the connection or did not answer within 5 s
        finally:
            writer.close()

    await asyncio.gather(asyncio.sleep(seconds), *(one(sock) for sock in busy_socks))
    for sock in held:
        sock.close()
    rtts.sort()
    return {
        "status_requests": len(rtts),
        "status_rtt_p50_ms": round(rtts[len(rtts) // 2] * 1e3, 2) if rtts else None,
        "status_rtt_p99_ms": round(rtts[int(len(rtts) * 0.99)] * 1e3, 2) if rtts else None,
        "client_refused": refused,
        "client_errors": errors,
    }


async def measure(clients: int, idle: int, seconds: float) -> dict[str, object]:
    with tempfile.TemporaryDirectory() as tmp:
        sock = Path(tmp) / "control.sock"
        async with running_sitl(Path(tmp), "px4", camera=True) as info:
            cfg = parse_config(
                {
                    "link": {"address": info["mavlink_url"], "connect_timeout_s": 20.0},
                    "camera": {"kind": "mjpeg", "url": info["camera_url"],
                               "width_px": 256, "height_px": 144},
                    "recorder": {"directory": str(Path(tmp) / "logs")},
                    "control_socket": {"path": str(sock)},
                },
                "<bench>",
            )
            async with run_service(cfg) as svc:
                await svc.arm()
                await svc.takeoff(5.0)
                await svc.start()
                if svc.loop is None:
                    raise RuntimeError("the service runs but has no control loop")
                svc.loop._latencies_s.clear()  # measure the loaded flight only
                svc.loop._e2e_s.clear()
                svc.loop._send_t_s.clear()
                service_fds = len(os.listdir("/proc/self/fd"))  # flying, before any client
                child = await asyncio.create_subprocess_exec(
                    sys.executable, __file__, "--worker", str(sock), str(clients), str(idle),
                    str(seconds), stdout=subprocess.PIPE,
                )
                communicate = asyncio.create_task(child.communicate())
                frame_age_max_s = 0.0
                server = svc._server
                clients_max = 0
                while not communicate.done():
                    await asyncio.sleep(0.25)
                    clients_max = max(clients_max, getattr(server, "clients", 0))
                    age = svc.status()["loop"]["frame_age_s"]
                    if age is not None:
                        frame_age_max_s = max(frame_age_max_s, age)
                out, _ = await communicate
                stats = svc.loop.latency_stats_ms()
                status = svc.status()
                refused = getattr(server, "refused_clients", None)
                await svc.land()
    worker = json.loads(out) if out else {}
    return {
        "clients": clients,
        "idle_clients": idle,
        "seconds": seconds,
        "setpoints_sent": status["loop"]["setpoints_sent"],
        "overrun_ticks": status["loop"]["overrun_ticks"],
        "service_fds": service_fds,
        "server_refused": refused,
        "server_max_clients": getattr(server, "max_clients", None),
        "server_clients_max": clients_max if server is not None and hasattr(server, "clients")
        else None,
        "frame_age_max_ms": round(frame_age_max_s * 1e3, 1),
        **worker,
        **{k + "_ms": (round(v, 3) if v is not None else None) for k, v in stats.items()
           if k.startswith("setpoint_interval")},
    }


def run(args) -> dict[str, object]:  # noqa: ANN001 - argparse.Namespace from benchmarks.__main__
    """Entry point of ``python -m benchmarks socket_load`` (200 clients, 20 s; 5 s --quick)."""
    seconds = 5.0 if getattr(args, "quick", False) else 20.0
    result = asyncio.run(measure(200, 0, seconds))
    console = getattr(args, "console", None)
    if console is not None:
        console.print(
            f"setpoints with 200 status clients ({seconds:g} s): interval p50 "
            f"{result['setpoint_interval_p50_ms']} / p99 {result['setpoint_interval_p99_ms']} / "
            f"max {result['setpoint_interval_max_ms']} ms; status round trip p99 "
            f"{result.get('status_rtt_p99_ms')} ms"
        )
    return result


def main() -> None:
    if len(sys.argv) > 1 and sys.argv[1] == "--worker":
        path, busy, idle, seconds = sys.argv[2], *map(int, sys.argv[3:5]), float(sys.argv[5])
        print(json.dumps(asyncio.run(_clients(path, busy, idle, seconds))))
        return
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--clients", type=int, default=200, help="busy status clients")
    parser.add_argument("--idle", type=int, default=0, help="idle connections held open")
    parser.add_argument("--seconds", type=float, default=20.0)
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    result = asyncio.run(measure(args.clients, args.idle, args.seconds))
    if args.json:
        print(json.dumps(result))
    else:
        for key, value in result.items():
            print(f"{key:>32}: {value}")


if __name__ == "__main__":
    main()
