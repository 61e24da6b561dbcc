"""Evidence stages and camera decoding at 256 x 144: per-frame cost of every registered stage,
JPEG decode cost of MjpegHttpSource, and its capture-to-delivery latency over loopback.

Each stage is fed a cycle of realistic frames (textured background drifting, two green targets,
a textured square moving independently), timed with ``time.perf_counter_ns`` around each
``process`` call (garbage collector off), reported as median and 90th percentile in ms. The
machine is shared and loaded by other work: numbers vary by tens of percent run to run; the
one-minute load average is printed with the results. BLAS is limited to one thread (the stages
use OpenCV, which has its own thread pool; ``cv2.getNumThreads()`` is printed).
"""

from __future__ import annotations

import asyncio
import os
import time
from collections.abc import Callable

import cv2
import numpy as np
from rich.table import Table

from benchmarks.timing import sample_ns
from companion.types import Frame

W, H = 256, 144
VARIANTS: dict[str, dict] = {
    "hsv (binary)": {"kind": "hsv"},
    "hsv (soft, open 3, close 5)": {"kind": "hsv", "output": "soft", "open_px": 3, "close_px": 5},
    "hsv (red, wraps)": {"kind": "hsv", "hue_ranges_deg": [[340, 20]]},
    "flow (farneback, bands, /2; default)": {"kind": "flow"},
    "flow (farneback, irls, /2; paper)": {"kind": "flow", "fit": "irls"},
    "flow (farneback, ransac, /2)": {"kind": "flow", "fit": "ransac"},
    "flow (dis, bands, /2)": {"kind": "flow", "method": "dis"},
    "flow (farneback, bands, /1)": {"kind": "flow", "downscale": 1},
}


def scene(n: int, seed: int = 0) -> list[Frame]:
    rng = np.random.default_rng(seed)
    tex = cv2.GaussianBlur((60 + 120 * rng.random((H + 60, W + 60))).astype(np.uint8), (5, 5), 0)
    bg = cv2.cvtColor(tex, cv2.COLOR_GRAY2BGR)
    obj = cv2.cvtColor((rng.random((24, 24)) * 255).astype(np.uint8), cv2.COLOR_GRAY2BGR)
    frames = []
    for i in range(n):
        img = bg[i % 30 : i % 30 + H, (2 * i) % 60 : (2 * i) % 60 + W].copy()
        cv2.circle(img, (80, 70), 12, (40, 200, 40), -1)
        cv2.circle(img, (180, 70), 12, (40, 200, 40), -1)
        x = 20 + (4 * i) % 200
        img[30:54, x : x + 24] = obj
        frames.append(Frame(i, float(i) / 30, img))
    return frames


def _time_ms(fn: Callable[[int], object], reps: int) -> dict[str, float]:
    """Median / p90 of ``fn(i)`` in milliseconds (see :func:`benchmarks.timing.sample_ns`)."""
    samples = sample_ns(fn, reps, indexed=True)
    samples /= 1e6
    return {"median_ms": float(np.median(samples)), "p90_ms": float(np.percentile(samples, 90)),
            "reps": reps}


async def _mjpeg_latency(n: int) -> dict[str, float]:
    from companion.camera import MjpegCameraConfig, open_camera
    from companion.camera.fakes import MjpegServerOptions, serve_mjpeg

    frames = scene(32)
    opts = MjpegServerOptions(fps_hz=30.0)
    lat = []
    async with (
        serve_mjpeg(lambda s: frames[s % 32].image_bgr, opts) as server,
        open_camera(MjpegCameraConfig(url=server.url)) as source,
    ):
        for _ in range(n):
            frame = await source.recv()
            lat.append((time.time() - frame.t_capture_s) * 1e3)
    a = np.asarray(lat[3:])
    return {"median_ms": float(np.median(a)), "p90_ms": float(np.percentile(a, 90)),
            "reps": int(a.size)}


def run(args) -> dict:  # noqa: ANN001 - argparse.Namespace from benchmarks.__main__
    from companion.camera.config import MjpegCameraConfig
    from companion.camera.fakes import encode_jpeg
    from companion.camera.mjpeg import MjpegHttpSource, MjpegPart
    from companion.evidence import available_stages, create_stage

    try:
        from threadpoolctl import threadpool_limits

        threadpool_limits(limits=1, user_api="blas")
    except ImportError:
        pass
    quick = bool(getattr(args, "quick", False))
    reps = getattr(args, "repeat", None) or (40 if quick else 400)
    frames = scene(64)
    results: dict[str, dict] = {}
    variants = dict(VARIANTS)
    for name in sorted(available_stages()):  # plugins too, with their default config
        if name not in ("hsv", "flow"):
            variants[f"{name} (plugin, defaults)"] = {"kind": name}
    for label, cfg in variants.items():
        stage = create_stage(cfg)
        results[label] = _time_ms(lambda i, s=stage: s.process(frames[i % 64]), reps)

    jpeg = [encode_jpeg(f.image_bgr, 90) for f in frames[:16]]
    source = MjpegHttpSource(MjpegCameraConfig())
    parts = [MjpegPart(i, 0.0, b) for i, b in enumerate(jpeg)]
    results["mjpeg decode (q90 JPEG)"] = _time_ms(
        lambda i: source._decode_sync(parts[i % 16]), reps
    )
    results["mjpeg capture->recv latency, loopback 30 Hz"] = asyncio.run(
        _mjpeg_latency(20 if quick else 90)
    )

    console = args.console
    table = Table(title=f"evidence stages and MJPEG decoding at {W} x {H}")
    table.add_column("what")
    table.add_column("median (ms)", justify="right")
    table.add_column("p90 (ms)", justify="right")
    table.add_column("n", justify="right")
    for label, r in results.items():
        table.add_row(label, f"{r['median_ms']:.3f}", f"{r['p90_ms']:.3f}", str(r["reps"]))
    console.print(table)
    load = os.getloadavg()[0]
    console.print(
        f"[dim]load average {load:.1f} on {os.cpu_count()} CPUs, cv2 {cv2.__version__} with "
        f"{cv2.getNumThreads()} threads; JPEG {len(jpeg[0])} bytes[/dim]"
    )
    return {"results": results, "loadavg_1min": load, "jpeg_bytes": len(jpeg[0])}
