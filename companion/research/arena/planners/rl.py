"""RL policy planner: a 2 x 256 tanh MLP trained with PPO (paper Supplementary Sec. 1.4).

Inference is pure numpy on weights exported to ``companion/research/arena/weights/rl_policy.npz`` by
``companion bench train-rl``, so the benchmark never needs torch.

Observation (13,): ``[x/L, vx/V, y/L, vy/V, s_1, s_2, s_3]`` with
``s_i = [(x_i - x)/L, (y_i - y)/L, e_i]``, ``e_i = 0`` for an active goal and 1 for an empty slot
(relative position 0), ``L`` the arena half-width and ``V`` the speed scale stored with the
weights (the paper trains in [-1, 1]^2 and rescales inputs and outputs the same way).
Action: ``u = a_max tanh(W3 h2 + b3)`` (m/s^2), the deterministic mean of the trained policy.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from companion.errors import ConfigError
from companion.research.arena.env import Command, Observation
from companion.research.arena.planners.config import RLConfig

MAX_GOALS = 3
OBS_DIM = 4 + 3 * MAX_GOALS


def default_weights_path() -> Path:
    return Path(__file__).resolve().parent.parent / "weights" / "rl_policy.npz"


def rl_observation(
    z: np.ndarray, goals_m: np.ndarray, pos_scale_m: float, vel_scale_m_s: float
) -> np.ndarray:
    """(13,) policy input for state ``z`` (4,) and goals (K <= 3, 2) in observation order."""
    k = goals_m.shape[0]
    if k > MAX_GOALS:
        raise ConfigError(f"the RL policy observes at most {MAX_GOALS} goals, got {k}")
    obs = np.zeros(OBS_DIM)
    obs[0] = z[0] / pos_scale_m
    obs[1] = z[1] / vel_scale_m_s
    obs[2] = z[2] / pos_scale_m
    obs[3] = z[3] / vel_scale_m_s
    slots = obs[4:].reshape(MAX_GOALS, 3)
    slots[:k, 0] = (goals_m[:, 0] - z[0]) / pos_scale_m
    slots[:k, 1] = (goals_m[:, 1] - z[2]) / pos_scale_m
    slots[k:, 2] = 1.0
    return obs


@dataclass(frozen=True, slots=True)
class MLPWeights:
    """Weights of the actor: three affine layers, tanh after each."""

    w1: np.ndarray  # (256, 13)
    b1: np.ndarray
    w2: np.ndarray  # (256, 256)
    b2: np.ndarray
    w3: np.ndarray  # (2, 256)
    b3: np.ndarray
    pos_scale_m: float
    vel_scale_m_s: float
    a_max_m_s2: float

    def forward(self, obs: np.ndarray) -> np.ndarray:
        """(2,) action in [-1, 1] for one observation (13,)."""
        h = np.tanh(self.w1 @ obs + self.b1)
        h = np.tanh(self.w2 @ h + self.b2)
        return np.tanh(self.w3 @ h + self.b3)


def load_weights(path: Path | str | None = None) -> MLPWeights:
    p = Path(path) if path is not None else default_weights_path()
    if not p.is_file():
        raise ConfigError(
            f"no RL policy weights at {p}; train them with `companion bench train-rl` "
            "(needs the `rl` extra)"
        )
    with np.load(p) as data:
        arrays = {k: np.asarray(data[k], dtype=float) for k in ("w1", "b1", "w2", "b2", "w3", "b3")}
        scales = {k: float(data[k]) for k in ("pos_scale_m", "vel_scale_m_s", "a_max_m_s2")}
    w = MLPWeights(**arrays, **scales)  # type: ignore[arg-type]  # keyed by field name
    if w.w1.shape[1] != OBS_DIM or w.w3.shape[0] != 2 or w.w2.shape[0] != w.w2.shape[1]:
        raise ConfigError(
            f"RL weights at {p} have shapes {w.w1.shape}, {w.w2.shape}, {w.w3.shape}; "
            f"expected (H, {OBS_DIM}), (H, H), (2, H)"
        )
    return w


class RLPolicyPlanner:
    name = "rl"

    def __init__(self, config: RLConfig | None = None, weights: MLPWeights | None = None) -> None:
        self.config = config or RLConfig()
        self.weights = weights or load_weights(self.config.weights_path)
        self._order: tuple[int, ...] = ()

    @property
    def variant(self) -> str:
        return "order " + "-".join(str(i) for i in self._order)

    @property
    def order(self) -> tuple[int, ...]:
        """Observation slot j holds goal ``order[j]`` (layout index)."""
        return self._order

    def reset(self, goals_m: np.ndarray, rng: np.random.Generator) -> None:
        k = int(np.asarray(goals_m).shape[0])
        perms = list(itertools.permutations(range(k)))
        if self.config.order == "random":
            self._order = perms[int(rng.integers(len(perms)))]
        else:
            self._order = perms[0]

    def act(self, obs: Observation) -> Command:
        w = self.weights
        goals = obs.goals_m[list(self._order)]
        o = rl_observation(obs.z, goals, w.pos_scale_m, w.vel_scale_m_s)
        return Command.acceleration(w.a_max_m_s2 * w.forward(o))
