"""The service's ``status`` reply as a rich table: shown by ``companion status`` and the demo.

A view of the plain dict that :meth:`companion.service.CompanionService.status` returns (the
control socket's JSON), so the CLI and the demo mission render it the same way without either
importing the other.
"""

from __future__ import annotations

import math
from typing import Any

__all__ = ["status_table"]


def _fmt(value: Any, unit: str = "", digits: int = 2) -> str:
    if value is None:
        return "-"
    if isinstance(value, float):
        if not math.isfinite(value):
            return "-"
        return f"{value:.{digits}f}{unit}"
    return f"{value}{unit}"


def status_table(status: dict[str, Any]) -> Any:
    """A rich table of a ``status`` reply."""
    from rich.table import Table

    link = status.get("link") or {}
    loop = status.get("loop") or {}
    lat = loop.get("latency_ms") or {}
    cmd = loop.get("command") or {}
    direction = loop.get("direction_body")
    table = Table(title="companion status", show_header=False, expand=False)
    table.add_column("item", style="bold")
    table.add_column("value")
    connected = link.get("connected")
    rows = [
        (
            "service",
            str(status.get("phase", "-"))
            + (" [yellow]DRY RUN: nothing is sent[/]" if status.get("dry_run") else ""),
        ),
        (
            "link",
            f"{'[green]up' if connected else '[red]down'}[/] ({link.get('autopilot', '-')})",
        ),
        ("mode", str(link.get("flight_mode", "-"))),
        ("armed", "[red]ARMED[/]" if link.get("armed") else "disarmed"),
        ("altitude", _fmt(link.get("relative_altitude_m"), " m", 1)),
        (
            "position (N, E)",
            f"{_fmt(link.get('north_m'), '', 1)}, {_fmt(link.get('east_m'), '', 1)} m",
        ),
        ("frame age", _fmt(_ms(loop.get("frame_age_s")), " ms", 0)),
        (
            "loop latency",
            f"{_fmt(loop.get('loop_latency_ms'), ' ms')} (p50 {_fmt(lat.get('loop_p50'), ' ms')},"
            f" p99 {_fmt(lat.get('loop_p99'), ' ms')})",
        ),
        ("capture to setpoint", _fmt(loop.get("capture_to_setpoint_ms"), " ms", 1)),
        ("commanding", f"{loop.get('mode', '-')} (guard {loop.get('guard', '-')})"),
        ("freshness", f"{loop.get('escalation', '-')} {loop.get('stale_reason') or ''}".strip()),
        ("decision state", str(loop.get("phase", "-"))),
        (
            "behaviour",
            f"{loop.get('behaviour', '-')} (targets reached {loop.get('targets_reached', 0)})",
        ),
        (
            "chosen direction",
            "-" if not direction else "(" + ", ".join(f"{v:+.2f}" for v in direction) + ") FRD",
        ),
        ("dominant eigenvalue", _fmt(loop.get("eigenvalue"), "", 3)),
        ("target share", _fmt(loop.get("target_share"), "", 3)),
        (
            "command",
            f"fwd {_fmt(cmd.get('forward_m_s'))} right {_fmt(cmd.get('right_m_s'))} "
            f"down {_fmt(cmd.get('down_m_s'))} m/s, yaw {_fmt(cmd.get('yawspeed_deg_s'), '', 1)} "
            "deg/s",
        ),
        ("limits", ", ".join(loop.get("limits") or []) or "-"),
        ("corrupt frames", str(loop.get("corrupt_frames", 0))),
        ("recorder", _recorder_cell(status.get("recorder"))),
        ("last event", str(loop.get("last_event") or "-")),
    ]
    security = status.get("link_security")
    if security:  # the relay in front of MAVSDK (companion.vehicle.relay)
        event = security.get("event")
        rows.append(("link lock", f"{security.get('locked_source') or 'none yet'} (signing "
                     f"{'on' if security.get('signing') else 'off'})"))
        rows.append(("security", f"[red]{event.get('kind')} from {event.get('source')}[/]"
                     if event else "no events"))
        if event and event.get("advice"):
            rows.append(("what to do", str(event["advice"])))
    for key, value in rows:
        table.add_row(key, value)
    return table


def _ms(seconds: Any) -> float | None:
    return None if seconds is None else float(seconds) * 1e3


def _recorder_cell(recorder: Any) -> str:
    if not isinstance(recorder, dict):
        return "-"
    if recorder.get("error"):
        return f"[red]STOPPED[/] ({recorder['error']}); the flight goes on without a log"
    return f"recording ({recorder.get('written') or 0} written, {recorder.get('dropped') or 0} " \
        "dropped)" if recorder.get("written") is not None else "ok"
