"""The link relay's cost: added latency per message and CPU at 20 Hz setpoints.

Latency: one message at a time, from a UDP socket standing in for the autopilot to one standing
in for MAVSDK (and back), through :class:`companion.vehicle.relay.LinkRelay` versus straight
from socket to socket; signing off and on. CPU: the relay thread's own CPU time
(``/proc/self/task/TID/stat``) while MAVSDK's side sends setpoints at 20 Hz (plus a heartbeat at
1 Hz) and the autopilot's side sends a telemetry mix at 200 messages/s (PX4 SIH's onboard link
sent about that). Run from the repo root::

    python -m benchmarks relay [--quick] [--json]

Numbers on the shared 2-core dev machine are noisy (other engineers' runs load it).
"""

from __future__ import annotations

import contextlib
import os
import socket
import statistics
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from pymavlink.dialects.v20 import ardupilotmega as mavlink  # noqa: E402

from companion.vehicle.relay import LinkRelay  # noqa: E402
from companion.vehicle.signing import Signer, TimestampStore, mavlink_timestamp_now  # noqa: E402

KEY = bytes(range(1, 33))


def _sock() -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.settimeout(1.0)
    return s


def _port(s: socket.socket) -> int:
    return int(s.getsockname()[1])


def _mav(system: int, component: int, signed: bool) -> mavlink.MAVLink:
    mav = mavlink.MAVLink(None, srcSystem=system, srcComponent=component)
    if signed:
        mav.signing.secret_key = KEY
        mav.signing.link_id = 1
        mav.signing.timestamp = mavlink_timestamp_now()
        mav.signing.sign_outgoing = True
    return mav


def _pct(values: list[float], q: float) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, int(q * len(ordered)))]


class _Setup:
    """A relay (or none) between an autopilot socket and a MAVSDK socket."""

    def __init__(self, signing: bool, tmp: Path) -> None:
        self.vehicle, self.mavsdk = _sock(), _sock()
        probe = _sock()
        self.vehicle_port = _port(probe)
        probe.close()
        signer = Signer(KEY, TimestampStore(tmp / f"ts-{signing}")) if signing else None
        self.relay = LinkRelay(f"udpin://127.0.0.1:{self.vehicle_port}", signer=signer)
        self.relay.start()
        self.relay_port = int(self.relay.mavsdk_address.rsplit(":", 1)[1])
        self.ap = _mav(1, 1, signing)
        self.gcs = _mav(245, 190, False)
        self.mavsdk.sendto(self.gcs.heartbeat_encode(18, 8, 0, 0, 0).pack(self.gcs),
                           ("127.0.0.1", self.relay_port))
        self.vehicle.sendto(self.ap.heartbeat_encode(2, 12, 81, 0, 4).pack(self.ap),
                            ("127.0.0.1", self.vehicle_port))
        self.mavsdk.recvfrom(65535)  # locked, both peers known

    def close(self) -> None:
        self.relay.close()
        self.vehicle.close()
        self.mavsdk.close()


def latency_us(n: int, signing: bool, tmp: Path) -> dict[str, float]:
    """One-way latency, autopilot -> MAVSDK and MAVSDK -> autopilot, relay and direct (us)."""
    setup = _Setup(signing, tmp)
    try:
        out: dict[str, float] = {}
        gpi = setup.ap.global_position_int_encode(1, 2, 3, 4, 5, 6, 7, 8, 9)
        sp = setup.gcs.set_position_target_local_ned_encode(0, 1, 1, 8, 1479, 0, 0, 0, 1.0, 0, 0,
                                                            0, 0, 0, 0, 0)
        for name, src, dst, dst_port, msg, mav in (
            ("up", setup.vehicle, setup.mavsdk, setup.vehicle_port, gpi, setup.ap),
            ("down", setup.mavsdk, setup.vehicle, setup.relay_port, sp, setup.gcs),
        ):
            relayed, direct = [], []
            for _ in range(n):
                data = msg.pack(mav)
                t0 = time.perf_counter()
                src.sendto(data, ("127.0.0.1", dst_port))
                dst.recvfrom(65535)
                relayed.append((time.perf_counter() - t0) * 1e6)
                t0 = time.perf_counter()
                src.sendto(data, ("127.0.0.1", _port(dst)))
                dst.recvfrom(65535)
                direct.append((time.perf_counter() - t0) * 1e6)
            added = [r - d for r, d in zip(relayed, direct, strict=True)]
            out[f"{name}_relay_p50_us"] = round(statistics.median(relayed), 1)
            out[f"{name}_relay_p99_us"] = round(_pct(relayed, 0.99), 1)
            out[f"{name}_direct_p50_us"] = round(statistics.median(direct), 1)
            out[f"{name}_direct_p99_us"] = round(_pct(direct, 0.99), 1)
            out[f"{name}_added_p50_us"] = round(statistics.median(added), 1)
            out[f"{name}_added_p99_us"] = round(_pct(added, 0.99), 1)
        return out
    finally:
        setup.close()


def _thread_cpu_s(native_id: int) -> float:
    fields = Path(f"/proc/self/task/{native_id}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def cpu_percent(seconds: float, signing: bool, tmp: Path) -> dict[str, Any]:
    """The relay thread's CPU while setpoints go down at 20 Hz and telemetry up at 200/s."""
    setup = _Setup(signing, tmp)
    stop = threading.Event()
    counts = {"down": 0, "up": 0}

    def mavsdk_side() -> None:
        next_s = time.monotonic()
        i = 0
        while not stop.is_set():
            msg = setup.gcs.set_position_target_local_ned_encode(
                0, 1, 1, 8, 1479, 0, 0, 0, 1.0, 0, 0, 0, 0, 0, 0, 0
            )
            data = msg.pack(setup.gcs)
            if i % 20 == 0:
                data += setup.gcs.heartbeat_encode(18, 8, 0, 0, 0).pack(setup.gcs)
            setup.mavsdk.sendto(data, ("127.0.0.1", setup.relay_port))
            counts["down"] += 1
            i += 1
            next_s += 0.05
            time.sleep(max(0.0, next_s - time.monotonic()))

    def vehicle_side() -> None:
        next_s = time.monotonic()
        mix = [
            setup.ap.global_position_int_encode(1, 2, 3, 4, 5, 6, 7, 8, 9),
            setup.ap.attitude_encode(1, 0.1, 0.2, 0.3, 0, 0, 0),
            setup.ap.local_position_ned_encode(1, 1, 2, 3, 0, 0, 0),
            setup.ap.sys_status_encode(0, 0, 0, 500, 12000, 100, 90, 0, 0, 0, 0, 0, 0),
        ]
        i = 0
        while not stop.is_set():
            data = mix[i % len(mix)].pack(setup.ap)
            setup.vehicle.sendto(data, ("127.0.0.1", setup.vehicle_port))
            counts["up"] += 1
            i += 1
            next_s += 1.0 / 200.0
            time.sleep(max(0.0, next_s - time.monotonic()))

    def drain(sock: socket.socket) -> None:
        sock.settimeout(0.2)
        while not stop.is_set():
            with contextlib.suppress(TimeoutError):
                sock.recvfrom(65535)

    threads = [threading.Thread(target=f, args=a, daemon=True) for f, a in (
        (mavsdk_side, ()), (vehicle_side, ()), (drain, (setup.mavsdk,)),
        (drain, (setup.vehicle,)),
    )]
    relay_thread = setup.relay._thread  # the benchmark reads its CPU time
    if relay_thread is None or relay_thread.native_id is None:
        raise RuntimeError("bench_relay: the relay thread is not running (start() the relay first)")
    try:
        cpu0, t0 = _thread_cpu_s(relay_thread.native_id), time.monotonic()
        for t in threads:
            t.start()
        time.sleep(seconds)
        cpu1, t1 = _thread_cpu_s(relay_thread.native_id), time.monotonic()
        stop.set()
        for t in threads:
            t.join(2.0)
        counters = setup.relay.status().counters
        return {
            "relay_cpu_percent": round(100.0 * (cpu1 - cpu0) / (t1 - t0), 2),
            "setpoints_per_s": round(counts["down"] / (t1 - t0), 1),
            "telemetry_per_s": round(counts["up"] / (t1 - t0), 1),
            "forwarded_to_mavsdk": counters.get("to_mavsdk", 0),
            "forwarded_to_vehicle": counters.get("to_vehicle", 0),
        }
    finally:
        setup.close()


def run(args: Any) -> dict[str, object]:
    """Entry point of ``python -m benchmarks relay``."""
    quick = getattr(args, "quick", False)
    n, seconds = (300, 3.0) if quick else (3000, 20.0)
    results: dict[str, object] = {"messages": n, "cpu_seconds": seconds}
    with tempfile.TemporaryDirectory() as tmp:
        for signing in (False, True):
            tag = "signed" if signing else "plain"
            results[tag] = {**latency_us(n, signing, Path(tmp)),
                            **cpu_percent(seconds, signing, Path(tmp))}
    console = getattr(args, "console", None)
    if console is not None:
        for tag in ("plain", "signed"):
            r: Any = results[tag]
            console.print(
                f"relay ({tag}): added latency vehicle->MAVSDK p50 {r['up_added_p50_us']} / p99 "
                f"{r['up_added_p99_us']} us, MAVSDK->vehicle p50 {r['down_added_p50_us']} / p99 "
                f"{r['down_added_p99_us']} us; relay thread CPU {r['relay_cpu_percent']} % at "
                f"{r['setpoints_per_s']} setpoints/s + {r['telemetry_per_s']} telemetry msgs/s"
            )
    return results


if __name__ == "__main__":
    import json

    class _Args:
        quick = "--quick" in sys.argv
        console = None

    print(json.dumps(run(_Args()), indent=2))
