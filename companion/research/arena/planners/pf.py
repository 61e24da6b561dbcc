"""Potential-field planner (paper Supplementary Sec. 1.2).

Attractive force ``F = sum_i (g_i - p)`` (m); the command is the velocity ``v = k F`` with gain
``gain_1_s`` (1/s), saturated to ``v_max_m_s`` in norm. The field's only equilibrium is the goals'
centroid, so the planner is trapped wherever the centroid is not within reach of a goal.
"""

from __future__ import annotations

import numpy as np

from companion.research.arena.env import Command, Observation, position_m
from companion.research.arena.planners.config import PFConfig


class PotentialFieldPlanner:
    name = "pf"

    def __init__(self, config: PFConfig | None = None) -> None:
        self.config = config or PFConfig()

    @property
    def variant(self) -> str:
        return ""

    def reset(self, goals_m: np.ndarray, rng: np.random.Generator) -> None:
        del goals_m, rng  # deterministic and memoryless

    def act(self, obs: Observation) -> Command:
        force_m = np.sum(obs.goals_m - position_m(obs.z), axis=0)
        v = self.config.gain_1_s * force_m
        speed = float(np.hypot(v[0], v[1]))
        if speed > self.config.v_max_m_s:
            v = v * (self.config.v_max_m_s / speed)
        return Command.velocity(v)
