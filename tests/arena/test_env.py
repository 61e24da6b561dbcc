"""Environment physics and success/trapped logic."""

from __future__ import annotations

import numpy as np
import pytest

from companion.errors import InputError
from companion.research.arena.env import (
    Command,
    EnvConfig,
    PointMassEnv,
    double_integrator,
    position_m,
)

FAR_GOAL = np.array([[100.0, 100.0]])


def test_zero_noise_constant_acceleration_matches_closed_form() -> None:
    cfg = EnvConfig(noise_sigma=0.0, max_steps=50, a_max_m_s2=5.0)
    env = PointMassEnv(FAR_GOAL, cfg, np.random.default_rng(0))
    env.z = np.array([1.0, 0.5, -2.0, -0.25])
    accel = np.array([0.8, -1.2])
    for _ in range(40):
        env.step(Command.acceleration(accel))
    k, dt = 40, cfg.dt_s
    # Euler double integrator: v_k = v0 + k dt a, x_k = x0 + k dt v0 + dt^2 a k (k - 1) / 2.
    x = 1.0 + k * dt * 0.5 + dt**2 * 0.8 * k * (k - 1) / 2
    y = -2.0 + k * dt * -0.25 + dt**2 * -1.2 * k * (k - 1) / 2
    np.testing.assert_allclose(env.z, [x, 0.5 + k * dt * 0.8, y, -0.25 + k * dt * -1.2], atol=1e-12)


def test_matrices_are_the_papers() -> None:
    a, b = double_integrator(0.1)
    np.testing.assert_array_equal(a[0], [1.0, 0.1, 0.0, 0.0])
    np.testing.assert_array_equal(a[2], [0.0, 0.0, 1.0, 0.1])
    np.testing.assert_array_equal(b[:, 0], [0.0, 0.1, 0.0, 0.0])
    np.testing.assert_array_equal(b[:, 1], [0.0, 0.0, 0.0, 0.1])


def test_acceleration_is_clipped_to_the_bound() -> None:
    cfg = EnvConfig(noise_sigma=0.0)
    env = PointMassEnv(FAR_GOAL, cfg, np.random.default_rng(0))
    env.step(Command.acceleration(np.array([50.0, -50.0])))
    np.testing.assert_allclose(
        env.z[[1, 3]], [cfg.a_max_m_s2 * cfg.dt_s, -cfg.a_max_m_s2 * cfg.dt_s]
    )


def test_velocity_command_is_tracked() -> None:
    cfg = EnvConfig(noise_sigma=0.0)
    env = PointMassEnv(FAR_GOAL, cfg, np.random.default_rng(0))
    for _ in range(30):
        env.step(Command.velocity(np.array([0.6, -0.3])))
    np.testing.assert_allclose(env.z[[1, 3]], [0.6, -0.3], atol=1e-3)


def test_noise_is_gaussian_with_the_configured_sigma_on_every_component() -> None:
    cfg = EnvConfig(noise_sigma=0.01, max_steps=4000)
    env = PointMassEnv(FAR_GOAL, cfg, np.random.default_rng(3))
    increments = []
    a, _ = double_integrator(cfg.dt_s)
    for _ in range(4000):
        before = env.z.copy()
        env.step(Command.acceleration(np.zeros(2)))
        increments.append(env.z - a @ before)
    w = np.array(increments)
    # 4000 samples: the standard error of the std is 0.01 / sqrt(8000) ~ 1.1e-4.
    np.testing.assert_allclose(w.std(axis=0), 0.01, atol=6e-4)
    np.testing.assert_allclose(w.mean(axis=0), 0.0, atol=1e-3)
    assert abs(np.corrcoef(w.T)[0, 2]) < 0.1


def test_reaching_a_goal_ends_the_episode_with_that_goal() -> None:
    goals = np.array([[1.0, 0.0], [-1.0, 0.0]])
    env = PointMassEnv(goals, EnvConfig(noise_sigma=0.0), np.random.default_rng(0))
    while not env.done:
        env.step(Command.velocity(np.array([-1.0, 0.0])))
    assert env.reached == 1
    assert np.linalg.norm(position_m(env.z) - goals[1]) <= 0.5
    # it stops at the first step inside the radius
    assert np.linalg.norm(position_m(env.z) - goals[1]) > 0.5 - 0.1 - 1e-9
    with pytest.raises(InputError):
        env.step(Command.velocity(np.zeros(2)))


def test_step_limit_means_trapped() -> None:
    env = PointMassEnv(np.array([[3.0, 0.0]]), EnvConfig(max_steps=25), np.random.default_rng(0))
    while not env.done:
        env.step(Command.velocity(np.zeros(2)))
    assert env.reached is None
    assert env.steps == 25


@pytest.mark.parametrize("goals", [np.zeros((0, 2)), np.zeros(2), np.array([[np.nan, 1.0]])])
def test_bad_goals_are_rejected(goals: np.ndarray) -> None:
    with pytest.raises(InputError):
        PointMassEnv(goals, EnvConfig(), np.random.default_rng(0))


def test_non_finite_command_is_rejected() -> None:
    env = PointMassEnv(FAR_GOAL, EnvConfig(), np.random.default_rng(0))
    with pytest.raises(InputError):
        env.step(Command.acceleration(np.array([np.inf, 0.0])))
