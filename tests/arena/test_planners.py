"""Every planner's contract, and the behaviour that makes each one what it is."""

from __future__ import annotations

import numpy as np
import pytest

from companion.errors import ConfigError
from companion.research.arena.env import Command, CommandKind, EnvConfig, Observation, PointMassEnv
from companion.research.arena.layouts import LAYOUT_NAMES, get_layout
from companion.research.arena.planners import PLANNER_NAMES, make_planner
from companion.research.arena.planners.mpc import SoftMinMPC, WeightedSumMPC, prediction_matrices

BOUND = 50.0  # no planner may command more than this (m/s or m/s^2)


def _rollout(name: str, layout: str, seed: int, steps: int) -> list[np.ndarray]:
    goals = get_layout(layout).goals_m
    env = PointMassEnv(goals, EnvConfig(), np.random.default_rng(seed))
    planner = make_planner(name)
    planner.reset(goals, np.random.default_rng(seed + 1))
    out = []
    for _ in range(steps):
        cmd = planner.act(env.observe())
        out.append(cmd.value.copy())
        env.step(cmd)
    return out


@pytest.mark.parametrize("name", PLANNER_NAMES)
@pytest.mark.parametrize("layout", LAYOUT_NAMES)
def test_commands_are_finite_bounded_2d_and_deterministic_given_a_seed(
    name: str, layout: str
) -> None:
    a = _rollout(name, layout, seed=7, steps=6)
    b = _rollout(name, layout, seed=7, steps=6)
    for u, v in zip(a, b, strict=True):
        assert u.shape == (2,)
        assert np.all(np.isfinite(u))
        assert np.all(np.abs(u) <= BOUND)
        np.testing.assert_array_equal(u, v)


@pytest.mark.parametrize("name", PLANNER_NAMES)
def test_planner_returns_a_command_of_a_known_kind(name: str) -> None:
    goals = get_layout("sym2").goals_m
    p = make_planner(name)
    p.reset(goals, np.random.default_rng(0))
    cmd = p.act(Observation(np.zeros(4), goals, 0, 0.1))
    assert isinstance(cmd, Command)
    assert cmd.kind in (CommandKind.ACCELERATION, CommandKind.VELOCITY)
    assert p.name == name
    assert isinstance(p.variant, str)


def test_unknown_planner_lists_the_allowed_ones() -> None:
    with pytest.raises(ConfigError, match="allowed: nd, pf, mpc1, mpc2, rl"):
        make_planner("astar")


def test_potential_field_points_at_the_centroid_and_saturates() -> None:
    goals = get_layout("asym3").goals_m
    p = make_planner("pf")
    p.reset(goals, np.random.default_rng(0))
    z = np.array([5.5, 0.0, -1.0, 0.0])
    v = p.act(Observation(z, goals, 0, 0.1)).value
    expected = goals.sum(axis=0) - 3 * np.array([5.5, -1.0])
    np.testing.assert_allclose(v / np.linalg.norm(v), expected / np.linalg.norm(expected))
    far = p.act(Observation(np.array([-50.0, 0.0, 0.0, 0.0]), goals, 0, 0.1)).value
    np.testing.assert_allclose(np.linalg.norm(far), 1.0)


def test_prediction_matrices_match_rolling_the_model() -> None:
    n, dt = 7, 0.1
    m, vm = prediction_matrices(n, dt)
    rng = np.random.default_rng(0)
    u = rng.normal(size=n)
    x, v = 0.3, -0.2
    xs, vs = [x], []
    for k in range(n):
        x, v = x + dt * v, v + dt * u[k]
        xs.append(x)
        vs.append(v)
    np.testing.assert_allclose(0.3 + np.arange(n + 1) * dt * -0.2 + m @ u, xs, atol=1e-12)
    np.testing.assert_allclose(-0.2 + vm @ u, vs, atol=1e-12)


@pytest.mark.parametrize("cls", [WeightedSumMPC, SoftMinMPC])
def test_mpc_gradient_matches_finite_differences(cls: type) -> None:
    p = cls()
    p.reset(get_layout("asym3").goals_m, np.random.default_rng(0))
    rng = np.random.default_rng(1)
    u = rng.normal(size=2 * p.horizon)
    z = np.array([1.0, 0.3, -0.5, 0.2])
    _, grad = p.objective(u, z)
    eps = 1e-6
    fd = [
        (p.objective(u + eps * e, z)[0] - p.objective(u - eps * e, z)[0]) / (2 * eps)
        for e in np.eye(u.size)
    ]
    np.testing.assert_allclose(grad, fd, rtol=1e-5, atol=1e-5)


def test_mpc_horizons_are_the_papers() -> None:
    p = SoftMinMPC()
    p.reset(get_layout("sym2").goals_m, np.random.default_rng(0))
    assert p.horizon == 10
    p.reset(get_layout("sym3").goals_m, np.random.default_rng(0))
    assert p.horizon == 15


def test_mpc_respects_acceleration_and_velocity_bounds_over_a_run() -> None:
    cfg = EnvConfig(noise_sigma=0.0, max_steps=40)
    goals = get_layout("sym2").goals_m
    env = PointMassEnv(goals, cfg, np.random.default_rng(0))
    p = make_planner("mpc2")
    p.reset(goals, np.random.default_rng(0))
    while not env.done:
        u = p.act(env.observe()).value
        assert np.all(np.abs(u) <= cfg.a_max_m_s2 + 1e-9)
        env.step(Command.acceleration(u))
        assert np.all(np.abs(env.z[[1, 3]]) <= cfg.v_max_m_s + 1e-6)


def test_nd_is_the_papers_coarse_model_with_a_2_alpha_6() -> None:
    from companion.dynamics import coarse_step
    from companion.research.arena.planners.config import NDConfig
    from companion.research.arena.planners.nd import NeuralDynamicsPlanner

    cfg = NDConfig()
    assert (cfg.a, cfg.alpha, cfg.v0_m_s) == (2.0, 6.0, 1.0)
    goals = get_layout("asym3").goals_m
    p = NeuralDynamicsPlanner(NDConfig(noise_sigma=0.0))
    p.reset(goals, np.random.default_rng(0))
    np.testing.assert_allclose(p.n, [1 / 3] * 3)
    n = p.n
    for z in (np.zeros(4), np.array([2.0, 0.5, -0.7, -0.1]), np.array([4.5, 0.8, -1.6, -0.4])):
        d = goals - z[0::2]
        unit = (d / np.linalg.norm(d, axis=1)[:, None]).T  # (2, K) unit vectors to the goals
        n = coarse_step(n, unit, np.ones(3), 2.0, 6.0, cfg.neural_dt)
        cmd = p.act(Observation(z, goals, 0, 0.1))
        assert cmd.kind is CommandKind.VELOCITY
        np.testing.assert_allclose(p.n, n, atol=1e-12)
        np.testing.assert_allclose(cmd.value, unit @ n, atol=1e-12)  # v = v0 P n, v0 = 1 m/s
