"""The world of a run: where every target is at a given scenario time.

Static targets stay at ``position_ned_m``; moving targets add the offset of their scripted
trajectory (a shape-preserving cubic Hermite spline through waypoints, or a circle), so their
motion is smooth (continuous position and velocity, bounded acceleration, no overshoot between
waypoints, at rest before the first and after the last) and deterministic.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.interpolate import CubicHermiteSpline, PchipInterpolator

from sitl.scenario import BackgroundSpec, Scenario, ScenarioError, TargetSpec, TrajectorySpec

__all__ = ["TargetState", "World"]


@dataclass(frozen=True)
class TargetState:
    """A target at one instant. ``position_ned_m`` is its centre; ``velocity_ned_m_s`` its
    velocity; spheres have ``radius_m``, boxes ``size_m`` (extents north, east, down);
    ``color_rgb`` 0-255."""

    id: str
    shape: str
    position_ned_m: tuple[float, float, float]
    velocity_ned_m_s: tuple[float, float, float]
    color_rgb: tuple[int, int, int]
    radius_m: float | None
    size_m: tuple[float, float, float] | None
    reach_radius_m: float


class _Path:
    """Offset (m, NED) and velocity (m/s, NED) of one trajectory as functions of time (s)."""

    def __init__(self, spec: TrajectorySpec | None) -> None:
        self._spec = spec
        self._spline: CubicHermiteSpline | None = None
        if spec is not None and spec.kind == "waypoints":
            if spec.waypoints is None:
                raise RuntimeError("__init__: expected spec.waypoints is not None")
            t = np.array([w.t_s for w in spec.waypoints])
            p = np.array([w.offset_ned_m for w in spec.waypoints], dtype=float)
            slopes = PchipInterpolator(t, p, axis=0).derivative()(t)
            slopes[0] = slopes[-1] = 0.0  # start and stop at rest
            for i, w in enumerate(spec.waypoints):
                if w.velocity_ned_m_s is not None:
                    slopes[i] = w.velocity_ned_m_s
            self._spline = CubicHermiteSpline(t, p, slopes, axis=0)
            self._t0, self._t1 = float(t[0]), float(t[-1])

    def at(self, t_s: float) -> tuple[np.ndarray, np.ndarray]:
        spec = self._spec
        if spec is None:
            return np.zeros(3), np.zeros(3)
        if self._spline is not None:
            tc = min(max(t_s, self._t0), self._t1)
            vel = self._spline(tc, 1) if self._t0 < t_s < self._t1 else np.zeros(3)
            return np.asarray(self._spline(tc), dtype=float), np.asarray(vel, dtype=float)
        if spec.radius_m is None or spec.period_s is None:
            raise RuntimeError(
                "at: expected spec.radius_m is not None and spec.period_s is not None"
            )
        sign = 1.0 if spec.clockwise else -1.0
        omega = sign * 2.0 * math.pi / spec.period_s
        ang = math.radians(spec.phase_deg) + omega * t_s
        c = np.asarray(spec.center_offset_ned_m, dtype=float)
        r = spec.radius_m
        pos = c + np.array([r * math.cos(ang), r * math.sin(ang), 0.0])
        vel = np.array([-r * omega * math.sin(ang), r * omega * math.cos(ang), 0.0])
        return pos, vel


class World:
    """The targets of a scenario over time.

    ``mark_reached(id, t_s)`` records that the run reached a target; targets with
    ``vanish_on_reach`` are left out of ``targets_at`` from that time on.
    """

    def __init__(self, scenario: Scenario) -> None:
        self.scenario = scenario
        self._specs: tuple[TargetSpec, ...] = scenario.targets
        self._paths = tuple(_Path(t.trajectory) for t in scenario.targets)
        self._reached_at_s: dict[str, float] = {}

    @property
    def background(self) -> BackgroundSpec:
        return self.scenario.background

    @property
    def target_ids(self) -> tuple[str, ...]:
        return tuple(t.id for t in self._specs)

    def mark_reached(self, target_id: str, t_s: float) -> None:
        """Record that the vehicle reached ``target_id`` at scenario time ``t_s`` (first wins)."""
        if target_id not in self.target_ids:
            raise ScenarioError(
                f"unknown target id {target_id!r}; allowed: {list(self.target_ids)}"
            )
        self._reached_at_s.setdefault(target_id, float(t_s))

    def targets_at(self, t_s: float) -> tuple[TargetState, ...]:
        """Every target present at scenario time ``t_s`` (s), in scenario order."""
        out = []
        for spec, path in zip(self._specs, self._paths, strict=True):
            reached = self._reached_at_s.get(spec.id)
            if spec.vanish_on_reach and reached is not None and t_s >= reached:
                continue
            offset, vel = path.at(t_s)
            pos = np.asarray(spec.position_ned_m, dtype=float) + offset
            out.append(
                TargetState(
                    id=spec.id,
                    shape=spec.shape,
                    position_ned_m=(float(pos[0]), float(pos[1]), float(pos[2])),
                    velocity_ned_m_s=(float(vel[0]), float(vel[1]), float(vel[2])),
                    color_rgb=spec.color_rgb,
                    radius_m=spec.radius_m,
                    size_m=spec.size_m,
                    reach_radius_m=float(spec.reach_radius_m or spec.bounding_radius_m + 0.5),
                )
            )
        return tuple(out)
