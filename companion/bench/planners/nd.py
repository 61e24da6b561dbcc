"""Neural-dynamics planner: the paper's coarse-grained K-target model (Sec. 2.1, Methods).

One neural population per goal, state ``n`` (K,) on the simplex, initially uniform. Every
environment step the unit vectors ``P`` (2, K) from the robot to the goals are recomputed and the
neural state advances ``substeps`` discrete steps of :func:`companion.dynamics.coarse_step`
(through :class:`companion.dynamics.CoarseModel`, which checks the constants once)
(``a = 2``, ``alpha = 6``, equal weights ``C = 1``), each with additive Gaussian noise of
standard deviation ``noise_sigma`` on the neural state. The command is the paper's velocity
``v = v0 P n`` (m/s), tracked by the environment's low-level controller. No threshold is
applied: the coarse model has no background neurons.
"""

from __future__ import annotations

import numpy as np

from companion.bench.env import Command, CommandKind, Observation
from companion.bench.planners.base import unit_vectors_to_goals
from companion.bench.planners.config import NDConfig
from companion.dynamics import CoarseModel


class NeuralDynamicsPlanner:
    name = "nd"

    def __init__(self, config: NDConfig | None = None) -> None:
        self.config = config or NDConfig()
        self.n = np.ones(1)
        self._model = self._coarse_model(1)
        self._noise = np.zeros((0, 1))
        self._next = 0
        self._rng = np.random.default_rng(0)

    def _coarse_model(self, k: int) -> CoarseModel:
        cfg = self.config
        return CoarseModel(np.ones(k), cfg.a, cfg.alpha, cfg.neural_dt)

    @property
    def variant(self) -> str:
        return ""

    def reset(self, goals_m: np.ndarray, rng: np.random.Generator) -> None:
        k = int(np.asarray(goals_m).shape[0])
        self.n = np.full(k, 1.0 / k)
        self._model = self._coarse_model(k)
        self._rng = rng
        self._noise = np.zeros((0, k))
        self._next = 0

    def _draw_noise(self) -> np.ndarray | None:
        """Next (K,) neural noise sample; drawn in blocks (same stream as one draw per step)."""
        sigma = self.config.noise_sigma
        if sigma == 0.0:
            return None
        if self._next >= self._noise.shape[0]:
            self._noise = self._rng.normal(0.0, sigma, (256, self.n.shape[0]))
            self._next = 0
        self._next += 1
        return self._noise[self._next - 1]

    def act(self, obs: Observation) -> Command:
        cfg = self.config
        p_bar = unit_vectors_to_goals(obs.z[0::2], obs.goals_m)  # z[0::2] = [x, y]
        n = self.n
        for _ in range(cfg.substeps):
            n = self._model.step(n, p_bar, self._draw_noise())
        self.n = n
        return Command(CommandKind.VELOCITY, cfg.v0_m_s * (p_bar @ n))
