"""Targets over time: static ones stay put, moving ones follow smooth scripted paths."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sitl.scenario import Scenario, ScenarioError, TargetSpec, load_scenario
from sitl.world import World


def _pos(world: World, t_s: float) -> dict[str, np.ndarray]:
    return {s.id: np.array(s.position_ned_m) for s in world.targets_at(t_s)}


def test_static_targets_stay_at_their_position() -> None:
    s = load_scenario("sym2")
    w = World(s)
    for t in (0.0, 10.0, 100.0):
        for state, spec in zip(w.targets_at(t), s.targets, strict=True):
            assert state.position_ned_m == spec.position_ned_m
            assert state.velocity_ned_m_s == (0.0, 0.0, 0.0)


def test_track3_formation_then_one_leaves_then_two_separate() -> None:
    w = World(load_scenario("track3"))

    def spread(t: float, a: str, b: str) -> float:
        p = _pos(w, t)
        return float(np.linalg.norm(p[a] - p[b]))

    # formation: constant spacing while the group moves forward
    start, mid = _pos(w, 21.0), _pos(w, 39.0)
    assert mid["a"][0] - start["a"][0] > 8.0
    for a, b in (("a", "b"), ("b", "c"), ("a", "c")):
        assert spread(39.0, a, b) == pytest.approx(spread(21.0, a, b), abs=1e-6)
    # c leaves while a and b stay together
    assert spread(55.0, "b", "c") > 5 * spread(40.0, "b", "c")
    assert spread(55.0, "a", "b") == pytest.approx(spread(40.0, "a", "b"), abs=1e-6)
    # then a and b separate
    assert spread(80.0, "a", "b") > 10 * spread(55.0, "a", "b")


def test_moving_targets_are_smooth_and_bounded() -> None:
    w = World(load_scenario("track3"))
    dt = 0.02
    ts = np.arange(0.0, 90.0, dt)
    pos = np.array([[s.position_ned_m for s in w.targets_at(t)] for t in ts])  # (T, 3, 3)
    vel = np.diff(pos, axis=0) / dt
    acc = np.diff(vel, axis=0) / dt
    speed = np.linalg.norm(vel, axis=-1)
    assert speed.max() < 1.25  # a quadrotor's unhurried pace (docs: below 1.2 m/s)
    assert np.linalg.norm(acc, axis=-1).max() < 0.3  # smooth (docs: below 0.25 m/s^2)
    assert speed[ts[:-1] >= 80.0].max() < 1e-9  # from 80 s each hovers
    # the reported velocity is the derivative of the position
    reported = np.array([[s.velocity_ned_m_s for s in w.targets_at(t)] for t in ts[:-1]])
    assert np.abs(reported - vel).max() < 0.05


def test_circle_trajectory() -> None:
    spec = TargetSpec.model_validate(
        {
            "id": "c",
            "radius_m": 0.5,
            "position_ned_m": [10.0, 0.0, -3.0],
            "trajectory": {"kind": "circle", "radius_m": 2.0, "period_s": 8.0},
        }
    )
    w = World(Scenario(name="c", targets=(spec,)))
    for t in np.linspace(0, 16, 33):
        (s,) = w.targets_at(float(t))
        n, e, d = s.position_ned_m
        assert math.hypot(n - 10.0, e) == pytest.approx(2.0)
        assert d == -3.0
        assert np.linalg.norm(s.velocity_ned_m_s) == pytest.approx(2 * math.pi * 2.0 / 8.0)
    (q,) = w.targets_at(2.0)  # a quarter lap clockwise from north is east
    assert q.position_ned_m[1] == pytest.approx(2.0)


def test_vanish_on_reach() -> None:
    w = World(load_scenario("six"))
    assert len(w.targets_at(0.0)) == 6
    w.mark_reached("t1", 12.0)
    assert "t1" in {s.id for s in w.targets_at(11.9)}
    assert "t1" not in {s.id for s in w.targets_at(12.0)}
    with pytest.raises(ScenarioError, match="allowed"):
        w.mark_reached("t99", 1.0)
