"""The committed RL policy loads and runs in numpy; its observation layout."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from companion.errors import ConfigError
from companion.research.arena.planners.rl import (
    OBS_DIM,
    RLPolicyPlanner,
    default_weights_path,
    load_weights,
    rl_observation,
)


def test_committed_weights_load_with_the_papers_architecture() -> None:
    w = load_weights()
    assert default_weights_path().stat().st_size < 1_000_000
    assert w.w1.shape == (256, OBS_DIM) and w.b1.shape == (256,)
    assert w.w2.shape == (256, 256) and w.b2.shape == (256,)
    assert w.w3.shape == (2, 256) and w.b3.shape == (2,)
    assert w.pos_scale_m > 0 and w.vel_scale_m_s > 0 and w.a_max_m_s2 > 0
    out = w.forward(np.random.default_rng(0).normal(size=OBS_DIM))
    assert out.shape == (2,) and np.all(np.abs(out) <= 1.0)


def test_observation_layout() -> None:
    z = np.array([1.0, 0.5, -2.0, 0.25])
    goals = np.array([[3.0, 4.0], [-1.0, 0.0]])
    o = rl_observation(z, goals, pos_scale_m=2.0, vel_scale_m_s=0.5)
    np.testing.assert_allclose(o[:4], [0.5, 1.0, -1.0, 0.5])
    np.testing.assert_allclose(o[4:7], [1.0, 3.0, 0.0])
    np.testing.assert_allclose(o[7:10], [-1.0, 1.0, 0.0])
    np.testing.assert_allclose(o[10:13], [0.0, 0.0, 1.0])  # empty slot


def test_more_than_three_goals_is_an_error() -> None:
    with pytest.raises(ConfigError, match="at most 3"):
        rl_observation(np.zeros(4), np.zeros((4, 2)), 1.0, 1.0)


def test_observation_order_is_drawn_from_the_planners_generator() -> None:
    goals = np.array([[5.0, 2.0], [5.0, -2.0], [6.5, -3.5]])
    p = RLPolicyPlanner()
    orders = set()
    for seed in range(30):
        p.reset(goals, np.random.default_rng(seed))
        assert sorted(p.order) == [0, 1, 2]
        orders.add(p.order)
    assert len(orders) == 6


def test_missing_weights_file_says_how_to_train(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="train-rl"):
        load_weights(tmp_path / "nope.npz")
