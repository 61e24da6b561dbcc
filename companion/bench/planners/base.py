"""The planner seam: observe the state and the goals, return a command."""

from __future__ import annotations

from typing import Protocol

import numpy as np

from companion.bench.env import Command, Observation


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
    d = goals_m - position_m  # (K, 2)
    r = np.hypot(d[:, 0], d[:, 1])
    np.maximum(r, 1e-12, out=r)
    return (d / r[:, None]).T
