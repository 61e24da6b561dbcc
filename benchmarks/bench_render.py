"""SITL renderer cost: ``./dev bench render`` (standalone: ``python -m benchmarks.bench_render``).

Renders N frames per scenario along a moving, turning, tilting pose (targets in and out of
view) and prints the median and 99th percentile of the per-frame wall time and process CPU
time (which excludes time the process was preempted), plus the JPEG encoding cost. Timings on a
shared machine are noisy: quote the command with the numbers.
"""

from __future__ import annotations

import argparse
import time
from typing import Any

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


SCENARIOS = ("sym2", "six", "track3")


def run(args: argparse.Namespace) -> dict[str, Any]:
    """Under ``python -m benchmarks``: 1000 frames per scenario (``--quick`` 50, ``--repeat N``)."""
    from rich.table import Table

    frames = getattr(args, "repeat", None) or (50 if getattr(args, "quick", False) else 1000)
    table = Table(title=f"render: per-frame cost at the scenario's camera size ({frames} frames)")
    for col in ("scenario", "render median ms", "render p99 ms", "cpu median ms", "cpu p99 ms",
                "jpeg median ms", "jpeg p99 ms"):  # fmt: skip
        table.add_column(col, justify="left" if col == "scenario" else "right")
    results: dict[str, Any] = {"frames": frames}
    for name in SCENARIOS:
        m = measure(name, frames)
        results[name] = m
        table.add_row(name, *(f"{m[k]:.2f}" for k in (
            "render_median_ms", "render_p99_ms", "cpu_median_ms", "cpu_p99_ms",
            "jpeg_median_ms", "jpeg_p99_ms")))  # fmt: skip
    args.console.print(table)
    return results


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.bench_render", description=__doc__)
    ap.add_argument("scenarios", nargs="*", default=list(SCENARIOS))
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
