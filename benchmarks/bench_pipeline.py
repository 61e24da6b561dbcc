"""Per-frame pipeline cost: 256 x 144 BGR frame -> HSV evidence -> 36 x 64 population ->
3 neural sub-steps -> tangent eigenvalue -> command -> safety envelope.

Target: <= 2 ms median on the 2-core dev machine. Run from the repo root::

    python -m benchmarks pipeline [--quick] [--repeat N] [--json]
    python benchmarks/bench_pipeline.py [--frames 2000] [--json]

The machine is shared, so numbers are noisy: report the median and p99 of several runs.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from companion.config import ServiceConfig  # noqa: E402
from companion.controller import NeuralController  # noqa: E402
from companion.evidence import create_stage  # noqa: E402
from companion.safety import SafetyEnvelope  # noqa: E402
from companion.types import Frame  # noqa: E402
from companion.vehicle.base import TelemetrySnapshot  # noqa: E402


def synthetic_frames(n: int, rng: np.random.Generator) -> list[Frame]:
    """Two green discs drifting on a noisy grey background, 256 x 144 BGR."""
    h, w = 144, 256
    yy, xx = np.mgrid[0:h, 0:w]
    frames = []
    for i in range(n):
        img = rng.integers(60, 110, size=(h, w, 3), dtype=np.uint8)
        for cx in (80 + 0.01 * i, 176 - 0.01 * i):
            disc = (xx - cx) ** 2 + (yy - 72) ** 2 < 18**2
            img[disc] = (40, 200, 40)
        frames.append(Frame(seq=i, t_capture_s=float(i) / 30.0, image_bgr=img))
    return frames


def measure(n_frames: int, seed: int = 0) -> dict[str, float]:
    cfg = ServiceConfig()
    stage = create_stage(cfg.evidence)
    controller = NeuralController.from_config(cfg.controller)
    envelope = SafetyEnvelope(cfg.safety, cfg.freshness.telemetry_deadline_s)
    tel = TelemetrySnapshot(connected=True, relative_altitude_m=5.0, north_m=1.0, east_m=1.0,
                            yaw_deg=10.0, t_position_s=1e18, t_attitude_s=1e18)
    frames = synthetic_frames(min(n_frames, 300), np.random.default_rng(seed))
    for frame in frames[:50]:  # warm-up
        controller.update(stage.process(frame), 1 / 30)
    stage_s, ctrl_s, total_s = [], [], []
    for i in range(n_frames):
        frame = frames[i % len(frames)]
        t0 = time.perf_counter()
        evidence = stage.process(frame)
        t1 = time.perf_counter()
        out = controller.update(evidence, 1 / 30)
        envelope.limit(out.command, tel, 1e18)
        t2 = time.perf_counter()
        stage_s.append(t1 - t0)
        ctrl_s.append(t2 - t1)
        total_s.append(t2 - t0)

    def ms(values: list[float], q: float) -> float:
        return float(np.percentile(np.asarray(values) * 1e3, q))

    return {
        "frames": n_frames,
        "total_p50_ms": ms(total_s, 50),
        "total_p99_ms": ms(total_s, 99),
        "hsv_p50_ms": ms(stage_s, 50),
        "controller_p50_ms": ms(ctrl_s, 50),
        "controller_p99_ms": ms(ctrl_s, 99),
    }


def run(args) -> dict[str, float]:  # noqa: ANN001 - argparse.Namespace from benchmarks.__main__
    """Entry point of ``python -m benchmarks pipeline``."""
    frames = getattr(args, "repeat", None) or (300 if getattr(args, "quick", False) else 2000)
    result = measure(frames)
    console = getattr(args, "console", None)
    if console is not None:
        verdict = "met" if result["total_p50_ms"] <= 2.0 else "MISSED"
        console.print(
            f"pipeline 256x144 -> HSV -> 36x64 -> 3 sub-steps -> eigenvalue -> command: "
            f"p50 {result['total_p50_ms']:.2f} ms, p99 {result['total_p99_ms']:.2f} ms "
            f"(HSV {result['hsv_p50_ms']:.2f}, controller {result['controller_p50_ms']:.2f}); "
            f"target <= 2 ms median: {verdict}"
        )
    return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=2000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    result = measure(args.frames, args.seed)
    if args.json:
        print(json.dumps(result))
        return
    for key, value in result.items():
        print(f"{key:>20}: {value:.3f}" if isinstance(value, float) else f"{key:>20}: {value}")
    verdict = "met" if result["total_p50_ms"] <= 2.0 else "MISSED"
    print(f"{'target':>20}: total_p50_ms <= 2.0 -> {verdict}")


if __name__ == "__main__":
    main()
