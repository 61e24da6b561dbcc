"""The RL order-bias study: M1-M3 from runs, configurations as in training, the CLI."""

from __future__ import annotations

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from companion.cli import app
from companion.errors import ConfigError
from companion.research.arena.rl_bias import (
    ARENA_HALF_M,
    MIN_SEPARATION_M,
    BiasRun,
    metrics,
    order_bias_study,
    sample_configuration,
)


def test_metrics_count_closest_and_first_reached_by_slot() -> None:
    runs = [
        BiasRun(3, closest_slot=0, reached_slot=0),  # to the closest goal
        BiasRun(3, closest_slot=1, reached_slot=0),
        BiasRun(3, closest_slot=2, reached_slot=0),
        BiasRun(3, closest_slot=2, reached_slot=None),  # reached nothing: not closest
    ]
    m = metrics(runs)
    assert (m.configs, m.reached) == (4, 3)
    assert m.m1 == 0.25
    assert m.m2 == (0.25, 0.25, 0.5)
    assert m.m3 == (1.0, 0.0, 0.0)  # over the runs that reached a goal


def test_metrics_reject_mixed_goal_counts_and_no_runs() -> None:
    with pytest.raises(ConfigError):
        metrics([BiasRun(2, 0, 0), BiasRun(3, 0, 0)])
    with pytest.raises(ConfigError):
        metrics([])


def test_configurations_are_drawn_as_in_training() -> None:
    rng = np.random.default_rng(0)
    for _ in range(50):
        goals, start = sample_configuration(3, rng)
        assert goals.shape == (3, 2) and np.all(np.abs(goals) <= 0.9 * ARENA_HALF_M)
        gaps = np.linalg.norm(goals[:, None] - goals[None], axis=2)[np.triu_indices(3, 1)]
        assert gaps.min() >= MIN_SEPARATION_M
        assert np.linalg.norm(goals - start, axis=1).min() >= MIN_SEPARATION_M


def test_study_on_the_committed_policy_is_seeded_and_well_formed() -> None:
    a = order_bias_study(configs=8, seed=4)
    assert a == order_bias_study(configs=8, seed=4)
    assert set(a) == {2, 3}
    for k, m in a.items():
        assert len(m.m2) == len(m.m3) == k
        assert sum(m.m2) == pytest.approx(1.0)
        assert 0.0 <= m.m1 <= 1.0
    with pytest.raises(ConfigError):
        order_bias_study(configs=2, goal_counts=(4,))


def test_cli_prints_the_metrics_as_json_last() -> None:
    result = CliRunner().invoke(app, ["bench", "rl-bias", "--configs", "4", "--json"])
    assert result.exit_code == 0, result.output
    out = json.loads(result.stdout.strip().splitlines()[-1])
    assert set(out) == {"2", "3"}
    assert set(out["3"]) == {"configs", "reached", "M1", "M2", "M3"}
    assert out["3"]["configs"] == 4 and len(out["3"]["M3"]) == 3
