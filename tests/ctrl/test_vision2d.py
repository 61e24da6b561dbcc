"""The 2-D simulated-vision world: analytic evidence and the closed-loop statistics."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from companion.fov import decision_separation_deg
from companion.research.sim.scenarios import HARD_CASES, SCENARIOS, get_scenario
from companion.research.sim.vision2d import (
    disk_coverage,
    pinhole_column_edges_rad,
    run_batch,
    run_trial,
    summarise,
)

REPO = Path(__file__).resolve().parents[2]


def test_pinhole_edges_are_symmetric_and_span_the_fov() -> None:
    e = pinhole_column_edges_rad(64, 110.0)
    assert e.shape == (65,)
    assert math.degrees(e[-1]) == pytest.approx(55.0) and e[0] == pytest.approx(-e[-1])
    np.testing.assert_allclose(e, -e[::-1], atol=1e-12)


def test_disk_coverage_matches_the_subtended_angle() -> None:
    edges = pinhole_column_edges_rad(256, 110.0)
    widths = np.diff(edges)
    disks = np.array([[5.0, 1.0, 0.6]])
    cov = disk_coverage(np.zeros(2), 0.0, disks, edges)
    d = math.hypot(5.0, 1.0)
    assert float(cov[0] @ widths) == pytest.approx(2.0 * math.asin(0.6 / d), rel=1e-9)
    centre = math.degrees(
        float((cov[0] * widths) @ (edges[:-1] + edges[1:]) / 2 / (cov[0] @ widths))
    )
    assert centre == pytest.approx(math.degrees(math.atan2(1.0, 5.0)), abs=0.1)  # to the right


def test_disk_coverage_occlusion_behind_and_yaw() -> None:
    edges = pinhole_column_edges_rad(64, 110.0)
    near_far = np.array([[3.0, 0.0, 0.5], [8.0, 0.0, 0.5]])  # the far disk hides behind the near
    cov = disk_coverage(np.zeros(2), 0.0, near_far, edges)
    assert cov[1].sum() == 0.0 and cov[0].sum() > 0.0
    assert np.all(cov.sum(axis=0) <= 1.0 + 1e-12)
    behind = disk_coverage(np.zeros(2), 0.0, np.array([[-5.0, 0.0, 0.5]]), edges)
    assert behind.sum() == 0.0
    turned = disk_coverage(np.zeros(2), 90.0, np.array([[0.0, 5.0, 0.5]]), edges)  # face east
    np.testing.assert_allclose(
        turned, disk_coverage(np.zeros(2), 0.0, np.array([[5.0, 0.0, 0.5]]), edges)
    )


def test_every_scenario_builds_and_runs() -> None:
    for name in SCENARIOS:
        sc = get_scenario(name)
        r = run_trial(sc, 1)
        assert r.duration_s > 0.0


@pytest.mark.slow
def test_sym2_closed_loop_200_trials_decide_in_view_at_the_predicted_separation() -> None:
    sc = get_scenario("sym2")
    assert sc.controller.hfov_deg == 110.0 and sc.controller.cols == 64
    results = run_batch(sc, 200, seed=2024)
    s = summarise(sc, results)
    assert s["reach_rate"] >= 0.97
    left, right = s["reached_counts"]
    assert 0.40 <= left / 200 <= 0.60 and 0.40 <= right / 200 <= 0.60
    assert s["stalled"] == 0
    # the commitment names the target the robot then flies to (a commitment declared while the
    # state was still in transit pointed at the other one in 8 of these 200 runs)
    assert s["commit_toward_reached"] >= 196
    predicted = decision_separation_deg(sc.controller.alpha_eff, sc.controller.kappa)
    for r in results:
        assert r.commit_kind == "bifurcation"  # the neural bifurcation, not a target leaving
        assert r.both_in_view_at_decision and r.both_in_view_at_commit
        assert abs(r.separation_at_decision_deg - predicted) < 10.0
        assert r.t_commit_s <= r.t_reach_s


@pytest.mark.slow
def test_asym2_prefers_the_larger_target() -> None:
    sc = get_scenario("asym2")
    results = run_batch(sc, 100, seed=7)
    s = summarise(sc, results)
    assert s["larger_chosen_rate"] >= 0.90
    assert s["stalled"] == 0 and s["reach_rate"] >= 0.97
    # here the state first leans to the smaller target, then the larger one wins: the
    # commitment must report the final choice (it named the smaller one in 41 of 100 runs when
    # a single option while the eigenvalue was still positive counted as committed)
    assert s["commit_toward_reached"] >= 95


@pytest.mark.slow
def test_literal_parameters_never_decide_by_bifurcation() -> None:
    """Without the mechanism the robot still reaches targets, but every decision is a target
    leaving the view (why reach rate and split alone prove nothing)."""
    sc = get_scenario("literal-bg")
    results = run_batch(sc, 20, seed=5)
    s = summarise(sc, results)
    assert s["reach_rate"] == 1.0
    assert s["bifurcation_decisions"] == 0 and s["vision_decisions"] == 20
    assert s["both_in_view_at_commit"] == 0


@pytest.mark.slow
def test_multi_visits_targets_with_both_kinds_of_decision() -> None:
    sc = get_scenario("multi")
    r = run_trial(sc, 11, record=True)
    assert len(r.reached_sequence) >= 4 and not r.stalled
    kinds = {k for _, k, _, _ in r.events}
    assert {"indecision", "bifurcation", "vision"} <= kinds


@pytest.mark.slow
def test_cli_json_and_figures(tmp_path: Path) -> None:
    env = dict(os.environ, PYTHONPATH=str(REPO))
    cmd = [sys.executable, "-m", "companion", "sim", "vision2d", "--scenario", "sym2"]
    cmd += ["--runs", "3", "--seed", "1", "--json", "--trials", "--figures", str(tmp_path)]
    proc = subprocess.run(cmd, cwd=REPO, env=env, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    data = json.loads(proc.stdout)
    assert data["summary"]["runs"] == 3 and len(data["trials"]) == 3
    assert (tmp_path / "fig4_sym2.png").stat().st_size > 10_000
    assert (tmp_path / "fig4_sym2_separation.png").exists()
    bad = subprocess.run(
        [sys.executable, "-m", "companion", "sim", "vision2d", "--scenario", "nope"],
        cwd=REPO,
        env=env,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert bad.returncode != 0 and "unknown scenario" in bad.stderr


@pytest.mark.slow
def test_dropouts_and_clutter_do_not_break_the_in_view_decision() -> None:
    sc = replace(get_scenario("sym2"), evidence_dropout_prob=0.2, evidence_false_prob=0.01)
    results = run_batch(sc, 40, seed=9)
    s = summarise(sc, results)
    assert s["reach_rate"] >= 0.97 and s["stalled"] == 0
    assert s["bifurcation_decisions"] >= 38 and s["both_in_view_at_commit"] >= 38
    assert abs(s["decision_separation_deg"]["mean"] - s["predicted_separation_deg"]) < 10.0


@pytest.mark.slow
@pytest.mark.parametrize(
    ("hfov_deg", "target_sep_deg", "alpha_eff"), [(60.0, 40.0, 6.0), (120.0, 70.0, 4.0)]
)
def test_predictor_holds_at_both_ends_of_the_realistic_fov_range(
    hfov_deg: float, target_sep_deg: float, alpha_eff: float
) -> None:
    """kappa chosen by the tuning recipe (kappa_for_separation) for a 60 and a 120 deg camera:
    the sym2 pair decides by bifurcation, in view, at the separation asked for."""
    from companion.fov import kappa_for_separation
    from companion.research.sim.scenarios import ours_controller

    kappa = kappa_for_separation(target_sep_deg, alpha_eff)
    cc = ours_controller(hfov_deg=hfov_deg, kappa=kappa, alpha_eff=alpha_eff)
    sc = replace(get_scenario("sym2"), controller=cc)
    results = run_batch(sc, 10, seed=3)
    s = summarise(sc, results)
    assert s["predicted_separation_deg"] == pytest.approx(target_sep_deg)
    assert s["reach_rate"] == 1.0 and s["stalled"] == 0
    assert s["bifurcation_decisions"] == 10 and s["both_in_view_at_commit"] == 10
    for r in results:
        assert abs(r.separation_at_decision_deg - target_sep_deg) < 10.0
        assert r.separation_at_commit_deg < hfov_deg


def test_position_noise_is_seeded_and_moves_the_vehicle() -> None:
    """The world's optional state noise (a position random walk): reproducible per seed, it
    changes the path, and the in-view bifurcation survives 5 cm/sqrt(s)."""
    noisy = replace(get_scenario("sym2"), position_noise_m_sqrt_s=0.05)
    a, b = run_trial(noisy, 4, record=True), run_trial(noisy, 4, record=True)
    clean = run_trial(replace(noisy, position_noise_m_sqrt_s=0.0), 4, record=True)
    assert a.trace is not None and b.trace is not None and clean.trace is not None
    assert a.trace.pos_ne_m == b.trace.pos_ne_m
    n = min(len(a.trace.pos_ne_m), len(clean.trace.pos_ne_m))
    gap = np.hypot(*(np.array(a.trace.pos_ne_m[:n]) - np.array(clean.trace.pos_ne_m[:n])).T)
    assert gap.max() > 0.02
    assert a.reached >= 0 and not a.stalled
    assert a.commit_kind == "bifurcation" and a.both_in_view_at_commit


@pytest.mark.slow
def test_dropped_frames_do_not_flip_the_choice() -> None:
    """20 % of frames all-zero: the commitment names the target the robot then reaches (with
    the state relaxing on every dropped frame, 9 of these 40 runs flew to the other target
    after committing, and the split was 10 / 30)."""
    sc = replace(get_scenario("sym2"), evidence_dropout_prob=0.2)
    s = summarise(sc, run_batch(sc, 40, seed=9))
    assert s["reach_rate"] == 1.0 and s["stalled"] == 0 and s["both_in_view_at_commit"] == 40
    assert s["commit_toward_reached"] >= 38
    left, right = s["reached_counts"]
    assert min(left, right) >= 12


# --- issue 11: the hard cases of a world we did not build, 200 seeded trials each ---


@pytest.mark.slow
@pytest.mark.parametrize("name", HARD_CASES)
def test_hard_case_commitments_hold_and_name_the_target_reached(name: str) -> None:
    """Binary evidence, 4-9 px targets, pinhole 90-120 deg, with and without 256 -> 64
    averaging, position noise, the shipped controller: the first commitment names the target
    finally reached in >= 95 % of 200 trials, reversals in <= 2 %, every commitment with both
    targets in view; symmetric cases split 40-60 % and lose stability within 10 deg of the
    predictor (the commitment within 10 deg after it in >= 99 % of the trials); the nearer
    target wins >= 90 %."""
    sc = get_scenario(name)
    results = run_batch(sc, 200, seed=0)
    s = summarise(sc, results)
    assert s["reach_rate"] == 1.0 and s["stalled"] == 0
    assert s["first_commit_toward_reached"] >= 190
    assert s["trials_with_reversal"] <= 4
    assert s["both_in_view_at_commit"] == 200
    left, right = s["reached_counts"]
    if name.startswith("hard-sym"):
        assert 80 <= left <= 120
        pred = s["predicted_separation_deg"]
        lags = []
        for r in results:
            if math.isfinite(r.separation_at_decision_deg):
                assert abs(r.separation_at_decision_deg - pred) <= 10.0
            if math.isfinite(r.separation_at_decision_deg) and r.t_decision_s <= r.t_commit_s:
                lags.append(r.separation_at_commit_deg - r.separation_at_decision_deg)
            else:  # decided without a crossing (binary evidence is never exactly symmetric)
                assert abs(r.separation_at_commit_deg - pred) <= 10.0
        # the commitment follows the loss of stability within 10 deg in >= 99 % of the trials
        # (the tail, 10.7 and 12.7 deg in 2 of 200 in hard-sym120-avg, is a state that leaned
        # one way and swung over before committing: the commitment then names the winner)
        assert min(lags) >= 0.0 and max(lags) <= 15.0
        assert sum(1 for x in lags if x > 10.0) <= 2
    else:
        assert s["nearer_chosen_rate"] >= 0.9


def test_disk_coverage_fast_path_matches_brute_force_sampling() -> None:
    """Disks that do not overlap in azimuth take the vectorised path; it must equal the
    covered fraction of each pixel sampled at 200 points (to the sampling error)."""
    rng = np.random.default_rng(5)
    edges = pinhole_column_edges_rad(64, 110.0)
    for _ in range(30):
        disks = np.c_[rng.uniform(2.0, 9.0, 3), rng.uniform(-4.0, 4.0, 3), rng.uniform(0.1, 0.6, 3)]
        yaw = float(rng.uniform(-30.0, 30.0))
        cov = disk_coverage(np.zeros(2), yaw, disks, edges)
        frac = (np.arange(200) + 0.5) / 200
        az = edges[:-1, None] + frac[None, :] * np.diff(edges)[:, None]  # (64, 200)
        rel = np.arctan2(disks[:, 1], disks[:, 0]) - math.radians(yaw)
        half = np.arcsin(disks[:, 2] / np.hypot(disks[:, 0], disks[:, 1]))
        inside = np.abs(az[None] - rel[:, None, None]) <= half[:, None, None]  # (3, 64, 200)
        if (inside.sum(axis=0) > 1).any():
            continue  # overlapping in azimuth: occlusion, the general path
        np.testing.assert_allclose(cov, inside.mean(axis=2), atol=0.011)
