"""2-D multi-goal point-mass environment (paper Supplementary Sec. 1 and 1.3).

State ``z = [x, vx, y, vy]`` (m, m/s, m, m/s) in a world frame whose origin is the start.
Dynamics: the paper's discrete double integrator ``z[k+1] = A z[k] + B u[k] + w[k]`` with
``u`` the acceleration (m/s^2, clipped to ``a_max_m_s2`` per axis) and ``w ~ N(0, sigma^2 I4)``
additive state noise drawn every step. A run succeeds when the position is within
``reach_radius_m`` of a goal; after ``max_steps`` steps without success it counts as trapped.

Planners that command a velocity (ND, potential field) go through a first-order velocity
tracker, the "low-level controller" of the paper: ``u = clip((v_cmd - v) / tau_track_s)``.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from companion.errors import InputError


class CommandKind(enum.Enum):
    """What a planner's command vector means."""

    ACCELERATION = "acceleration"  # world-frame acceleration, m/s^2
    VELOCITY = "velocity"  # world-frame velocity setpoint, m/s (tracked by the env)


@dataclass(frozen=True, slots=True)
class Command:
    """A planner's output for one step: ``value`` is a (2,) world-frame vector of ``kind``."""

    kind: CommandKind
    value: np.ndarray

    @classmethod
    def acceleration(cls, accel_m_s2: np.ndarray) -> Command:
        return cls(CommandKind.ACCELERATION, np.asarray(accel_m_s2, dtype=float).reshape(2))

    @classmethod
    def velocity(cls, velocity_m_s: np.ndarray) -> Command:
        return cls(CommandKind.VELOCITY, np.asarray(velocity_m_s, dtype=float).reshape(2))


class EnvConfig(BaseModel):
    """Environment constants. The paper gives sigma 0.01 and the 0.5 m radius; the rest is ours."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    dt_s: float = Field(0.1, gt=0.0)
    noise_sigma: float = Field(0.01, ge=0.0)
    reach_radius_m: float = Field(0.5, gt=0.0)
    max_steps: int = Field(600, ge=1)
    a_max_m_s2: float = Field(2.0, gt=0.0)
    v_max_m_s: float = Field(1.0, gt=0.0)
    tau_track_s: float = Field(0.2, gt=0.0)


def double_integrator(dt_s: float) -> tuple[np.ndarray, np.ndarray]:
    """The paper's ``A`` (4 x 4) and ``B`` (4 x 2) for ``z = [x, vx, y, vy]``, ``u = [ax, ay]``."""
    a = np.array(
        [[1.0, dt_s, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, dt_s], [0.0, 0.0, 0.0, 1.0]]
    )
    b = np.array([[0.0, 0.0], [dt_s, 0.0], [0.0, 0.0], [0.0, dt_s]])
    return a, b


def position_m(z: np.ndarray) -> np.ndarray:
    """(2,) position ``[x, y]`` of a state ``z = [x, vx, y, vy]``."""
    return np.array([z[0], z[2]])


def velocity_m_s(z: np.ndarray) -> np.ndarray:
    """(2,) velocity ``[vx, vy]`` of a state ``z = [x, vx, y, vy]``."""
    return np.array([z[1], z[3]])


@dataclass(frozen=True, slots=True)
class Observation:
    """What a planner sees: full state and every goal (global map, as in the paper)."""

    z: np.ndarray  # (4,) [x m, vx m/s, y m, vy m/s]
    goals_m: np.ndarray  # (K, 2) goal positions, layout order
    step: int
    dt_s: float


class PointMassEnv:
    """One episode of the benchmark. ``rng`` draws the state noise (explicit, seeded)."""

    def __init__(self, goals_m: np.ndarray, config: EnvConfig, rng: np.random.Generator) -> None:
        goals = np.asarray(goals_m, dtype=float)
        if goals.ndim != 2 or goals.shape[1] != 2 or goals.shape[0] < 1:
            raise InputError(f"goals_m must have shape (K, 2) with K >= 1, got {goals.shape}")
        if not np.all(np.isfinite(goals)):
            raise InputError("goals_m must be finite")
        self.goals_m = goals
        self.config = config
        self._rng = rng
        self._a, self._b = double_integrator(config.dt_s)
        self.z = np.zeros(4)
        self.steps = 0
        self.reached: int | None = None

    def observe(self) -> Observation:
        return Observation(self.z.copy(), self.goals_m, self.steps, self.config.dt_s)

    def accel_for(self, command: Command) -> np.ndarray:
        """(2,) acceleration actually applied for ``command`` (tracker for velocity, then clip)."""
        value = np.asarray(command.value, dtype=float)
        if value.shape != (2,) or not np.all(np.isfinite(value)):
            raise InputError(f"command value must be a finite (2,) vector, got {value!r}")
        if command.kind is CommandKind.VELOCITY:
            accel = (value - velocity_m_s(self.z)) / self.config.tau_track_s
        else:
            accel = value
        return np.clip(accel, -self.config.a_max_m_s2, self.config.a_max_m_s2)

    def nearest_goal_in_reach(self) -> int | None:
        dist = np.linalg.norm(self.goals_m - position_m(self.z), axis=1)
        i = int(np.argmin(dist))
        return i if dist[i] <= self.config.reach_radius_m else None

    @property
    def done(self) -> bool:
        return self.reached is not None or self.steps >= self.config.max_steps

    def step(self, command: Command) -> None:
        """Advance one ``dt_s``: dynamics, then noise, then the success check."""
        if self.done:
            raise InputError("step() called on a finished episode")
        accel = self.accel_for(command)
        self.z = self._a @ self.z + self._b @ accel
        if self.config.noise_sigma > 0.0:
            self.z = self.z + self._rng.normal(0.0, self.config.noise_sigma, 4)
        self.steps += 1
        self.reached = self.nearest_goal_in_reach()
