"""The planner seam: observe the state and the goals, return a command."""

from __future__ import annotations

import math
from typing import Protocol

import numpy as np

from companion import kernels
from companion.errors import InputError
from companion.research.arena.env import Command, Observation


class Planner(Protocol):
    """One benchmark planner.

    ``reset`` starts an episode with the layout's goals and the planner's own seeded generator
    (every random choice a planner makes comes from it, so a run is deterministic given a seed).
    ``act`` is the per-step computation that the benchmark times. ``variant`` labels a per-run
    choice worth colouring in figures (the RL observation order), or is "".
    """

    name: str

    def reset(self, goals_m: np.ndarray, rng: np.random.Generator) -> None: ...

    def act(self, obs: Observation) -> Command: ...

    @property
    def variant(self) -> str: ...


def unit_vectors_to_goals(position_m: np.ndarray, goals_m: np.ndarray) -> np.ndarray:
    """(2, K) unit vectors from ``position_m`` (2,) toward each goal (K, 2).

    A goal at (numerically) the current position gives a vector of length < 1 (never NaN).
    """
    goals = np.asarray(goals_m, dtype=np.float64)
    position = np.asarray(position_m, dtype=np.float64)
    out = np.empty((2, goals.shape[0] if goals.ndim == 2 else 0))
    if goals.ndim != 2 or position.ndim != 1 or not unit_vectors_into(position, goals, out):
        raise InputError(
            f"need position_m (2,) and goals_m (K, 2), got {position.shape}, {goals.shape}"
        )
    return out


@kernels.njit(nogil=True, error_model="numpy")
def unit_vectors_into(position_m: np.ndarray, goals_m: np.ndarray, out: np.ndarray) -> bool:
    """:func:`unit_vectors_to_goals` into ``out`` (2, K), compiled: ``position_m`` (2,),
    ``goals_m`` (K, 2), ``out`` (2, K), float64. Returns False (nothing written) if a shape is
    wrong. Per goal, as numpy's ``d / max(hypot(d), 1e-12)``: the same libm ``hypot``, the same
    roundings, without numpy's per-call overhead."""
    K = goals_m.shape[0]
    if position_m.shape[0] != 2 or goals_m.shape[1] != 2 or out.shape[0] != 2 or out.shape[1] != K:
        return False
    x, y = position_m[0], position_m[1]
    for j in range(K):
        dx = goals_m[j, 0] - x
        dy = goals_m[j, 1] - y
        r = math.hypot(dx, dy)
        if r < 1e-12:  # as np.maximum(r, 1e-12); NaN stays NaN
            r = 1e-12
        out[0, j] = dx / r
        out[1, j] = dy / r
    return True
