"""Training of the RL baseline with PPO (stable-baselines3) and export to numpy weights.

Needs the optional ``rl`` extra (stable-baselines3, gymnasium, torch); nothing else in the
benchmark imports this module. The training environment wraps the benchmark's own
:class:`~companion.research.arena.env.PointMassEnv` (same dynamics, noise, bounds), with random
layouts:

- ``T`` in {2, 3} goals with equal probability, uniform in ``[-0.9 L, 0.9 L]^2`` (``L`` the arena
  half-width), at least ``min_separation_m`` apart; the start is the origin in half of the
  episodes and uniform in the arena otherwise, at least ``min_separation_m`` from every goal;
- reward (paper Supp. 1.4): ``+1`` when within the reach radius of a goal (the episode then
  ends, as a benchmark run does), otherwise ``-min_i |p - g_i| / L``; at most 200 steps;
- action ``u = a_max tanh(action)``: the policy's output layer is tanh, as in the paper;
- the goals' order in the observation is the (random) sampling order; with
  ``shuffle_every_step`` it is re-drawn every step (the paper's bias-removal variant).

PPO settings follow the paper where it gives them (minibatch 512, learning rate 5e-4, tanh
MLP 2 x 256); the number of steps is far below the paper's 1e7 so that training finishes in
minutes on a small CPU. Critic and actor are separate MLPs (stable-baselines3 2.x no longer
shares hidden layers), which the paper's "shared network" does not match.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from companion.research.arena.env import Command, EnvConfig, PointMassEnv, position_m
from companion.research.arena.planners.rl import OBS_DIM, rl_observation

ARENA_HALF_M = 8.0
VEL_SCALE_M_S = 1.0
ACTION_LIMIT = 5.0  # pre-tanh action box; tanh(5) = 0.9999


@dataclass(frozen=True, slots=True)
class TrainSettings:
    total_steps: int = 300_000
    seed: int = 0
    n_envs: int = 4
    learning_rate: float = 5e-4
    batch_size: int = 512
    n_steps: int = 512  # per env per rollout
    gamma: float = 0.99
    min_separation_m: float = 1.5
    episode_steps: int = 200
    shuffle_every_step: bool = False


def _make_gym_env(settings: TrainSettings, env_seed: int) -> Any:
    import gymnasium as gym

    class MultiGoalEnv(gym.Env):
        metadata: dict[str, Any] = {"render_modes": []}

        def __init__(self) -> None:
            self.observation_space = gym.spaces.Box(-np.inf, np.inf, (OBS_DIM,), np.float32)
            self.action_space = gym.spaces.Box(-ACTION_LIMIT, ACTION_LIMIT, (2,), np.float32)
            self.env_config = EnvConfig(max_steps=settings.episode_steps)
            self._rng = np.random.default_rng(env_seed)
            self._env: PointMassEnv | None = None
            self._goals = np.zeros((2, 2))

        def _sample_layout(self) -> tuple[np.ndarray, np.ndarray]:
            rng, lim, sep = self._rng, 0.9 * ARENA_HALF_M, settings.min_separation_m
            while True:
                k = int(rng.integers(2, 4))
                goals = rng.uniform(-lim, lim, (k, 2))
                gaps = np.linalg.norm(goals[:, None] - goals[None], axis=2) + np.eye(k) * 1e9
                start = np.zeros(2) if rng.random() < 0.5 else rng.uniform(-lim, lim, 2)
                if gaps.min() >= sep and np.linalg.norm(goals - start, axis=1).min() >= sep:
                    return goals, start

        def _obs(self) -> np.ndarray:
            if self._env is None:
                raise RuntimeError("_obs: expected self._env is not None")
            goals = self._goals
            if settings.shuffle_every_step:
                goals = goals[self._rng.permutation(goals.shape[0])]
            z = self._env.z
            return rl_observation(z, goals, ARENA_HALF_M, VEL_SCALE_M_S).astype(np.float32)

        def reset(self, *, seed: int | None = None, options: Any = None) -> Any:
            super().reset(seed=seed)
            if seed is not None:
                self._rng = np.random.default_rng(seed)
            self._goals, start = self._sample_layout()
            self._env = PointMassEnv(self._goals, self.env_config, self._rng)
            self._env.z = np.array([start[0], 0.0, start[1], 0.0])
            return self._obs(), {}

        def step(self, action: np.ndarray) -> Any:
            if self._env is None:
                raise RuntimeError("step: expected self._env is not None")
            env = self._env
            accel = env.config.a_max_m_s2 * np.tanh(np.asarray(action, dtype=float))
            env.step(Command.acceleration(accel))
            if env.reached is not None:
                return self._obs(), 1.0, True, False, {}
            dist = np.linalg.norm(self._goals - position_m(env.z), axis=1).min()
            truncated = env.steps >= env.config.max_steps
            return self._obs(), float(-dist / ARENA_HALF_M), False, truncated, {}

    return MultiGoalEnv()


def train(
    settings: TrainSettings, out_path: Path, progress_bar: bool = False, return_model: bool = False
) -> Any:
    """Train a PPO policy and write its actor weights as ``.npz`` to ``out_path``.

    Returns ``out_path``, or the trained stable-baselines3 model when ``return_model``.
    """
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import DummyVecEnv

    torch.set_num_threads(1)
    envs = DummyVecEnv(
        [
            (lambda i=i: _make_gym_env(settings, settings.seed * 1000 + i))
            for i in range(settings.n_envs)
        ]
    )
    model = PPO(
        "MlpPolicy",
        envs,
        learning_rate=settings.learning_rate,
        n_steps=settings.n_steps,
        batch_size=settings.batch_size,
        gamma=settings.gamma,
        seed=settings.seed,
        device="cpu",
        policy_kwargs={
            "net_arch": {"pi": [256, 256], "vf": [256, 256]},
            "activation_fn": torch.nn.Tanh,
        },
        verbose=0,
    )
    model.learn(total_timesteps=settings.total_steps, progress_bar=progress_bar)
    export_weights(model, out_path, settings)
    return model if return_model else out_path


def export_weights(model: Any, out_path: Path, settings: TrainSettings) -> None:
    """Write the deterministic actor (two tanh layers + action head) as float32 ``.npz``."""
    net = model.policy.mlp_extractor.policy_net
    linears = [m for m in net if hasattr(m, "weight")] + [model.policy.action_net]

    def arr(t: Any) -> np.ndarray:
        return t.detach().cpu().numpy().astype(np.float32)

    out_path.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(
        out_path,
        w1=arr(linears[0].weight),
        b1=arr(linears[0].bias),
        w2=arr(linears[1].weight),
        b2=arr(linears[1].bias),
        w3=arr(linears[2].weight),
        b3=arr(linears[2].bias),
        pos_scale_m=np.float64(ARENA_HALF_M),
        vel_scale_m_s=np.float64(VEL_SCALE_M_S),
        a_max_m_s2=np.float64(EnvConfig().a_max_m_s2),
        total_steps=np.int64(settings.total_steps),
        seed=np.int64(settings.seed),
        shuffle_every_step=np.bool_(settings.shuffle_every_step),
    )
