"""H.264 cameras: encode/decode cost and capture-to-recv latency of the rtp and rtsp sources.

On loopback at 30 Hz, 256 x 144 (the SITL camera): the SITL's sender (libx264 ultrafast,
zerolatency) stamps each frame at capture; the latency is ``time.time()`` at ``recv()`` minus
that capture time, as the source reports it (RTCP sender-report times, so equal to the truth).
"""

from __future__ import annotations

import asyncio
import contextlib
import itertools
import os
import time
from typing import Any

import numpy as np
from rich.table import Table

from benchmarks.timing import sample_ns

W, H = 256, 144


def _images(n: int) -> list[np.ndarray]:
    rng = np.random.default_rng(3)
    base = (rng.random((H, W * 2, 3)) * 255).astype(np.uint8)
    base = np.ascontiguousarray(base)
    return [np.ascontiguousarray(base[:, i * 2:i * 2 + W]) for i in range(n)]


def _free_port_pair() -> int:
    import socket

    for _ in range(50):
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as a, \
                socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as b:
            a.bind(("127.0.0.1", 0))
            port = int(a.getsockname()[1])
            with contextlib.suppress(OSError):
                b.bind(("127.0.0.1", port + 1))
                return port
    raise RuntimeError("no free UDP port pair")


def _stats_ms(samples_s: list[float]) -> dict[str, float]:
    a = np.asarray(samples_s) * 1000
    return {"median_ms": float(np.median(a)), "p90_ms": float(np.percentile(a, 90)),
            "p99_ms": float(np.percentile(a, 99)), "n": len(a)}


async def _latency(kind: str, n: int) -> dict[str, float]:
    from companion.camera import open_camera
    from sitl.rtp import H264RtpSender

    images = _images(64)
    ages: list[float] = []
    server: Any = None
    sender: Any = None
    if kind == "rtsp":
        from tests.io.rtsp_server import RtspServer

        server = RtspServer()
        await server.start()
        cfg: dict[str, Any] = {"kind": "rtsp", "url": server.url}
        publish = server.publish
    else:
        port = _free_port_pair()
        sender = H264RtpSender("127.0.0.1", port)
        cfg = {"kind": "rtp", "port": port}
        publish = sender.publish_image

    async def feed() -> None:  # from before open(): FFmpeg probes the first packets
        t_next = time.monotonic()
        for i in itertools.count():
            publish(images[i % 64], time.time())
            t_next += 1 / 30
            await asyncio.sleep(max(0.0, t_next - time.monotonic()))

    task = asyncio.create_task(feed())
    try:
        source = open_camera({**cfg, "stall_timeout_s": 5.0})
        try:
            await source.open()
            for _ in range(n + 30):
                frame = await source.recv()
                ages.append(time.time() - frame.t_capture_s)
        finally:
            await source.close()
    finally:
        task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await task
        if sender is not None:
            sender.close()
    if server is not None:
        await server.stop()
    return _stats_ms(ages[30:])  # after the first keyframe and sender report


def run(args: Any) -> dict[str, Any]:
    import av

    from companion.camera.rtp import low_delay_decoder
    from sitl.rtp import H264RtpSender

    quick = bool(getattr(args, "quick", False))
    reps = getattr(args, "repeat", None) or (60 if quick else 300)
    images = _images(64)
    sender = H264RtpSender("127.0.0.1", 9)
    sender.close()
    t0 = time.time()
    units = [b"".join(b"\x00\x00\x00\x01" + nal
                      for nal in sender.encode(images[i], t0 + i / 30)) for i in range(64)]
    results: dict[str, dict[str, float]] = {}
    frame_no = itertools.count(64)  # pts must keep increasing across warm-up and timed calls
    results["H.264 encode (libx264 ultrafast zerolatency)"] = _summary(sample_ns(
        lambda: _encode_next(sender, images, t0, next(frame_no)), reps))
    decoder = low_delay_decoder(av)
    unit_no = itertools.count()  # decode in stream order, keyframe first

    def decode() -> None:
        packet = av.Packet(units[next(unit_no) % len(units)])
        for frame in decoder.decode(packet):
            frame.to_ndarray(format="bgr24")

    results["H.264 decode + BGR conversion (PyAV)"] = _summary(sample_ns(decode, reps))
    n = 60 if quick else 300
    results["rtp capture->recv latency, loopback 30 Hz"] = asyncio.run(_latency("rtp", n))
    results["rtsp capture->recv latency, loopback 30 Hz"] = asyncio.run(_latency("rtsp", n))

    table = Table(title=f"H.264 cameras at {W} x {H}")
    for col in ("what", "median (ms)", "p90 (ms)", "n"):
        table.add_column(col, justify="left" if col == "what" else "right")
    for label, r in results.items():
        table.add_row(label, f"{r['median_ms']:.2f}", f"{r['p90_ms']:.2f}", str(r["n"]))
    args.console.print(table)
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    return {"results": results, "loadavg_1min": load}


def _encode_next(sender: Any, images: list[np.ndarray], t0: float, i: int) -> None:
    sender.encode(images[i % 64], t0 + i / 30)


def _summary(samples_ns: np.ndarray) -> dict[str, float]:
    a = samples_ns / 1e6
    return {"median_ms": float(np.median(a)), "p90_ms": float(np.percentile(a, 90)),
            "n": int(a.size)}
