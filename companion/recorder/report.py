"""Figures from a flight log: trajectory, activity heat map over time, eigenvalue and heading.

``write_report(log, out_dir)`` writes PNGs (``trajectory.png``, ``activity.png``,
``eigenvalue.png``, ``heading.png``) for whatever the log holds, and returns their paths. Reads
the channels of :mod:`companion.recorder.channels` and the service's older names
(``telemetry`` with ``north_m``/``east_m``, ``controller``, ``evidence``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from companion.recorder import channels
from companion.recorder.reader import decode_array, read_log

TELEMETRY_CHANNELS = (channels.TELEMETRY, "telemetry")
STEP_CHANNELS = (channels.CONTROL_STEP, "controller")
ACTIVITY_CHANNELS = (channels.ACTIVITY,)
EVIDENCE_CHANNELS = (channels.EVIDENCE, "evidence")
MAX_HEATMAP_ROWS = 2000


@dataclass
class LogSeries:
    """Time series extracted from a log (times in seconds since the first message)."""

    t0_s: float | None = None
    tel_t_s: list[float] = field(default_factory=list)
    north_m: list[float] = field(default_factory=list)
    east_m: list[float] = field(default_factory=list)
    alt_m: list[float] = field(default_factory=list)
    yaw_deg: list[float] = field(default_factory=list)
    step_t_s: list[float] = field(default_factory=list)
    eigen_re: list[float] = field(default_factory=list)
    cmd_azimuth_deg: list[float] = field(default_factory=list)
    commit_t_s: list[float] = field(default_factory=list)
    act_t_s: list[float] = field(default_factory=list)
    act_profile: list[np.ndarray] = field(default_factory=list)
    act_source: str = ""


def _f(value: object) -> float:
    try:
        return float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        return math.nan


def extract_series(log: str | Path) -> LogSeries:
    """Pull the plotted series out of ``log`` in one pass."""
    s = LogSeries()
    wanted = TELEMETRY_CHANNELS + STEP_CHANNELS + ACTIVITY_CHANNELS + EVIDENCE_CHANNELS
    activity: list[tuple[float, np.ndarray]] = []
    evidence: list[tuple[float, np.ndarray]] = []
    prev_phase = "no_evidence"
    for record in read_log(log, channels=wanted):
        if s.t0_s is None:
            s.t0_s = record.t_s
        t = record.t_s - s.t0_s
        msg = record.message
        if record.channel in TELEMETRY_CHANNELS:
            pos = msg.get("position_ned_m")
            if isinstance(pos, list) and len(pos) == 3:
                n, e, alt = _f(pos[0]), _f(pos[1]), -_f(pos[2])
            else:
                n, e = _f(msg.get("north_m")), _f(msg.get("east_m"))
                alt = _f(msg.get("relative_altitude_m"))
            s.tel_t_s.append(t)
            s.north_m.append(n)
            s.east_m.append(e)
            s.alt_m.append(alt)
            s.yaw_deg.append(_f(msg.get("yaw_deg")))
        elif record.channel in STEP_CHANNELS:
            s.step_t_s.append(t)
            s.eigen_re.append(_f(msg.get("eigenvalue_re", msg.get("eigenvalue_real"))))
            d = msg.get("direction_body")
            az = math.degrees(math.atan2(_f(d[1]), _f(d[0]))) if isinstance(d, list) else math.nan
            s.cmd_azimuth_deg.append(az)
            phase = str(msg.get("phase", prev_phase))
            if msg.get("committed_now") or (
                "committed_now" not in msg and phase == "committed" and prev_phase != phase
            ):
                s.commit_t_s.append(t)
            prev_phase = phase
        elif record.channel in ACTIVITY_CHANNELS or record.channel in EVIDENCE_CHANNELS:
            try:
                a = decode_array(msg)
            except Exception:  # a damaged map must not stop the report
                continue
            if a.ndim == 1:
                a = a[None, :]
            if a.ndim != 2:
                continue
            target = activity if record.channel in ACTIVITY_CHANNELS else evidence
            target.append((t, a.astype(np.float32).sum(axis=0)))
    chosen, s.act_source = (activity, "neural activity") if activity else (evidence, "evidence")
    if len(chosen) > MAX_HEATMAP_ROWS:
        step = math.ceil(len(chosen) / MAX_HEATMAP_ROWS)
        chosen = chosen[::step]
    widths = {p.shape[0] for _, p in chosen}
    if len(widths) == 1:
        s.act_t_s = [t for t, _ in chosen]
        s.act_profile = [p for _, p in chosen]
    return s


def write_report(log: str | Path, out_dir: str | Path) -> list[Path]:
    """Write the figures of ``log`` into ``out_dir`` (created); returns the files written."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    s = extract_series(log)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []

    def save(fig: object, name: str) -> None:
        path = out / name
        fig.savefig(path, dpi=110, bbox_inches="tight")  # type: ignore[attr-defined]
        plt.close(fig)  # type: ignore[arg-type]
        written.append(path)

    if s.tel_t_s:
        fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(10, 4.5))
        ax1.plot(s.east_m, s.north_m, "-", lw=1.5)
        ax1.plot(s.east_m[:1], s.north_m[:1], "go", label="start")
        ax1.plot(s.east_m[-1:], s.north_m[-1:], "rs", label="end")
        ax1.set(xlabel="east (m)", ylabel="north (m)", title="trajectory (NED, top view)")
        ax1.set_aspect("equal", adjustable="datalim")
        ax1.legend(loc="best")
        ax1.grid(alpha=0.3)
        ax2.plot(s.tel_t_s, s.alt_m)
        ax2.set(xlabel="time (s)", ylabel="altitude (m)", title="altitude")
        ax2.grid(alpha=0.3)
        save(fig, "trajectory.png")
    if s.act_profile:
        fig, ax = plt.subplots(figsize=(9, 4.5))
        heat = np.stack(s.act_profile)
        extent = (0, heat.shape[1], s.act_t_s[-1], s.act_t_s[0])
        im = ax.imshow(heat, aspect="auto", extent=extent, cmap="magma", interpolation="nearest")
        fig.colorbar(im, ax=ax, label=f"column sum of {s.act_source}")
        for t in s.commit_t_s:
            ax.axhline(t, color="cyan", lw=0.8, ls="--")
        ax.set(xlabel="image column (left to right)", ylabel="time (s)",
               title=f"{s.act_source} over time (dashed: commitments)")
        save(fig, "activity.png")
    if s.step_t_s:
        fig, ax = plt.subplots(figsize=(9, 3.5))
        ax.plot(s.step_t_s, s.eigen_re, lw=1.2)
        ax.axhline(0.0, color="k", lw=0.6)
        for t in s.commit_t_s:
            ax.axvline(t, color="r", lw=0.8, ls="--")
        ax.set(xlabel="time (s)", ylabel="Re(lambda) (1/model time)",
               title="dominant tangent eigenvalue (dashed: commitments)")
        ax.grid(alpha=0.3)
        save(fig, "eigenvalue.png")
    if s.step_t_s or s.tel_t_s:
        fig, ax = plt.subplots(figsize=(9, 3.5))
        if s.tel_t_s:
            ax.plot(s.tel_t_s, s.yaw_deg, label="vehicle yaw (deg from north)")
        if s.step_t_s:
            ax.plot(s.step_t_s, s.cmd_azimuth_deg, label="commanded direction (deg off nose)")
        for t in s.commit_t_s:
            ax.axvline(t, color="r", lw=0.8, ls="--")
        ax.set(xlabel="time (s)", ylabel="deg", title="heading")
        ax.legend(loc="best")
        ax.grid(alpha=0.3)
        save(fig, "heading.png")
    return written
