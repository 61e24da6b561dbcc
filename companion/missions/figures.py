"""Figures of one mission: the flight log's report (``companion report``) and a truth figure.

:func:`write_figures` writes the recorder's report PNGs (trajectory, activity, eigenvalue,
heading; from :mod:`companion.recorder.report`, when available) and ``mission.png``: the true
trajectory seen from above with the targets (and their paths), the decision point and the
targets reached, and the dominant eigenvalue and the distance to each target over mission time.
"""

from __future__ import annotations

import importlib
import logging
import math
from pathlib import Path
from typing import Any

import numpy as np

from companion.missions.truth import Truth

log = logging.getLogger(__name__)


def recorder_report(log_path: Path | None, out_dir: Path) -> list[Path]:
    """``companion report``'s PNGs for a flight log ([] when the log or the module is missing)."""
    if log_path is None or not Path(log_path).exists():
        return []
    try:
        report = importlib.import_module("companion.recorder.report")
    except ImportError:
        return []
    try:
        return [Path(p) for p in report.write_report(log_path, out_dir)]
    except Exception as exc:  # the report is a by-product: never fail the mission for it
        log.warning("companion report failed on %s: %s", log_path, exc)
        return []


def mission_figure(
    truth: Truth,
    out_path: Path,
    *,
    title: str,
    mission_start_wall_s: float | None,
    decision_wall_s: float | None,
    samples: list[tuple[float, dict[str, Any]]],
) -> Path | None:
    """Write ``out_path`` (PNG); None when the truth holds no states."""
    if not truth.states:
        return None
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    t0 = mission_start_wall_s if mission_start_wall_s is not None else truth.state_wall_s[0]
    pos = truth.positions_ned_m
    fig, (ax, ax_e) = plt.subplots(1, 2, figsize=(11, 5), gridspec_kw={"width_ratios": [1, 1.2]})
    ax.plot(pos[:, 1], pos[:, 0], "-", color="tab:blue", lw=1.5, label="vehicle (truth)")
    ax.plot(pos[0, 1], pos[0, 0], "ks", ms=6, label="start")
    tracks: dict[str, list[np.ndarray]] = {}
    for r in truth.events("targets"):
        for tg in r["targets"]:
            tracks.setdefault(str(tg["id"]), []).append(np.asarray(tg["position_ned_m"]))
    reached = {r.target_id: r for r in truth.reached()}
    for tid, pts in tracks.items():
        arr = np.array(pts)
        moving = float(np.ptp(arr[:, :2], axis=0).max()) > 0.2
        if moving:
            ax.plot(arr[:, 1], arr[:, 0], ":", color="tab:green", lw=1)
        colour = "tab:red" if tid in reached else "tab:green"
        ax.plot(arr[-1 if moving else 0, 1], arr[-1 if moving else 0, 0], "o", color=colour, ms=9)
        ax.annotate(tid, (arr[0, 1], arr[0, 0]), textcoords="offset points", xytext=(6, 6))
    if decision_wall_s is not None:
        p = truth.position_at(decision_wall_s)
        if p is not None:
            ax.plot(p[1], p[0], "*", color="tab:orange", ms=14, label="decision")
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    ax.set_title("trajectory (red: reached)")

    t_rel = truth.state_wall_s - t0
    for tid in tracks:
        d = []
        for w, p in zip(truth.state_wall_s, pos, strict=True):
            tp = truth.targets_at(float(w)).get(tid)
            d.append(math.nan if tp is None else float(np.linalg.norm(tp - p)))
        ax_e.plot(t_rel, d, lw=1, label=f"distance to {tid}")
    ax_e.set_xlabel("mission time (s)")
    ax_e.set_ylabel("distance (m)")
    ax_e.grid(alpha=0.3)
    ax_e.set_xlim(left=min(0.0, float(t_rel[0])))
    eig = [(t - t0, (s.get("loop") or {}).get("eigenvalue")) for t, s in samples]
    eig = [(t, e) for t, e in eig if e is not None]
    if eig:
        ax2 = ax_e.twinx()
        te, ev = zip(*eig, strict=True)
        ax2.plot(te, ev, color="black", lw=1, label="dominant eigenvalue")
        ax2.axhline(0.0, color="grey", lw=0.5)
        ax2.set_ylabel("dominant eigenvalue (1/s)")
    if decision_wall_s is not None:
        ax_e.axvline(decision_wall_s - t0, color="tab:orange", ls="--", label="decision")
    for hit in reached.values():
        ax_e.axvline(hit.wall_time_s - t0, color="tab:red", ls=":", lw=1)
    ax_e.legend(loc="upper right", fontsize=8)
    ax_e.set_title("distances and eigenvalue")
    fig.suptitle(title)
    fig.tight_layout()
    out_path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out_path, dpi=110)
    plt.close(fig)
    return out_path


def write_figures(flight: Any, out_dir: Path) -> list[Path]:
    """The recorder report and ``mission.png`` of a finished :class:`Flight`."""
    out_dir = Path(out_dir)
    paths = recorder_report(flight.log_path, out_dir)
    truth = flight.truth()
    commits = flight.event_times("committed") if flight.svc is not None else []
    start = flight.t_mission_start_s
    commits = [t for t in commits if start is None or t >= start - 1.0]
    try:
        figure = mission_figure(
            truth,
            out_dir / "mission.png",
            title=f"{flight.spec.scenario} (seed {flight.spec.seed})",
            mission_start_wall_s=start,
            decision_wall_s=commits[0] if commits else None,
            samples=flight.samples,
        )
    except Exception as exc:
        log.warning("mission figure failed: %s", exc)
        figure = None
    if figure is not None:
        paths.append(figure)
    return paths
