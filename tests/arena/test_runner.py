"""Trials, seeding, executors and short behavioural runs."""

from __future__ import annotations

import importlib.util

import numpy as np
import pytest

from companion.errors import ConfigError, OptionalDependencyError
from companion.research.arena.env import EnvConfig
from companion.research.arena.layouts import get_layout
from companion.research.arena.runner import TrialSpec, make_specs, run_trial, run_trials


def test_a_trial_is_deterministic_given_its_seed() -> None:
    spec = TrialSpec("nd", "sym2", run_index=3, seed=11)
    a, b = run_trial(spec), run_trial(spec)
    assert (a.goal, a.steps) == (b.goal, b.steps)
    np.testing.assert_array_equal(a.trajectory_m, b.trajectory_m)
    c = run_trial(TrialSpec("nd", "sym2", run_index=4, seed=11))
    assert not np.array_equal(c.trajectory_m[:20], a.trajectory_m[:20])


def test_trial_result_shapes() -> None:
    r = run_trial(TrialSpec("pf", "sym3", 0, 0, env=EnvConfig(max_steps=17)))
    assert r.steps == 17 and r.trapped
    assert r.step_s.shape == (17,) and np.all(r.step_s >= 0)
    assert r.trajectory_m.shape == (18, 2)
    np.testing.assert_array_equal(r.trajectory_m[0], [0.0, 0.0])


def test_nd_reaches_a_goal_in_sym2_in_a_handful_of_runs() -> None:
    results = run_trials(make_specs(["nd"], ["sym2"], runs=6, seed=0))
    for r in results:
        assert r.goal in (0, 1)
        assert r.steps < 300


def test_nd_goes_to_the_lower_group_in_asym3() -> None:
    results = run_trials(make_specs(["nd"], ["asym3"], runs=6, seed=0))
    assert all(r.goal in (1, 2) for r in results)


def test_potential_field_is_trapped_at_the_midpoint_in_sym2_without_noise() -> None:
    r = run_trial(TrialSpec("pf", "sym2", 0, 0, env=EnvConfig(noise_sigma=0.0, max_steps=200)))
    assert r.trapped
    np.testing.assert_allclose(r.trajectory_m[-1], [5.0, 0.0], atol=1e-3)


def test_weighted_sum_mpc_is_trapped_and_soft_min_mpc_reaches_in_sym2() -> None:
    env = EnvConfig(max_steps=120)
    mpc1 = run_trial(TrialSpec("mpc1", "sym2", 0, 0, env=env))
    mpc2 = run_trial(TrialSpec("mpc2", "sym2", 0, 0, env=env))
    assert mpc1.trapped
    np.testing.assert_allclose(mpc1.trajectory_m[-1], [5.0, 0.0], atol=0.2)
    assert mpc2.goal in (0, 1)


def test_specs_cover_every_cell_and_run() -> None:
    specs = make_specs(["pf", "nd"], ["sym2", "asym3"], runs=3, seed=5)
    assert len(specs) == 12
    assert {(s.planner, s.layout, s.run_index) for s in specs} == {
        (p, lay, r) for p in ("pf", "nd") for lay in ("sym2", "asym3") for r in range(3)
    }


@pytest.mark.parametrize(
    ("planners", "layouts", "match"),
    [
        (["nd", "dwa"], ["sym2"], "allowed: nd, pf, mpc1, mpc2, rl"),
        (["nd"], ["sym2", "ring"], "allowed: sym2, sym3, asym3"),
        ([], ["sym2"], "allowed: nd"),
    ],
)
def test_unknown_names_are_rejected_with_the_allowed_ones(
    planners: list[str], layouts: list[str], match: str
) -> None:
    with pytest.raises(ConfigError, match=match):
        make_specs(planners, layouts, runs=1, seed=0)


def test_unknown_executor_is_rejected() -> None:
    with pytest.raises(ConfigError, match="allowed: local, ray"):
        run_trials(make_specs(["pf"], ["sym2"], 1, 0), executor="dask")


@pytest.mark.skipif(importlib.util.find_spec("ray") is not None, reason="ray is installed")
def test_ray_executor_without_ray_says_which_extra_to_install() -> None:
    with pytest.raises(OptionalDependencyError, match=r"\[ray\]"):
        run_trials(make_specs(["pf"], ["sym2"], 1, 0), executor="ray")


def test_process_pool_gives_the_same_outcomes_as_in_process() -> None:
    env = EnvConfig(max_steps=60)
    specs = make_specs(["nd", "pf"], ["sym2"], runs=2, seed=1, env=env)
    serial = run_trials(specs, jobs=1)
    pooled = run_trials(specs, jobs=2)
    assert [(r.planner, r.run_index, r.goal, r.steps) for r in serial] == [
        (r.planner, r.run_index, r.goal, r.steps) for r in pooled
    ]
    for a, b in zip(serial, pooled, strict=True):
        np.testing.assert_array_equal(a.trajectory_m, b.trajectory_m)


@pytest.mark.parametrize(("layout", "mpc1_steps"), [("sym3", 30), ("asym3", 90)])
def test_soft_min_mpc_reaches_and_weighted_sum_mpc_settles_at_the_centroid(
    layout: str, mpc1_steps: int
) -> None:
    # The goals' centroid: the start in sym3, (5.5, -1.17) m in asym3 (0.97 m from goal 1).
    centroid = get_layout(layout).goals_m.mean(axis=0)
    mpc1 = run_trial(TrialSpec("mpc1", layout, 0, 0, env=EnvConfig(max_steps=mpc1_steps)))
    assert mpc1.trapped
    np.testing.assert_allclose(mpc1.trajectory_m[-1], centroid, atol=0.25)
    assert run_trial(TrialSpec("mpc2", layout, 0, 0, env=EnvConfig(max_steps=80))).goal is not None
