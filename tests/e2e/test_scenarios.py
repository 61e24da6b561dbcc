"""The paper's scenarios flown end to end: real service, real MAVSDK over UDP, SITL vehicle and
camera. Every outcome is judged from the SITL's ground truth."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import yaml

from companion.missions.mission import fly_mission
from companion.missions.truth import Truth
from sitl.truth import read_truth

pytestmark = [pytest.mark.sitl, pytest.mark.slow]

REPO_ROOT = Path(__file__).resolve().parents[2]


def visits(truth: Truth, radius_margin_m: float = 0.0) -> list[str]:
    """The targets whose reach radius the vehicle entered, in order, from the true track and
    the targets' first known positions (so a vanished target still counts if re-entered)."""
    first = truth.events("targets")[0]["targets"]
    positions = {t["id"]: np.asarray(t["position_ned_m"], dtype=float) for t in first}
    reached = {r["id"]: r for r in truth.events("target_reached")}
    radius = {tid: 1.1 + radius_margin_m for tid in positions}
    for tid, r in reached.items():
        radius[tid] = max(radius[tid], float(r["distance_m"]) + radius_margin_m)
    sequence: list[str] = []
    inside: str | None = None
    for state in truth.states:
        if not state["in_air"]:
            continue
        p = np.asarray(state["position_ned_m"], dtype=float)
        now = None
        for tid, c in positions.items():
            if np.linalg.norm(p - c) <= radius[tid]:
                now = tid
        if now is not None and now != inside:
            sequence.append(now)
        inside = now
    return sequence


@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
async def test_symmetric_two_targets_one_reached_after_a_decision(fly, autopilot):
    flight = await fly("sym2", autopilot=autopilot)
    await fly_mission(flight)
    truth = Truth(read_truth(flight.truth_path))
    reached = truth.reached()
    assert flight.failure is None, flight.failure
    assert truth.first("start")["autopilot"] == autopilot
    assert [r.target_id for r in reached] in (["left"], ["right"]), reached  # one, not both
    commits = [t for t in flight.event_times("committed") if t >= flight.t_mission_start_s]
    assert commits, "no decision event was recorded"
    assert commits[0] < reached[0].wall_time_s, "the decision came only at arrival"
    # judged from the truth: until the decision the vehicle had not yet turned to a side (it
    # stayed nearer the symmetry axis than to either target's line, 4 m out), and after it it
    # went off the axis to the chosen side
    targets = truth.targets_at(commits[0])
    half_gap_m = 0.5 * abs(targets["left"][1] - targets["right"][1])
    axis_e_m = 0.5 * (targets["left"][1] + targets["right"][1])
    undecided = truth.states_between(flight.t_mission_start_s, commits[0])
    assert undecided, "the decision came before the truth saw the vehicle fly"
    offsets = [abs(s["position_ned_m"][1] - axis_e_m) for s in undecided]
    assert max(offsets) < 0.5 * half_gap_m, (
        f"off the axis before the decision: {max(offsets):.2f} m"
    )
    side = -1.0 if reached[0].target_id == "left" else 1.0
    p = truth.position_at(reached[0].wall_time_s)
    assert p is not None and side * (p[1] - axis_e_m) > 0.5 * half_gap_m
    assert truth.touchdown_wall_s(flight.t_mission_end_s) is not None


def _mirrored_asym2(tmp_path: Path) -> Path:
    """asym2 with the large sphere on the right (so a side bias cannot pass for size)."""
    path = tmp_path / "asym2-mirrored.yaml"
    path.write_text(
        "base: asym2\n"
        "targets:\n"
        "  - {id: left_small, shape: sphere, radius_m: 0.6, color_rgb: [0, 200, 0], "
        "position_ned_m: [13.0, -4.0, -2.5]}\n"
        "  - {id: right_large, shape: sphere, radius_m: 0.9, color_rgb: [0, 200, 0], "
        "position_ned_m: [13.0, 4.0, -2.5]}\n"
    )
    return path


@pytest.mark.parametrize("layout", ["large_left", "large_right"])
async def test_asymmetric_two_targets_the_larger_is_reached(fly, tmp_path, layout):
    if layout == "large_left":
        flight = await fly("asym2")
        larger = "left_large"
    else:
        flight = await fly(str(_mirrored_asym2(tmp_path)), timeout_s=60.0)
        larger = "right_large"
    await fly_mission(flight)
    truth = Truth(read_truth(flight.truth_path))
    assert flight.failure is None, flight.failure
    assert truth.reached_ids() == [larger]


def _six_targets_stay(tmp_path: Path) -> Path:
    """``six`` with targets that stay in the world once reached, so only the service's own
    turn-away and suppression keep it from going back to the target it has just reached (with
    ``vanish_on_reach`` the world would do that for it). Named ``six.yaml``: the mission flies
    it with the ``six`` profile."""
    data = yaml.safe_load((REPO_ROOT / "config" / "scenarios" / "six.yaml").read_text())
    for target in data["targets"]:
        target["vanish_on_reach"] = False
    path = tmp_path / "stay" / "six.yaml"
    path.parent.mkdir()
    path.write_text(yaml.safe_dump(data))
    return path


async def test_six_static_targets_in_sequence(fly):
    flight = await fly(
        "six",
        targets_to_reach=4,
        timeout_s=120.0,
        overrides={"controller": {"speed_m_s": 1.5}},
    )
    await fly_mission(flight)
    truth = Truth(read_truth(flight.truth_path))
    reached = truth.reached_ids()
    assert len(set(reached)) >= 4, (reached, flight.failure)
    sequence = visits(truth)
    assert len(set(sequence)) >= 4
    # (with vanish_on_reach the world removes a reached target, so this part is mostly the
    # world's doing; the next test takes that help away)
    assert all(a != b for a, b in zip(sequence, sequence[1:], strict=False)), sequence


async def test_six_targets_that_stay_the_service_itself_moves_on(fly, tmp_path):
    """With reached targets left in the world, the next target reached is another one: the
    service's turn-away and suppression, not the world, keep it from the target it has just
    reached. (Two targets: the search turn in place at 15 deg/s takes up to 24 s per target.)"""
    flight = await fly(
        str(_six_targets_stay(tmp_path)),
        targets_to_reach=2,
        timeout_s=90.0,
        overrides={"controller": {"speed_m_s": 1.5}},
    )
    await fly_mission(flight)
    truth = Truth(read_truth(flight.truth_path))
    assert flight.failure is None, (truth.reached_ids(), flight.failure)
    sequence = visits(truth)
    assert sequence[:2] == truth.reached_ids()[:2], sequence
    assert len(set(sequence)) >= 2
    assert all(a != b for a, b in zip(sequence, sequence[1:], strict=False)), sequence


def _bearing_deg(p: np.ndarray, yaw_deg: float, q: np.ndarray) -> float:
    d = q - p
    return (math.degrees(math.atan2(d[1], d[0])) - yaw_deg + 180.0) % 360.0 - 180.0


async def test_tracking_three_moving_targets_with_optical_flow(fly):
    flight = await fly("track3", timeout_s=45.0)  # SITL t = 18-63 s: the formation and c leaving
    await fly_mission(flight)
    truth = Truth(read_truth(flight.truth_path))
    assert flight.config.evidence.kind == "flow"
    start = flight.t_mission_start_s
    in_view = []
    follow_ab = []
    heading_ab = []
    for state in truth.states_between(start, flight.t_mission_end_s):
        w = float(state["wall_time_s"])
        targets = truth.targets_at(w)
        p = np.asarray(state["position_ned_m"], dtype=float)
        yaw = float(state["yaw_deg"])
        centroid = np.mean([targets[k] for k in ("a", "b", "c")], axis=0)
        in_view.append(abs(_bearing_deg(p[:2], yaw, centroid[:2])) < 45.0)
        t = float(state["t_s"])
        ab, c = 0.5 * (targets["a"] + targets["b"])[:2], targets["c"][:2]
        if 50.0 <= t <= 60.0:  # c has left; a and b still fly together
            follow_ab.append(np.linalg.norm(p[:2] - ab) < np.linalg.norm(p[:2] - c))
        if 44.0 <= t <= 56.0:  # the split, judged by where the vehicle heads: nearness alone
            # passes a vehicle that turned to c (c flies off sideways, faster than the follower)
            heading_ab.append(abs(_bearing_deg(p[:2], yaw, ab)) < abs(_bearing_deg(p[:2], yaw, c)))
    assert np.mean(in_view) > 0.7, f"group in view only {np.mean(in_view):.0%} of the time"
    assert follow_ab and np.mean(follow_ab) > 0.8, "the larger subgroup (a, b) was not followed"
    assert heading_ab and np.mean(heading_ab) > 0.8, (
        f"headed toward the pair (a, b) rather than c only {np.mean(heading_ab):.0%} of the split"
    )
