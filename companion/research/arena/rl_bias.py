"""The RL policy's order-bias study (paper Supplementary Sec. 1.6, metrics M1-M3).

The policy is deployed in random configurations drawn as in training
(:mod:`companion.research.arena.rl_train`: ``K`` goals uniform in ``[-0.9 L, 0.9 L]^2`` at least
``min_separation_m`` apart, a start at the origin or uniform in the arena, at least
``min_separation_m`` from every goal), the goals listed in the observation in their (random)
sampling order, and run in the benchmark environment until it reaches a goal or the training
episode length. Per number of goals ``K``:

- **M1**: share of configurations where the first goal reached is the goal closest to the start
  (1 for an unbiased policy; a run that reaches nothing counts as not closest);
- **M2** (K,): distribution of the observation slot of the goal closest to the start (uniform by
  construction, as the order is random);
- **M3** (K,): distribution of the observation slot of the first goal reached, over the runs that
  reached one (uniform for a policy without order bias).

Only the final committed policy is measured; the paper also follows the metrics over training.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from companion.errors import ConfigError
from companion.research.arena.env import EnvConfig, Observation, PointMassEnv
from companion.research.arena.planners.config import RLConfig
from companion.research.arena.planners.rl import MLPWeights, RLPolicyPlanner, load_weights
from companion.research.arena.rl_train import ARENA_HALF_M, TrainSettings

# The training distribution (rl_train imports its heavy dependencies only inside train()).
MIN_SEPARATION_M = TrainSettings().min_separation_m
EPISODE_STEPS = TrainSettings().episode_steps


@dataclass(frozen=True, slots=True)
class BiasRun:
    """One configuration: slot of the goal closest to the start, slot reached first (or None)."""

    n_goals: int
    closest_slot: int
    reached_slot: int | None


@dataclass(frozen=True, slots=True)
class BiasMetrics:
    n_goals: int
    configs: int
    reached: int
    m1: float
    m2: tuple[float, ...]
    m3: tuple[float, ...]

    def to_json(self) -> dict[str, object]:
        return {
            "configs": self.configs,
            "reached": self.reached,
            "M1": self.m1,
            "M2": list(self.m2),
            "M3": list(self.m3),
        }


def sample_configuration(n_goals: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """(K, 2) goals and (2,) start in metres, drawn as in training (see the module docstring)."""
    lim = 0.9 * ARENA_HALF_M
    while True:
        goals = rng.uniform(-lim, lim, (n_goals, 2))
        gaps = np.linalg.norm(goals[:, None] - goals[None], axis=2) + np.eye(n_goals) * 1e9
        start = np.zeros(2) if rng.random() < 0.5 else rng.uniform(-lim, lim, 2)
        far = np.linalg.norm(goals - start, axis=1).min() >= MIN_SEPARATION_M
        if gaps.min() >= MIN_SEPARATION_M and far:
            return goals, start


def run_configuration(
    weights: MLPWeights, goals_m: np.ndarray, start_m: np.ndarray, rng: np.random.Generator
) -> BiasRun:
    """Deploy the policy once, goals in the observation in the order given."""
    env = PointMassEnv(goals_m, EnvConfig(max_steps=EPISODE_STEPS), rng)
    env.z = np.array([start_m[0], 0.0, start_m[1], 0.0])
    planner = RLPolicyPlanner(RLConfig(order="fixed"), weights)
    planner.reset(goals_m, rng)
    while not env.done:
        obs: Observation = env.observe()
        env.step(planner.act(obs))
    closest = int(np.argmin(np.linalg.norm(goals_m - start_m, axis=1)))
    return BiasRun(goals_m.shape[0], closest, env.reached)


def metrics(runs: list[BiasRun]) -> BiasMetrics:
    """M1-M3 of runs that all have the same number of goals."""
    if not runs:
        raise ConfigError("order-bias metrics need at least one run")
    k = runs[0].n_goals
    if any(r.n_goals != k for r in runs):
        raise ConfigError("order-bias metrics mix runs with different numbers of goals")
    reached = [r for r in runs if r.reached_slot is not None]
    m1 = sum(r.reached_slot == r.closest_slot for r in runs) / len(runs)
    m2 = np.bincount([r.closest_slot for r in runs], minlength=k) / len(runs)
    m3 = (
        np.bincount([r.reached_slot for r in reached if r.reached_slot is not None], minlength=k)
        / len(reached)
        if reached
        else np.zeros(k)
    )
    return BiasMetrics(
        k, len(runs), len(reached), float(m1), tuple(map(float, m2)), tuple(map(float, m3))
    )


def order_bias_study(
    configs: int = 200,
    seed: int = 0,
    goal_counts: tuple[int, ...] = (2, 3),
    weights: MLPWeights | None = None,
) -> dict[int, BiasMetrics]:
    """M1-M3 over ``configs`` random configurations per number of goals (seeded)."""
    if configs < 1:
        raise ConfigError(f"configs must be >= 1, got {configs}")
    w = weights or load_weights()
    out = {}
    for k in goal_counts:
        if not 2 <= k <= 3:
            raise ConfigError(f"the RL policy was trained on 2 or 3 goals, got {k}")
        runs = []
        for i in range(configs):
            rng = np.random.default_rng(np.random.SeedSequence([seed, k, i]))
            goals, start = sample_configuration(k, rng)
            runs.append(run_configuration(w, goals, start, rng))
        out[k] = metrics(runs)
    return out
