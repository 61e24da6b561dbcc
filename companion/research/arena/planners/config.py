"""Frozen, validated configuration of every benchmark planner (documented defaults).

Kept apart from the planners so the registry can be imported without their dependencies.
"""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field


class NDConfig(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")

    a: float = Field(2.0, gt=0.0)
    alpha: float = Field(6.0, gt=0.0)
    v0_m_s: float = Field(1.0, gt=0.0)
    neural_dt: float = Field(0.1, gt=0.0, le=1.0)  # model time units per neural step
    substeps: int = Field(1, ge=1)  # neural steps per environment step
    noise_sigma: float = Field(0.01, ge=0.0)


class PFConfig(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")

    gain_1_s: float = Field(0.5, gt=0.0)
    v_max_m_s: float = Field(1.0, gt=0.0)


class MPCConfig(BaseModel):
    """Weights and solver settings. ``horizon`` None means the paper's 10 (K = 2) / 15 (K >= 3)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    horizon: int | None = Field(None, ge=1)
    dt_s: float = Field(0.1, gt=0.0)
    w_goal: float = Field(1.0, gt=0.0)  # w_i, the same for every goal
    w_u: float = Field(0.1, ge=0.0)
    w_t: float = Field(10.0, ge=0.0)
    tau_m2: float = Field(1.0, gt=0.0)  # soft-min temperature (squared metres), MPC2 only
    a_max_m_s2: float = Field(2.0, gt=0.0)
    v_max_m_s: float = Field(1.0, gt=0.0)
    max_iter: int = Field(100, ge=1)
    ftol: float = Field(1e-6, gt=0.0)

    def horizon_for(self, n_goals: int) -> int:
        if self.horizon is not None:
            return self.horizon
        return 10 if n_goals <= 2 else 15


class RLConfig(BaseModel):
    """RL policy inference. ``weights_path`` None means the committed ``weights/rl_policy.npz``.

    ``order``: ``random`` draws one observation order of the goals per run from the planner's
    generator (the paper colours its RL trajectories by that order); ``fixed`` keeps layout order.
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    weights_path: str | None = None
    order: Literal["random", "fixed"] = "random"
