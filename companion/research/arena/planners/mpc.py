"""Model-predictive planners on the paper's point-mass model (Supplementary Sec. 1.3).

Both minimise over accelerations ``u[0:N]`` (m/s^2) a cost on the predicted positions of the
double integrator ``z[k+1] = A z[k] + B u[k]`` (the environment's own model, noise-free),
subject to ``|u[k]| <= a_max`` per axis and ``|v[k+1]| <= v_max`` per axis, and apply ``u[0]``
(receding horizon, warm-started from the shifted previous solution).

- MPC1, weighted sum: ``sum_k sum_i (w_i |p_k - g_i|^2 + w_u |u_k|^2) + w_t sum_i |p_N - g_i|^2``
  (the paper writes the ``w_u`` term inside the goal sum, so it counts K times; kept literally).
- MPC2, soft-min: ``sum_k smin_tau({|p_k - g_i|^2}) + w_u |u_k|^2 + w_t smin_tau({|p_N - g_i|^2})``
  with ``smin_tau(e) = -tau log sum_i exp(-e_i / tau)``.

The solver is SciPy's SLSQP with analytic gradients of the cost and of the (linear) velocity
constraints. Predicted positions are an affine map of ``u``: ``p = p_free + M u`` per axis.
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import minimize

from companion.research.arena.env import Command, Observation
from companion.research.arena.planners.config import MPCConfig


def prediction_matrices(horizon: int, dt_s: float) -> tuple[np.ndarray, np.ndarray]:
    """``M`` (N+1, N): position response; ``V`` (N, N): velocity response ``v[1:N+1]``.

    Per axis, ``p[k] = p0 + k dt v0 + (M u)[k]`` and ``v[k+1] = v0 + (V u)[k]`` for the paper's
    Euler double integrator.
    """
    k = np.arange(horizon + 1)[:, None]
    j = np.arange(horizon)[None, :]
    m = np.where(j <= k - 2, (k - 1 - j) * dt_s**2, 0.0)
    v = np.tril(np.ones((horizon, horizon))) * dt_s
    return m, v


class _MPCBase:
    name = "mpc"

    def __init__(self, config: MPCConfig | None = None) -> None:
        self.config = config or MPCConfig()
        self._goals = np.zeros((1, 2))
        self._n = 1
        self._m = np.zeros((2, 1))
        self._vmat = np.zeros((1, 1))
        self._u_prev = np.zeros(2)
        self._time_w = np.ones(2)

    @property
    def variant(self) -> str:
        return ""

    def reset(self, goals_m: np.ndarray, rng: np.random.Generator) -> None:
        del rng  # deterministic given the observation
        self._goals = np.asarray(goals_m, dtype=float)
        self._n = self.config.horizon_for(self._goals.shape[0])
        self._m, self._vmat = prediction_matrices(self._n, self.config.dt_s)
        self._u_prev = np.zeros(2 * self._n)
        self._time_w = np.ones(self._n + 1)
        self._time_w[-1] = self.config.w_t

    # --- cost on predicted positions: value and gradient wrt positions (N+1, 2) -------------
    def _position_cost(self, p: np.ndarray) -> tuple[float, np.ndarray]:
        raise NotImplementedError

    def _u_weight(self) -> float:
        return self.config.w_u

    @property
    def horizon(self) -> int:
        return self._n

    def objective(self, u: np.ndarray, z: np.ndarray) -> tuple[float, np.ndarray]:
        """Cost and its gradient for stacked accelerations ``u = [ux (N), uy (N)]`` from ``z``."""
        n, m, dt = self._n, self._m, self.config.dt_s
        k = np.arange(n + 1) * dt
        ux, uy = u[:n], u[n:]
        p = np.stack([z[0] + k * z[1] + m @ ux, z[2] + k * z[3] + m @ uy], axis=1)
        j, dp = self._position_cost(p)
        wu = self._u_weight()
        j += wu * float(u @ u)
        grad = np.concatenate([m.T @ dp[:, 0], m.T @ dp[:, 1]]) + 2.0 * wu * u
        return j, grad

    def act(self, obs: Observation) -> Command:
        cfg, n, vm = self.config, self._n, self._vmat
        z = obs.z

        def cost(u: np.ndarray) -> tuple[float, np.ndarray]:
            return self.objective(u, z)

        zeros = np.zeros_like(vm)
        vel_jac = np.block([[vm, zeros], [zeros, vm]])
        v0 = np.concatenate([np.full(n, z[1]), np.full(n, z[3])])
        vmax = cfg.v_max_m_s
        constraints = (
            {"type": "ineq", "fun": lambda u: vmax - (v0 + vel_jac @ u), "jac": lambda u: -vel_jac},
            {"type": "ineq", "fun": lambda u: vmax + (v0 + vel_jac @ u), "jac": lambda u: vel_jac},
        )
        x0 = np.concatenate(
            [self._u_prev[1:n], self._u_prev[n - 1 : n], self._u_prev[n + 1 :], self._u_prev[-1:]]
        )
        amax = cfg.a_max_m_s2
        x0 = np.clip(x0, -amax, amax)
        res = minimize(  # type: ignore[call-overload]  # plain dicts, not scipy-stubs' TypedDicts
            cost,
            x0,
            jac=True,
            method="SLSQP",
            bounds=[(-amax, amax)] * (2 * n),
            constraints=constraints,
            options={"maxiter": cfg.max_iter, "ftol": cfg.ftol},
        )
        u = np.clip(np.asarray(res.x, dtype=float), -amax, amax)
        if not np.all(np.isfinite(u)):
            u = np.zeros(2 * n)
        self._u_prev = u
        return Command.acceleration(np.array([u[0], u[n]]))


class WeightedSumMPC(_MPCBase):
    """MPC1: weighted sum of squared goal distances (trapped at the weighted centroid)."""

    name = "mpc1"

    def _u_weight(self) -> float:
        return self.config.w_u * self._goals.shape[0]

    def _position_cost(self, p: np.ndarray) -> tuple[float, np.ndarray]:
        d = p[:, None, :] - self._goals[None, :, :]  # (N+1, K, 2)
        e = np.einsum("kic,kic->ki", d, d)
        tw = self._time_w.copy()
        tw[:-1] *= self.config.w_goal
        j = float(tw @ e.sum(axis=1))
        dp = 2.0 * tw[:, None] * d.sum(axis=1)
        return j, dp


class SoftMinMPC(_MPCBase):
    """MPC2: soft-min of squared goal distances (commits to one goal)."""

    name = "mpc2"

    def _position_cost(self, p: np.ndarray) -> tuple[float, np.ndarray]:
        tau = self.config.tau_m2
        d = p[:, None, :] - self._goals[None, :, :]
        e = np.einsum("kic,kic->ki", d, d)  # (N+1, K)
        e_min = e.min(axis=1, keepdims=True)
        w = np.exp(-(e - e_min) / tau)
        s = w.sum(axis=1, keepdims=True)
        smin = e_min[:, 0] - tau * np.log(s[:, 0])
        soft = w / s  # d smin / d e
        tw = self._time_w
        j = float(tw @ smin)
        dp = 2.0 * tw[:, None] * np.einsum("ki,kic->kc", soft, d)
        return j, dp
