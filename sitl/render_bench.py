"""Render-cost benchmark: ``python -m sitl.render_bench [--frames N] [SCENARIO ...]``.

Renders N frames per scenario along a moving, turning, tilting pose (targets in and out of
view) and prints the median and 99th percentile of the per-frame wall time and process CPU
time (which excludes time the process was preempted), plus the JPEG encoding cost. Timings on a
shared machine are noisy: quote the command with the numbers.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from sitl.pose import Pose
from sitl.render import Renderer
from sitl.scenario import load_scenario
from sitl.stream import encode_jpeg
from sitl.world import World


def measure(name: str, frames: int) -> dict[str, float]:
    """Per-frame render and JPEG-encode times (ms) for scenario ``name``."""
    s = load_scenario(name)
    renderer = Renderer(s.camera, World(s))
    render_ms, cpu_ms, jpeg_ms = [], [], []
    for i in range(frames + 20):
        t = i / s.camera.rate_hz
        pose = Pose(
            (0.5 * t, 0.3 * np.sin(0.2 * t), -2.5 - 0.3 * np.sin(0.1 * t)),
            20.0 * np.sin(0.15 * t),
            -6.0 + 3.0 * np.sin(0.3 * t),
            4.0 * np.sin(0.25 * t),
        )
        t0 = time.perf_counter()
        c0 = time.process_time()
        img = renderer.render(t, pose)
        c1 = time.process_time()
        t1 = time.perf_counter()
        encode_jpeg(img, s.camera.jpeg_quality)
        t2 = time.perf_counter()
        if i >= 20:  # warm-up excluded
            render_ms.append((t1 - t0) * 1e3)
            cpu_ms.append((c1 - c0) * 1e3)
            jpeg_ms.append((t2 - t1) * 1e3)
    r, c, j = np.array(render_ms), np.array(cpu_ms), np.array(jpeg_ms)
    return {
        "cpu_median_ms": float(np.median(c)),
        "cpu_p99_ms": float(np.percentile(c, 99)),
        "render_median_ms": float(np.median(r)),
        "render_p99_ms": float(np.percentile(r, 99)),
        "jpeg_median_ms": float(np.median(j)),
        "jpeg_p99_ms": float(np.percentile(j, 99)),
    }


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(prog="python -m sitl.render_bench", description=__doc__)
    ap.add_argument("scenarios", nargs="*", default=["sym2", "six", "track3"])
    ap.add_argument("--frames", type=int, default=1000)
    args = ap.parse_args(argv)
    print(
        f"{'scenario':10s} {'render median':>14s} {'render p99':>11s} {'cpu median':>11s} "
        f"{'cpu p99':>8s} {'jpeg median':>12s} {'jpeg p99':>9s}  ({args.frames} frames, ms)"
    )
    for name in args.scenarios:
        m = measure(name, args.frames)
        print(
            f"{name:10s} {m['render_median_ms']:14.2f} {m['render_p99_ms']:11.2f} "
            f"{m['cpu_median_ms']:11.2f} {m['cpu_p99_ms']:8.2f} "
            f"{m['jpeg_median_ms']:12.2f} {m['jpeg_p99_ms']:9.2f}"
        )


if __name__ == "__main__":
    main()
