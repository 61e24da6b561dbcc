"""``companion demo``: one SITL mission with a live status view and a summary.

The output modes: a live rich status table when stdout is a terminal (and not ``--headless``),
plain progress lines otherwise; with ``--json`` the progress goes to stderr and the LAST line on
stdout is the summary as one JSON object. While the live table is shown, the process's stderr
(MAVSDK's own log lines among it) goes to ``<out>/console.log`` so it cannot tear the display.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import os
import signal
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any, TextIO

from companion.missions.mission import MissionSpec, run_mission
from companion.missions.summary import MissionSummary

SETUP_BUDGET_S = 150.0  # SITL start, connect, arm, take off, land: on top of the mission timeout


def _fmt(value: Any, digits: int = 2, unit: str = "") -> str:
    if value is None:
        return "-"
    if isinstance(value, float):
        return f"{value:.{digits}f}{unit}"
    return f"{value}{unit}"


def summary_lines(s: MissionSummary) -> list[str]:
    """The human summary (plain text)."""
    verdict = "SUCCESS" if s.success else "FAILED"
    lines = [f"mission {s.scenario} ({s.autopilot or '?'}, seed {s.seed}): {verdict}"]
    if s.failure:
        lines.append(f"  why: {s.failure}")
    reached = ", ".join(s.targets_reached) if s.targets_reached else "none"
    lines.append(f"  target reached (truth): {reached}")
    if s.decision_time_s is not None:
        p: list[float] | list[None] = s.decision_position_m or [None, None, None]
        where = f"N {_fmt(p[0])} E {_fmt(p[1])} D {_fmt(p[2])} m" if p[0] is not None else "-"
        geo = s.decision_geometry
        sep = (
            f", targets {_fmt(geo.separation_deg, 1)} deg apart"
            if geo and geo.separation_deg is not None
            else ""
        )
        lines.append(
            f"  decision: {s.decision_time_s:.2f} s after start at {where}, "
            f"eigenvalue {_fmt(s.decision_eigenvalue, 3)} "
            f"(peak before it {_fmt(s.decision_eigenvalue_peak, 3)}){sep}"
        )
    else:
        lines.append("  decision: none recorded")
    lines.append(f"  reversals after the commitment: {s.reversals}")
    lines.append(f"  flight time: {_fmt(s.flight_time_s, 1, ' s')}")
    lat = s.loop_latency_ms
    lines.append(
        f"  loop latency: mean {_fmt(lat.get('mean'), 2, ' ms')}, "
        f"p99 {_fmt(lat.get('p99'), 2, ' ms')} (p50 {_fmt(lat.get('p50'), 2, ' ms')})"
    )
    e2e = s.capture_to_setpoint_ms
    lines.append(
        f"  capture to setpoint: p50 {_fmt(e2e.get('p50'), 1, ' ms')}, "
        f"p99 {_fmt(e2e.get('p99'), 1, ' ms')}"
    )
    if s.failsafes:
        lines.append(f"  autopilot failsafes: {', '.join(s.failsafes)}")
    dead = f" (RECORDER STOPPED: {s.recorder_error})" if s.recorder_error else ""
    lines.append(f"  flight log: {s.log_path or '-'}{dead}")
    lines.append(f"  ground truth: {s.truth_path}")
    for path in s.report_paths:
        lines.append(f"  report: {path}")
    return lines


class PlainProgress:
    """Prints a line whenever the vehicle mode, the loop, the decision or the behaviour change."""

    def __init__(self, out: TextIO) -> None:
        self.out = out
        self.t0 = time.time()
        self.last: tuple[Any, ...] | None = None

    def __call__(self, status: dict[str, Any]) -> None:
        link = status.get("link") or {}
        loop = status.get("loop") or {}
        key = (
            link.get("flight_mode"),
            link.get("armed"),
            loop.get("mode"),
            loop.get("phase"),
            loop.get("behaviour"),
        )
        if key == self.last:
            return
        self.last = key
        print(
            f"[{time.time() - self.t0:6.1f} s] mode {key[0]}, {'armed' if key[1] else 'disarmed'},"
            f" loop {key[2]}, decision {key[3]}, behaviour {key[4]}, "
            f"N {_fmt(link.get('north_m'), 1)} E {_fmt(link.get('east_m'), 1)} "
            f"alt {_fmt(link.get('relative_altitude_m'), 1)} m",
            file=self.out,
            flush=True,
        )


class LiveProgress:
    """A rich Live view of the service status table (from ``companion status``)."""

    def __init__(self, spec: MissionSpec) -> None:
        from rich.console import Console
        from rich.live import Live

        self.spec = spec
        self.console = Console()
        self.live = Live(console=self.console, refresh_per_second=4, transient=False)
        self.t0 = time.time()

    def __enter__(self) -> LiveProgress:
        self.live.__enter__()
        self.live.update(f"starting the SITL ({self.spec.scenario}) and the service ...")
        return self

    def __exit__(self, *exc: object) -> None:
        self.live.__exit__(None, None, None)

    def __call__(self, status: dict[str, Any]) -> None:
        from rich.console import Group
        from rich.text import Text

        from companion.status_view import status_table

        header = Text(
            f"companion demo: {self.spec.scenario}, {time.time() - self.t0:5.1f} s "
            "(Ctrl-C: stop the mission, hold, shut down)",
            style="bold",
        )
        self.live.update(Group(header, status_table(status)))


@contextlib.contextmanager
def stderr_to(path: Path) -> Iterator[None]:
    """Send this process's fd 2 (C libraries included) to ``path`` for the block."""
    path.parent.mkdir(parents=True, exist_ok=True)
    sys.stderr.flush()
    saved = os.dup(2)
    with path.open("ab") as f:
        os.dup2(f.fileno(), 2)
        try:
            yield
        finally:
            sys.stderr.flush()
            os.dup2(saved, 2)
            os.close(saved)


def default_out_dir(scenario: str) -> Path:
    stamp = time.strftime("%Y%m%d-%H%M%S")
    return Path("out") / "demo" / f"{Path(scenario).stem}-{stamp}-{os.getpid()}"


def run_demo(spec: MissionSpec, *, headless: bool, as_json: bool) -> int:
    """Fly the demo; print progress and the summary; return the exit code (0 = success)."""
    live = not headless and not as_json and sys.stdout.isatty()
    progress_out = sys.stderr if as_json else sys.stdout
    budget_s = spec.effective_timeout_s + SETUP_BUDGET_S

    stop_signal: list[int] = []

    async def go(observer: Any) -> MissionSummary:
        # SIGINT / SIGTERM cancel the mission; the cancellation unwinds through Flight.close():
        # zero velocity, hold, flush the log, close MAVSDK, then terminate the SITL.
        loop = asyncio.get_running_loop()
        task = asyncio.current_task()
        if task is None:
            raise RuntimeError("go: expected task is not None")

        def on_signal(sig: int) -> None:
            stop_signal.append(sig)
            task.cancel()

        for sig in (signal.SIGINT, signal.SIGTERM):
            with contextlib.suppress(NotImplementedError, RuntimeError, ValueError):
                loop.add_signal_handler(sig, on_signal, sig)
        async with asyncio.timeout(budget_s):
            return await run_mission(spec, observer=observer)

    summary: MissionSummary | None = None
    interrupted = False
    try:
        if live:
            with stderr_to(spec.out_dir / "console.log"), LiveProgress(spec) as view:
                summary = asyncio.run(go(view))
        else:
            print(
                f"companion demo: scenario {spec.scenario}, output in {spec.out_dir}",
                file=progress_out,
                flush=True,
            )
            summary = asyncio.run(go(PlainProgress(progress_out)))
    except (KeyboardInterrupt, asyncio.CancelledError):
        interrupted = True
    except TimeoutError:
        print(f"companion demo: gave up after {budget_s:g} s", file=sys.stderr)
    if summary is None:
        record: dict[str, Any] = {
            "success": False,
            "reached_target": None,
            "decision_time_s": None,
            "decision_position_m": None,
            "flight_time_s": None,
            "loop_latency_ms": {"p50": None, "p99": None},
            "log_path": None,
            "report_paths": [],
            "failure": "interrupted" if interrupted else "timed out",
        }
        if as_json:
            print(json.dumps(record), flush=True)
        else:
            print(f"companion demo: {record['failure']}", file=sys.stderr)
        return 130 if interrupted else 1
    if as_json:
        for line in summary_lines(summary):
            print(line, file=sys.stderr)
        print(json.dumps(summary.as_json()), flush=True)
    else:
        for line in summary_lines(summary):
            print(line, flush=True)
    return 0 if summary.success else 1
