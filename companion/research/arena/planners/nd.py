"""Neural-dynamics planner: the paper's coarse-grained K-target model (Sec. 2.1, Methods).

One neural population per goal, state ``n`` (K,) on the simplex, initially uniform. Every
environment step the unit vectors ``P`` (2, K) from the robot to the goals are recomputed and the
neural state advances ``substeps`` discrete steps of :func:`companion.dynamics.coarse_step`
(through :class:`companion.dynamics.CoarseModel`, which checks the constants once)
(``a = 2``, ``alpha = 6``, equal weights ``C = 1``), each with additive Gaussian noise of
standard deviation ``noise_sigma`` on the neural state. The command is the paper's velocity
``v = v0 P n`` (m/s), tracked by the environment's low-level controller. No threshold is
applied: the coarse model has no background neurons.

Speed: at K = 2-3 numpy's per-call overhead (1.5-4 us a call) was the whole cost of a step
(~60 us). ``act`` now makes two compiled calls on arrays the planner owns:
:func:`~companion.research.arena.planners.base.unit_vectors_into` and
:meth:`CoarseModel.update_into <companion.dynamics.CoarseModel.update_into>` (update and readout
``v0 P n`` in one call), with the same operation order and rounding as the plain-float reference,
so every command is bit-for-bit what it was. The kernels are loaded (or compiled) in ``reset``,
outside the timed ``act``. One fused kernel would save a few more microseconds but would call
kernels of other modules, and numba's cache does not notice when another file changes.
"""

from __future__ import annotations

import numpy as np

from companion.dynamics import CoarseModel
from companion.errors import InputError
from companion.research.arena.env import Command, CommandKind, Observation
from companion.research.arena.planners.base import unit_vectors_into
from companion.research.arena.planners.config import NDConfig


class NeuralDynamicsPlanner:
    name = "nd"

    def __init__(self, config: NDConfig | None = None) -> None:
        self.config = config or NDConfig()
        self.n = np.ones(1)
        self._model = self._coarse_model(1)
        self._noise = np.zeros((0, 1))
        self._next = 0
        self._rng = np.random.default_rng(0)
        self._p_bar = np.zeros((2, 1))
        self._constants = (self._model.C, self._model.a, self._model.alpha, self._model.dt)

    def _coarse_model(self, k: int) -> CoarseModel:
        cfg = self.config
        return CoarseModel(np.ones(k), cfg.a, cfg.alpha, cfg.neural_dt)

    @property
    def variant(self) -> str:
        return ""

    def reset(self, goals_m: np.ndarray, rng: np.random.Generator) -> None:
        goals = np.asarray(goals_m, dtype=np.float64)
        if goals.ndim != 2 or goals.shape[0] < 1 or goals.shape[1] != 2:
            raise InputError(f"goals_m must have shape (K, 2) with K >= 1, got {goals.shape}")
        k = goals.shape[0]
        self.n = np.full(k, 1.0 / k)
        self._model = self._coarse_model(k)
        self._rng = rng
        self._noise = np.zeros((0, k))
        self._next = 0
        self._p_bar = np.zeros((2, k))
        self._constants = (self._model.C, self._model.a, self._model.alpha, self._model.dt)
        self._load_kernels(goals)

    def _load_kernels(self, goals_m: np.ndarray) -> None:
        """Run both kernels once on scratch arrays of the types :meth:`act` passes, so numba's
        one-time load from its cache (or compilation on a fresh install) happens here and not in
        the first timed ``act``. Touches no planner state."""
        k = self.n.shape[0]
        unit_vectors_into(np.zeros(4)[0::2], goals_m, np.empty((2, k)))
        noise = None if self.config.noise_sigma == 0.0 else np.zeros((1, k))[0]
        C, a, alpha, dt = self._constants
        CoarseModel.update_into(
            self.n.copy(), self._p_bar, C, a, alpha, dt, noise, np.empty(k), 1.0, np.empty(2)
        )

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
        p_bar = self._p_bar
        if not unit_vectors_into(obs.z[0::2], obs.goals_m, p_bar):  # z[0::2] = [x, y]
            k = self.n.shape[0]
            raise InputError(
                f"observation must have z (4,) and the {k} goals of reset() as ({k}, 2), "
                f"got {obs.z.shape}, {obs.goals_m.shape}"
            )
        C, a, alpha, dt = self._constants
        n = self.n
        v = np.empty(2)
        for _ in range(cfg.substeps):  # v = v0 P n, written by each substep: the last one stays
            n_next = np.empty(n.shape[0])
            if not CoarseModel.update_into(
                n, p_bar, C, a, alpha, dt, self._draw_noise(), n_next, cfg.v0_m_s, v
            ):  # the arrays are the planner's own, sized in reset()
                raise InputError(f"planner state {n.shape} does not match its goals {p_bar.shape}")
            n = n_next
        self.n = n
        return Command(CommandKind.VELOCITY, v)
