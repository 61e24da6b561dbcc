"""Registry of benchmark planners: ``nd``, ``pf``, ``mpc1``, ``mpc2``, ``rl``.

Planner modules are imported on demand, so a missing optional piece (for example the RL weights)
only matters when that planner is asked for.
"""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict, Field

from companion.errors import ConfigError
from companion.research.arena.planners.base import Planner
from companion.research.arena.planners.config import MPCConfig, NDConfig, PFConfig, RLConfig

PLANNER_NAMES: tuple[str, ...] = ("nd", "pf", "mpc1", "mpc2", "rl")


class PlannerConfigs(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")

    nd: NDConfig = Field(default_factory=NDConfig)
    pf: PFConfig = Field(default_factory=PFConfig)
    mpc: MPCConfig = Field(default_factory=MPCConfig)
    rl: RLConfig = Field(default_factory=RLConfig)


def make_planner(name: str, configs: PlannerConfigs | None = None) -> Planner:
    """A fresh planner called ``name``; :class:`ConfigError` naming the allowed ones otherwise."""
    cfg = configs or PlannerConfigs()
    if name == "nd":
        from companion.research.arena.planners.nd import NeuralDynamicsPlanner

        return NeuralDynamicsPlanner(cfg.nd)
    if name == "pf":
        from companion.research.arena.planners.pf import PotentialFieldPlanner

        return PotentialFieldPlanner(cfg.pf)
    if name == "mpc1":
        from companion.research.arena.planners.mpc import WeightedSumMPC

        return WeightedSumMPC(cfg.mpc)
    if name == "mpc2":
        from companion.research.arena.planners.mpc import SoftMinMPC

        return SoftMinMPC(cfg.mpc)
    if name == "rl":
        from companion.research.arena.planners.rl import RLPolicyPlanner

        return RLPolicyPlanner(cfg.rl)
    raise ConfigError(f"unknown planner {name!r}; allowed: {', '.join(PLANNER_NAMES)}")


__all__ = ["PLANNER_NAMES", "Planner", "PlannerConfigs", "make_planner"]
