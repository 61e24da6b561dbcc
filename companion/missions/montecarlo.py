"""Monte-Carlo repeats of a scenario: many seeds, in parallel, each its own SITL + service.

Every run is ``companion demo --headless --json --seed S`` in a subprocess (its own free ports,
its own MAVSDK instance, its own output directory ``<out>/run-<S>``), at most ``jobs`` at once;
its last stdout line is its summary. :func:`aggregate` reports the decision split (which target
was reached first, counts) and where the decisions happened (mission time, position, distance
to the targets and their angular separation seen from the vehicle).
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import math
import os
import sys
from collections import Counter
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from companion.missions.sitl_process import child_env

RunDone = Callable[[int, dict[str, Any]], None]


def demo_command(
    scenario: str,
    seed: int,
    out_dir: Path,
    *,
    autopilot: str | None = None,
    timeout_s: float | None = None,
    firmware: str | None = None,
) -> list[str]:
    argv = [
        sys.executable, "-m", "companion", "demo", "--headless", "--json",
        "--scenario", scenario, "--seed", str(seed), "--out", str(out_dir.absolute()),
    ]  # fmt: skip
    if autopilot:
        argv += ["--autopilot", autopilot]
    if timeout_s is not None:
        argv += ["--timeout-s", str(timeout_s)]
    if firmware is not None:
        argv += ["--firmware", firmware]  # each run boots its own firmware instance
    return argv


async def run_one(
    scenario: str,
    seed: int,
    out_dir: Path,
    *,
    autopilot: str | None = None,
    timeout_s: float | None = None,
    hard_timeout_s: float = 600.0,
    firmware: str | None = None,
) -> dict[str, Any]:
    """One run; its JSON summary (or a failure record with ``success: false``)."""
    await asyncio.to_thread(out_dir.mkdir, parents=True, exist_ok=True)
    with (out_dir / "demo.stderr.log").open("wb") as err:
        proc = await asyncio.create_subprocess_exec(
            *demo_command(
                scenario, seed, out_dir, autopilot=autopilot, timeout_s=timeout_s,
                firmware=firmware,
            ),
            env=child_env(),
            stdin=asyncio.subprocess.DEVNULL,
            stdout=asyncio.subprocess.PIPE,
            stderr=err,
        )
        try:
            async with asyncio.timeout(hard_timeout_s):
                stdout, _ = await proc.communicate()
        except (TimeoutError, asyncio.CancelledError):
            with contextlib.suppress(ProcessLookupError):
                proc.terminate()
            try:
                async with asyncio.timeout(20.0):
                    await proc.wait()
            except TimeoutError:
                with contextlib.suppress(ProcessLookupError):
                    proc.kill()
                await proc.wait()
            raise
    lines = [line for line in stdout.decode("utf-8", "replace").splitlines() if line.strip()]
    try:
        result = json.loads(lines[-1])
    except (IndexError, json.JSONDecodeError):
        result = {"success": False, "failure": f"no JSON summary (exit code {proc.returncode})"}
    result.setdefault("seed", seed)
    result["exit_code"] = proc.returncode
    return result


async def run_many(
    scenario: str,
    seeds: Sequence[int],
    out_dir: Path,
    *,
    jobs: int = 2,
    autopilot: str | None = None,
    timeout_s: float | None = None,
    on_done: RunDone | None = None,
    firmware: str | None = None,
) -> list[dict[str, Any]]:
    """All runs, at most ``jobs`` at once, results in seed order."""
    gate = asyncio.Semaphore(max(1, jobs))
    results: dict[int, dict[str, Any]] = {}

    async def one(index: int, seed: int) -> None:
        async with gate:
            result = await run_one(
                scenario, seed, out_dir / f"run-{seed}", autopilot=autopilot, timeout_s=timeout_s,
                firmware=firmware,
            )
        results[index] = result
        if on_done is not None:
            on_done(index, result)

    async with asyncio.TaskGroup() as group:
        for i, seed in enumerate(seeds):
            group.create_task(one(i, seed))
    return [results[i] for i in range(len(seeds))]


def _stats(values: Sequence[float]) -> dict[str, float | int | None]:
    arr = np.asarray([v for v in values if v is not None and math.isfinite(v)], dtype=float)
    if arr.size == 0:
        return {"n": 0, "mean": None, "std": None, "min": None, "median": None, "max": None}
    return {
        "n": int(arr.size),
        "mean": round(float(arr.mean()), 3),
        "std": round(float(arr.std(ddof=1)) if arr.size > 1 else 0.0, 3),
        "min": round(float(arr.min()), 3),
        "median": round(float(np.median(arr)), 3),
        "max": round(float(arr.max()), 3),
    }


def aggregate(scenario: str, results: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """The decision split and where the decisions happened (see the module docstring)."""
    split = Counter(str(r.get("reached_target")) for r in results)
    separations, distances, times, positions = [], [], [], []
    for r in results:
        geo = r.get("decision_geometry") or {}
        if geo.get("separation_deg") is not None:
            separations.append(float(geo["separation_deg"]))
        if geo.get("distances_m"):
            distances.append(float(np.mean(list(geo["distances_m"].values()))))
        if r.get("decision_time_s") is not None:
            times.append(float(r["decision_time_s"]))
        if r.get("decision_position_m"):
            positions.append(r["decision_position_m"])
    pos = np.asarray(positions, dtype=float).reshape(-1, 3)
    return {
        "scenario": scenario,
        "runs": len(results),
        "succeeded": sum(1 for r in results if r.get("success")),
        "decision_split": dict(sorted(split.items())),
        "decided_before_arrival": sum(1 for r in results if r.get("decision_before_arrival")),
        "reversals": sum(int(r.get("reversals") or 0) for r in results),
        "runs_with_reversal": sum(1 for r in results if r.get("reversals")),
        "decision_time_s": _stats(times),
        "decision_separation_deg": _stats(separations),
        "decision_distance_m": _stats(distances),
        "decision_north_m": _stats(pos[:, 0].tolist()),
        "decision_east_m": _stats(pos[:, 1].tolist()),
        "seeds": [r.get("seed") for r in results],
        "failures": {str(r.get("seed")): r.get("failure") for r in results if not r.get("success")},
    }


def write_outputs(
    summary: dict[str, Any], results: Sequence[dict[str, Any]], out_dir: Path
) -> list[Path]:
    """``montecarlo.json`` (summary and every run) and ``montecarlo.png`` (decision points and
    the separation histogram)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    data = out_dir / "montecarlo.json"
    data.write_text(json.dumps({"summary": summary, "runs": list(results)}, indent=1))
    paths = [data]
    points = [
        (r["decision_position_m"], r.get("reached_target"))
        for r in results
        if r.get("decision_position_m")
    ]
    if not points:
        return paths
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    fig, (ax, ax_h) = plt.subplots(1, 2, figsize=(10, 4.5))
    targets = sorted({str(t) for _, t in points})
    colours = dict(zip(targets, [plt.cm.tab10(i) for i in range(10)], strict=False))
    for p, t in points:
        ax.plot(p[1], p[0], "o", color=colours[str(t)], ms=5)
    for t in targets:
        ax.plot([], [], "o", color=colours[t], label=f"reached {t}")
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    ax.set_title("decision points (truth position at commitment)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    seps = [
        r["decision_geometry"]["separation_deg"]
        for r in results
        if (r.get("decision_geometry") or {}).get("separation_deg") is not None
    ]
    if seps:
        ax_h.hist(seps, bins=min(15, max(3, len(seps) // 2)), color="tab:blue", alpha=0.8)
    ax_h.set_xlabel("angle between the options at the decision (deg)")
    ax_h.set_ylabel("runs")
    split = ", ".join(f"{k}: {v}" for k, v in summary["decision_split"].items())
    ax_h.set_title(f"decision split {split}")
    fig.suptitle(f"{summary['scenario']}: {summary['runs']} runs")
    fig.tight_layout()
    png = out_dir / "montecarlo.png"
    fig.savefig(png, dpi=110)
    plt.close(fig)
    paths.append(png)
    return paths


def default_jobs() -> int:
    return max(1, min(4, (os.cpu_count() or 2) // 2))
