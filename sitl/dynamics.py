"""Multirotor point-mass dynamics with first-order velocity and yaw-rate response.

The autopilot's controllers (position hold, landing, offboard tracking) produce a *demand*: a
desired velocity in NED and a desired yaw rate. This module turns a demand into motion the way a
well-tuned multirotor does, to first order:

- the ground velocity follows the demand with time constant ``velocity_tau_s``, its rate of change
  limited to ``max_accel_m_s2`` (horizontal) and ``max_accel_vertical_m_s2``;
- demands are clipped to ``max_speed_horizontal_m_s``, ``max_climb_m_s``, ``max_descent_m_s`` and
  ``max_yaw_rate_deg_s``;
- the yaw rate follows its demand with time constant ``yaw_rate_tau_s``;
- wind is rejected imperfectly: a fraction ``wind_coupling`` of the wind velocity leaks into the
  ground velocity; gusts are white noise of standard deviation ``velocity_noise_m_s`` per axis,
  low-passed by the same velocity response, drawn from an explicit ``numpy.random.Generator``;
- the ground is the plane ``down = ground_down_m``: the vehicle never goes below it, and on it the
  horizontal velocity is zero (skids on the ground, no sliding);
- pitch and roll are the tilt a multirotor needs for the current horizontal acceleration
  (``atan(a / g)``, nose down when accelerating forward), for the camera.

Frames: world NED (metres), body FRD; yaw in degrees clockwise from north, wrapped to
(-180, 180]. Integration is explicit Euler at a fixed step (``step_s``), deterministic for a
given seed and demand sequence.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from sitl.pose import Pose

GRAVITY_M_S2 = 9.80665


@dataclass(frozen=True)
class DynamicsParams:
    """Response and limits of the simulated multirotor (SI units, degrees for yaw)."""

    velocity_tau_s: float = 0.35
    yaw_rate_tau_s: float = 0.15
    max_accel_m_s2: float = 4.0
    max_accel_vertical_m_s2: float = 3.0
    max_speed_horizontal_m_s: float = 12.0
    max_climb_m_s: float = 3.0
    max_descent_m_s: float = 1.5
    max_yaw_rate_deg_s: float = 90.0
    wind_coupling: float = 0.1
    ground_down_m: float = 0.0
    landed_speed_m_s: float = 0.2

    def __post_init__(self) -> None:
        for name in (
            "velocity_tau_s",
            "yaw_rate_tau_s",
            "max_accel_m_s2",
            "max_accel_vertical_m_s2",
            "max_speed_horizontal_m_s",
            "max_climb_m_s",
            "max_descent_m_s",
            "max_yaw_rate_deg_s",
        ):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"DynamicsParams.{name} must be a positive number, got {value!r}")
        if not 0.0 <= self.wind_coupling <= 1.0:
            raise ValueError(
                f"DynamicsParams.wind_coupling must be in [0, 1], got {self.wind_coupling!r}"
            )


@dataclass(frozen=True)
class VehicleState:
    """Kinematic state. ``position_ned_m``/``velocity_ned_m_s``/``accel_ned_m_s2``: shape (3,)."""

    position_ned_m: np.ndarray
    velocity_ned_m_s: np.ndarray
    accel_ned_m_s2: np.ndarray
    yaw_deg: float
    yaw_rate_deg_s: float
    on_ground: bool

    @staticmethod
    def at_rest(
        position_ned_m: tuple[float, float, float], yaw_deg: float, ground_down_m: float = 0.0
    ) -> VehicleState:
        """A vehicle at rest at ``position_ned_m`` (clamped to the ground), facing ``yaw_deg``."""
        pos = np.array(position_ned_m, dtype=float)
        if pos.shape != (3,) or not np.all(np.isfinite(pos)):
            raise ValueError(f"position_ned_m must be 3 finite numbers, got {position_ned_m!r}")
        pos[2] = min(pos[2], ground_down_m)
        return VehicleState(
            position_ned_m=pos,
            velocity_ned_m_s=np.zeros(3),
            accel_ned_m_s2=np.zeros(3),
            yaw_deg=wrap_deg(yaw_deg),
            yaw_rate_deg_s=0.0,
            on_ground=bool(pos[2] >= ground_down_m),
        )


@dataclass(frozen=True)
class Demand:
    """What the autopilot's controllers ask for: velocity NED (m/s, shape (3,)) and yaw rate."""

    velocity_ned_m_s: np.ndarray
    yaw_rate_deg_s: float


def wrap_deg(angle_deg: float) -> float:
    """Wrap an angle to (-180, 180] degrees."""
    wrapped = math.fmod(angle_deg + 180.0, 360.0)
    if wrapped <= 0.0:
        wrapped += 360.0
    return wrapped - 180.0


def body_to_ned(
    forward_m_s: float, right_m_s: float, down_m_s: float, yaw_deg: float
) -> np.ndarray:
    """Rotate a yaw-only (level) body FRD vector into NED. Returns shape (3,)."""
    c, s = math.cos(math.radians(yaw_deg)), math.sin(math.radians(yaw_deg))
    return np.array([c * forward_m_s - s * right_m_s, s * forward_m_s + c * right_m_s, down_m_s])


def clip_demand(demand: Demand, params: DynamicsParams) -> Demand:
    """Clip a demand to the speed and yaw-rate limits (horizontal direction preserved)."""
    v = np.array(demand.velocity_ned_m_s, dtype=float)
    if v.shape != (3,) or not np.all(np.isfinite(v)):
        v = np.zeros(3)
    h = math.hypot(v[0], v[1])
    if h > params.max_speed_horizontal_m_s:
        v[:2] *= params.max_speed_horizontal_m_s / h
    v[2] = min(max(v[2], -params.max_climb_m_s), params.max_descent_m_s)
    r = demand.yaw_rate_deg_s if math.isfinite(demand.yaw_rate_deg_s) else 0.0
    r = min(max(r, -params.max_yaw_rate_deg_s), params.max_yaw_rate_deg_s)
    return Demand(v, r)


def step(
    state: VehicleState,
    demand: Demand,
    dt_s: float,
    params: DynamicsParams,
    wind_ned_m_s: np.ndarray,
    gust_ned_m_s: np.ndarray,
) -> VehicleState:
    """Advance the state by ``dt_s`` under ``demand``.

    ``wind_ned_m_s``: steady wind, shape (3,). ``gust_ned_m_s``: this step's gust sample, shape (3,)
    (zeros for a noise-free run; draw it with :func:`gust_sample`). Pure: returns a new state.
    """
    d = clip_demand(demand, params)
    if state.on_ground and d.velocity_ned_m_s[2] >= 0.0:
        # Resting on the ground: only a climb demand moves it (no sliding, no yawing).
        return VehicleState(
            state.position_ned_m, np.zeros(3), np.zeros(3), state.yaw_deg, 0.0, True
        )
    target = d.velocity_ned_m_s + params.wind_coupling * wind_ned_m_s + gust_ned_m_s
    v = state.velocity_ned_m_s
    accel = (target - v) / params.velocity_tau_s
    ah = math.hypot(accel[0], accel[1])
    if ah > params.max_accel_m_s2:
        accel[:2] *= params.max_accel_m_s2 / ah
    accel[2] = min(max(accel[2], -params.max_accel_vertical_m_s2), params.max_accel_vertical_m_s2)
    v_new = v + accel * dt_s
    p_new = state.position_ned_m + v_new * dt_s

    on_ground = False
    if p_new[2] >= params.ground_down_m:
        # Touching the ground: no descent and no sliding. A climb demand lifts off on the next
        # step (its upward velocity then keeps the position above the ground).
        p_new[2] = params.ground_down_m
        v_new = np.zeros(3)
        accel = np.zeros(3)
        on_ground = True

    rate = state.yaw_rate_deg_s + (d.yaw_rate_deg_s - state.yaw_rate_deg_s) * min(
        1.0, dt_s / params.yaw_rate_tau_s
    )
    if on_ground:
        rate = 0.0
    yaw = wrap_deg(state.yaw_deg + rate * dt_s)
    return VehicleState(
        position_ned_m=p_new,
        velocity_ned_m_s=v_new,
        accel_ned_m_s2=accel,
        yaw_deg=yaw,
        yaw_rate_deg_s=rate,
        on_ground=on_ground,
    )


def gust_sample(rng: np.random.Generator, velocity_noise_m_s: float) -> np.ndarray:
    """One gust sample, shape (3,), N(0, velocity_noise_m_s^2) per axis (vertical halved)."""
    if velocity_noise_m_s <= 0.0:
        return np.zeros(3)
    return rng.normal(0.0, velocity_noise_m_s, size=3) * np.array([1.0, 1.0, 0.5])


def tilt_deg(state: VehicleState) -> tuple[float, float]:
    """(pitch_deg, roll_deg) a multirotor needs for its horizontal acceleration.

    Accelerating forward pitches the nose down (negative pitch); accelerating right rolls right
    (positive roll). On the ground both are zero.
    """
    if state.on_ground:
        return 0.0, 0.0
    c, s = math.cos(math.radians(state.yaw_deg)), math.sin(math.radians(state.yaw_deg))
    a_n, a_e = state.accel_ned_m_s2[0], state.accel_ned_m_s2[1]
    a_forward = c * a_n + s * a_e
    a_right = -s * a_n + c * a_e
    pitch = -math.degrees(math.atan2(a_forward, GRAVITY_M_S2))
    roll = math.degrees(math.atan2(a_right, GRAVITY_M_S2))
    return pitch, roll


def pose_of(state: VehicleState) -> Pose:
    """The camera-facing pose of a state (tilt from acceleration)."""
    pitch, roll = tilt_deg(state)
    p = state.position_ned_m
    return Pose((float(p[0]), float(p[1]), float(p[2])), state.yaw_deg, pitch, roll)


def is_landed(state: VehicleState, params: DynamicsParams) -> bool:
    """On the ground and (near) still."""
    return (
        state.on_ground and float(np.linalg.norm(state.velocity_ned_m_s)) < params.landed_speed_m_s
    )


__all__ = [
    "GRAVITY_M_S2",
    "Demand",
    "DynamicsParams",
    "VehicleState",
    "body_to_ned",
    "clip_demand",
    "gust_sample",
    "is_landed",
    "pose_of",
    "step",
    "tilt_deg",
    "wrap_deg",
]
