"""The mission summary: what happened (from the SITL's truth) and what the service measured.

Outcomes come from the ground truth (targets reached, positions, flight time, failsafes); the
decision (its time and eigenvalue) comes from the service's flight log (``/decision/event``,
``committed``), or from its in-memory loop events when the log cannot be read; its position is
the truth's vehicle position at that wall time; ``decision_eigenvalue_peak`` is the largest
dominant eigenvalue the service's status showed in the 5 s before it (the instability the
commitment resolved). Latencies are the control loop's own numbers.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import BaseModel, ConfigDict

from companion.missions.truth import Truth

DECISION_CHANNEL = "/decision/event"


class DecisionGeometry(BaseModel):
    """Where the vehicle was relative to the targets when it committed.

    ``bearings_deg``: each target's bearing from the vehicle relative to its heading (right +);
    ``distances_m``: horizontal distance to each target; ``separation_deg``: the angle between
    the chosen target (the first reached) and the nearest other target in bearing, seen from
    the vehicle (None with fewer than two targets or no chosen target).
    """

    model_config = ConfigDict(frozen=True)

    bearings_deg: dict[str, float]
    distances_m: dict[str, float]
    separation_deg: float | None = None
    chosen: str | None = None


class MissionSummary(BaseModel):
    """One mission's outcome; :meth:`as_json` is what ``companion demo --json`` prints."""

    model_config = ConfigDict(frozen=True)

    scenario: str
    autopilot: str | None
    seed: int | None
    success: bool
    reached_target: str | None
    targets_reached: list[str]
    targets_wanted: int
    decision_time_s: float | None
    decision_position_m: list[float] | None
    decision_eigenvalue: float | None
    decision_eigenvalue_peak: float | None
    decision_before_arrival: bool | None
    decision_geometry: DecisionGeometry | None
    reversals: int = 0  # changes of mind after the commitment (``reversal`` decision events)
    flight_time_s: float | None
    mission_time_s: float | None
    loop_latency_ms: dict[str, float | None]
    capture_to_setpoint_ms: dict[str, float | None]
    failsafes: list[str]
    log_path: str | None
    truth_path: str
    report_paths: list[str]
    failure: str | None
    #: Why the flight recorder stopped during the mission (e.g. a full disk), or None.
    recorder_error: str | None = None

    def as_json(self) -> dict[str, Any]:
        return self.model_dump(mode="json")


def _finite_or_none(value: Any) -> float | None:
    try:
        v = float(value)
    except (TypeError, ValueError):
        return None
    return v if math.isfinite(v) else None


def decisions_from_log(
    log_path: Path | None, event: str = "committed"
) -> list[tuple[float, float | None]]:
    """``(wall time, eigenvalue)`` of every ``event`` decision event (default ``committed``;
    ``reversal``: a change of mind after a commitment) in a flight log."""
    if log_path is None or not Path(log_path).exists():
        return []
    from companion.recorder import read_log

    out: list[tuple[float, float | None]] = []
    try:
        for record in read_log(log_path, channels=[DECISION_CHANNEL]):
            msg = record.message
            if msg.get("event") != event:
                continue
            eig = next(
                (msg[k] for k in ("eigenvalue_re", "eigenvalue_real", "eigenvalue") if k in msg),
                None,
            )
            out.append((float(record.t_s), _finite_or_none(eig)))
    except Exception:  # a damaged log must not hide the outcome
        return out
    return out


def _wrap_deg(angle_deg: float) -> float:
    return (angle_deg + 180.0) % 360.0 - 180.0


def decision_geometry(
    truth: Truth, wall_time_s: float, chosen: str | None
) -> DecisionGeometry | None:
    """The geometry of the decision at ``wall_time_s`` (None without states or targets)."""
    position = truth.position_at(wall_time_s)
    state = truth.state_at(wall_time_s)
    targets = truth.targets_at(wall_time_s)
    if position is None or state is None or not targets:
        return None
    yaw_deg = float(state.get("yaw_deg") or 0.0)
    bearings: dict[str, float] = {}
    distances: dict[str, float] = {}
    for tid, pos in targets.items():
        d = pos[:2] - position[:2]
        distances[tid] = round(float(np.hypot(d[0], d[1])), 3)
        bearings[tid] = round(_wrap_deg(math.degrees(math.atan2(d[1], d[0])) - yaw_deg), 2)
    separation = None
    if chosen in bearings and len(bearings) >= 2:
        separation = round(
            min(abs(_wrap_deg(bearings[chosen] - b)) for t, b in bearings.items() if t != chosen),
            2,
        )
    return DecisionGeometry(
        bearings_deg=bearings, distances_m=distances, separation_deg=separation, chosen=chosen
    )


def summarise(
    *,
    spec_scenario: str,
    autopilot: str | None,
    seed: int | None,
    truth: Truth,
    targets_to_reach: int,
    mission_start_wall_s: float | None,
    mission_end_wall_s: float | None,
    loop_events: Sequence[tuple[float, str]],
    samples: Sequence[tuple[float, dict[str, Any]]],
    latency_ms: dict[str, float | None],
    log_path: Path | None,
    truth_path: Path,
    report_paths: Sequence[Path] = (),
    failure: str | None = None,
) -> MissionSummary:
    """Build the summary (see the module docstring)."""
    reached = truth.reached()
    reached_ids = [r.target_id for r in reached]
    start = mission_start_wall_s
    # the first commitment after the mission started
    decisions = decisions_from_log(log_path)
    if not decisions:
        decisions = [(t, None) for t, name in loop_events if name == "committed"]
    if start is not None:
        decisions = [d for d in decisions if d[0] >= start - 1.0]
    decision_wall, eigenvalue = decisions[0] if decisions else (None, None)
    reversal_times = [t for t, _ in decisions_from_log(log_path, "reversal")] or [
        t for t, name in loop_events if name == "reversal"
    ]
    if start is not None:
        reversal_times = [t for t in reversal_times if t >= start - 1.0]
    if decision_wall is not None and eigenvalue is None:
        after = [s for t, s in samples if t >= decision_wall]
        if after:
            eigenvalue = _finite_or_none((after[0].get("loop") or {}).get("eigenvalue"))
    peak = None
    if decision_wall is not None:
        window = [
            _finite_or_none((s.get("loop") or {}).get("eigenvalue"))
            for t, s in samples
            if decision_wall - 5.0 <= t <= decision_wall + 0.2
        ]
        finite = [v for v in window if v is not None]
        peak = max(finite) if finite else None
    decision_position = None
    geometry = None
    before_arrival = None
    if decision_wall is not None:
        pos = truth.position_at(decision_wall)
        decision_position = None if pos is None else [round(float(x), 3) for x in pos]
        geometry = decision_geometry(truth, decision_wall, reached_ids[0] if reached else None)
        if reached:
            before_arrival = decision_wall < reached[0].wall_time_s
    enough = len(set(reached_ids)) >= targets_to_reach
    success = failure is None and enough
    if not enough and failure is None:
        failure = f"{len(set(reached_ids))} of {targets_to_reach} target(s) reached"
    mission_time = (
        None
        if start is None
        else (mission_end_wall_s or (reached[-1].wall_time_s if reached else start)) - start
    )
    return MissionSummary(
        scenario=spec_scenario,
        autopilot=autopilot,
        seed=seed,
        success=success,
        reached_target=reached_ids[0] if reached_ids else None,
        targets_reached=reached_ids,
        targets_wanted=targets_to_reach,
        decision_time_s=None
        if decision_wall is None or start is None
        else round(decision_wall - start, 3),
        decision_position_m=decision_position,
        decision_eigenvalue=eigenvalue,
        decision_eigenvalue_peak=peak,
        decision_before_arrival=before_arrival,
        decision_geometry=geometry,
        reversals=len(reversal_times),
        flight_time_s=None if (ft := truth.flight_time_s()) is None else round(ft, 2),
        mission_time_s=None if mission_time is None else round(mission_time, 2),
        loop_latency_ms={
            "p50": latency_ms.get("loop_p50"),
            "p99": latency_ms.get("loop_p99"),
            "mean": latency_ms.get("loop_mean"),
        },
        capture_to_setpoint_ms={
            "p50": latency_ms.get("capture_to_setpoint_p50"),
            "p99": latency_ms.get("capture_to_setpoint_p99"),
        },
        failsafes=[f"{f.get('kind')}->{f.get('action')}" for f in truth.failsafes()],
        log_path=None if log_path is None else str(log_path),
        truth_path=str(truth_path),
        report_paths=[str(p) for p in report_paths],
        failure=failure,
        recorder_error=next(
            (err for _t, s in samples if (err := (s.get("recorder") or {}).get("error"))), None
        ),
    )
