"""The compiled ND path: every step pinned to the paper's formulas, bit for bit to the plain-float
reference, and its input errors."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.dynamics import CoarseModel
from companion.errors import InputError
from companion.research.arena.env import CommandKind, EnvConfig, Observation, PointMassEnv
from companion.research.arena.layouts import get_layout
from companion.research.arena.planners.base import unit_vectors_to_goals
from companion.research.arena.planners.config import NDConfig
from companion.research.arena.planners.nd import NeuralDynamicsPlanner


def _paper_step(n, P, C, a, alpha, dt, noise):  # noqa: ANN001, ANN202
    """The Methods' coarse update in numpy: (1 - dt) n + dt C S(P^T P n) [+ noise, >= 0], / sum."""
    s = a / (1.0 + np.exp(-alpha * (P.T @ (P @ n))))
    n_hat = (1.0 - dt) * n + dt * C * s
    if noise is not None:
        n_hat = np.maximum(n_hat + noise, 0.0)
    return n_hat / n_hat.sum()


@pytest.mark.parametrize(
    ("layout", "config"),
    [
        ("sym3", NDConfig()),
        ("asym3", NDConfig()),
        ("sym2", NDConfig(substeps=3, noise_sigma=0.02, v0_m_s=0.7)),
        ("asym3", NDConfig(noise_sigma=0.0)),
    ],
)
def test_nd_act_is_the_papers_update_and_velocity_at_every_step(
    layout: str, config: NDConfig
) -> None:
    goals = get_layout(layout).goals_m
    k = goals.shape[0]
    env = PointMassEnv(goals, EnvConfig(), np.random.default_rng(3))
    planner = NeuralDynamicsPlanner(config)
    planner.reset(goals, np.random.default_rng(4))
    noise_rng = np.random.default_rng(4)  # the planner's stream, one (K,) draw per neural step
    steps = 0
    while not env.done and steps < 400:
        obs = env.observe()
        d = goals - obs.z[0::2]
        P = (d / np.linalg.norm(d, axis=1)[:, None]).T  # (2, K) unit vectors to the goals
        n = planner.n.copy()
        for _ in range(config.substeps):
            eta = noise_rng.normal(0.0, config.noise_sigma, k) if config.noise_sigma else None
            n = _paper_step(n, P, np.ones(k), config.a, config.alpha, config.neural_dt, eta)
        cmd = planner.act(obs)
        assert cmd.kind is CommandKind.VELOCITY
        np.testing.assert_allclose(planner.n, n, rtol=0.0, atol=1e-13)
        np.testing.assert_allclose(cmd.value, config.v0_m_s * (P @ n), rtol=0.0, atol=1e-13)
        env.step(cmd)
        steps += 1
    assert env.reached is not None  # a whole episode, to a goal


def _plain_float_step(n, P, C, a, alpha, dt, noise, v0):  # noqa: ANN001, ANN202
    """The update as plain Python floats: P n summed exactly, everything else left to right."""
    nl, rows = n.tolist(), P.tolist()
    q = [math.fsum(r * m for r, m in zip(row, nl, strict=True)) for row in rows]
    out = []
    for j in range(len(nl)):
        z = 0.0
        for row, qi in zip(rows, q, strict=True):
            z += row[j] * qi
        x = min(max(-alpha * z, -700.0), 700.0)
        out.append((1.0 - dt) * nl[j] + dt * C[j] * (a / (1.0 + math.exp(x))))
    if noise is not None:
        out = [max(v + e, 0.0) for v, e in zip(out, noise.tolist(), strict=True)]
    total = 0.0
    for v in out:
        total += v
    out = [1.0 / len(nl)] * len(nl) if total <= 0.0 else [v / total for v in out]
    v_out = []
    for row in rows:
        s = 0.0
        for r, m in zip(row, out, strict=True):
            s += r * m
        v_out.append(v0 * s)
    return np.array(out), np.array(v_out)


def test_coarse_kernel_is_bit_for_bit_the_plain_float_update() -> None:
    rng = np.random.default_rng(11)
    for trial in range(400):
        k, d = int(rng.integers(1, 6)), int(rng.integers(1, 4))
        if trial % 2:  # near the symmetric state, where P n nearly cancels (math.fsum matters)
            angles = np.arange(k) * 2 * np.pi / k + 1e-9 * rng.standard_normal(k)
            P = np.stack([np.cos(angles), np.sin(angles)])
            n = np.full(k, 1.0 / k) + 1e-12 * rng.standard_normal(k)
        else:
            P = rng.standard_normal((d, k))
            P /= np.linalg.norm(P, axis=0)
            n = rng.dirichlet(np.ones(k))
        C = rng.uniform(0.5, 2.0, k)
        alpha, dt, v0 = rng.uniform(0.5, 20.0), rng.uniform(0.01, 1.0), rng.uniform(0.1, 2.0)
        noise = [None, 0.01 * rng.standard_normal(k), -np.ones(k)][trial % 3]  # -1: all clipped
        out, v = np.empty(k), np.empty(P.shape[0])
        assert CoarseModel.update_into(n, P, C, 2.0, alpha, dt, noise, out, v0, v)
        want_n, want_v = _plain_float_step(n, P, C, 2.0, alpha, dt, noise, v0)
        assert np.array_equal(out, want_n)
        assert np.array_equal(v, want_v)
        assert np.array_equal(CoarseModel(C, 2.0, alpha, dt).step(n, P, noise), want_n)
        in_place = n.copy()
        CoarseModel.update_into(in_place, P, C, 2.0, alpha, dt, noise, in_place, v0, None)
        assert np.array_equal(in_place, want_n)  # out may be n


def test_unit_vectors_are_numpys_and_never_nan() -> None:
    rng = np.random.default_rng(2)
    for _ in range(200):
        goals = rng.standard_normal((int(rng.integers(1, 5)), 2)) * 10.0 ** rng.uniform(-6, 3)
        position = rng.standard_normal(2) * 10.0 ** rng.uniform(-6, 3)
        d = goals - position
        r = np.maximum(np.hypot(d[:, 0], d[:, 1]), 1e-12)
        assert np.array_equal(unit_vectors_to_goals(position, goals), (d / r[:, None]).T)
    at_goal = unit_vectors_to_goals(np.array([1.0, 2.0]), np.array([[1.0, 2.0], [4.0, 6.0]]))
    np.testing.assert_array_equal(at_goal, [[0.0, 0.6], [0.0, 0.8]])
    with pytest.raises(InputError, match="goals_m"):
        unit_vectors_to_goals(np.zeros(2), np.zeros((3, 3)))
    with pytest.raises(InputError, match="position_m"):
        unit_vectors_to_goals(np.zeros(3), np.zeros((3, 2)))


def test_shape_errors_are_input_errors_not_memory_errors() -> None:
    model = CoarseModel(np.ones(3), 2.0, 6.0, 0.1)
    P = np.eye(2, 3)
    with pytest.raises(InputError, match="noise"):
        model.step(np.full(3, 1 / 3), P, np.zeros(2))
    out = np.full(3, 7.0)
    assert not CoarseModel.update_into(np.full(3, 1 / 3), P, model.C, 2.0, 6.0, 0.1, None,
                                       out, 1.0, np.empty(3))  # v_out must be (d,) = (2,)
    assert np.array_equal(out, [7.0, 7.0, 7.0])  # nothing written
    planner = NeuralDynamicsPlanner()
    with pytest.raises(InputError, match="goals_m"):
        planner.reset(np.zeros(4), np.random.default_rng(0))
    planner.reset(get_layout("sym3").goals_m, np.random.default_rng(0))
    with pytest.raises(InputError, match="3 goals of reset"):
        planner.act(Observation(np.zeros(4), get_layout("sym2").goals_m, 0, 0.1))
