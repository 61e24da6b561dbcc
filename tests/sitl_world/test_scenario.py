"""Scenario files: every shipped one loads; bad ones fail naming file, key and what is allowed."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from sitl.scenario import (
    CAMERA_FAULT_KINDS,
    FAULT_KINDS,
    FaultSpec,
    ScenarioError,
    list_scenarios,
    load_scenario,
)

PAPER_SCENARIOS = ("sym2", "asym2", "asym3", "six", "track3")


def _write(tmp_path: Path, text: str, name: str = "bad.yaml") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def test_paper_scenarios_are_shipped() -> None:
    assert set(PAPER_SCENARIOS) <= set(list_scenarios())


@pytest.mark.parametrize("name", list_scenarios())
def test_every_shipped_scenario_loads(name: str) -> None:
    s = load_scenario(name)
    assert s.name == name
    assert s.targets, "a scenario without targets gives the product nothing to decide"
    assert s.description


def test_every_camera_fault_has_an_example_scenario() -> None:
    kinds = {f.kind for n in list_scenarios() for f in load_scenario(n).faults}
    assert set(CAMERA_FAULT_KINDS) <= kinds
    modes = {
        f.params["mode"]
        for n in list_scenarios()
        for f in load_scenario(n).faults
        if f.kind == "camera_freeze"
    }
    assert modes == {"stall", "stuck"}


def test_base_merges_and_faults_replace() -> None:
    base = load_scenario("sym2")
    variant = load_scenario("faults-freeze")
    assert variant.targets == base.targets
    assert variant.camera == base.camera
    assert [f.kind for f in variant.faults] == ["camera_freeze"]


def test_unknown_key_names_file_key_and_allowed(tmp_path: Path) -> None:
    p = _write(
        tmp_path,
        "targets:\n  - {id: a, radius_m: 1, position_ned_m: [5, 0, -2], colour: [0, 255, 0]}\n",
    )
    with pytest.raises(ScenarioError) as err:
        load_scenario(p)
    msg = str(err.value)
    assert str(p) in msg
    assert "targets[0].colour" in msg
    assert "unknown key" in msg and "color_rgb" in msg  # the allowed keys are listed


def test_bad_literal_lists_allowed_values(tmp_path: Path) -> None:
    p = _write(
        tmp_path, "autopilot: px5\ntargets: [{id: a, radius_m: 1, position_ned_m: [5, 0, -2]}]\n"
    )
    with pytest.raises(ScenarioError) as err:
        load_scenario(p)
    msg = str(err.value)
    assert str(p) in msg and "autopilot" in msg and "'px4'" in msg and "'ardupilot'" in msg


@pytest.mark.parametrize(
    ("body", "key", "hint"),
    [
        ("camera: {rate_hz: 60}", "camera.rate_hz", "less than or equal to 30"),
        ("camera: {hfov_deg: 0}", "camera.hfov_deg", "greater than 10"),
        ("targets: [{id: a, shape: sphere, position_ned_m: [1, 0, -2]}]", "targets[0]", "radius_m"),
        (
            "targets: [{id: a, shape: cone, radius_m: 1, position_ned_m: [1, 0, -2]}]",
            "targets[0].shape",
            "'sphere'",
        ),
        (
            "targets: [{id: a, radius_m: 1, color_rgb: [0, 300, 0], position_ned_m: [1, 0, -2]}]",
            "targets[0].color_rgb[1]",
            "255",
        ),
        (
            "faults: [{kind: camera_melt, at_s: 1, duration_s: 1}]",
            "faults[0].kind",
            "'camera_freeze'",
        ),
        (
            "faults: [{kind: camera_freeze, at_s: 1, duration_s: 1, params: {mode: melt}}]",
            "faults[0]",
            "'stuck'",
        ),
        (
            "faults: [{kind: frame_drop, at_s: 1, duration_s: 1, params: {}}]",
            "faults[0]",
            "every_nth",
        ),
        (
            "faults: [{kind: camera_latency, at_s: 1, duration_s: 1, params: {latency: 0.2}}]",
            "faults[0]",
            "latency_s",
        ),
        (
            "duration_s: 10\nfaults: [{kind: link_loss, at_s: 20, duration_s: 1}]",
            "",
            "after the run",
        ),
    ],
)
def test_bad_values_name_key_and_allowed(tmp_path: Path, body: str, key: str, hint: str) -> None:
    text = body
    if "targets" not in body:
        text += "\ntargets: [{id: a, radius_m: 1, position_ned_m: [5, 0, -2]}]"
    p = _write(tmp_path, text + "\n")
    with pytest.raises(ScenarioError) as err:
        load_scenario(p)
    msg = str(err.value)
    assert str(p) in msg
    assert key in msg
    assert hint in msg


def test_duplicate_ids_and_bad_waypoints(tmp_path: Path) -> None:
    dup = _write(
        tmp_path,
        "targets:\n  - {id: a, radius_m: 1, position_ned_m: [5, 0, -2]}\n"
        "  - {id: a, radius_m: 1, position_ned_m: [6, 0, -2]}\n",
    )
    with pytest.raises(ScenarioError, match="unique"):
        load_scenario(dup)
    wp = _write(
        tmp_path,
        "targets:\n  - id: a\n    radius_m: 1\n    position_ned_m: [5, 0, -2]\n"
        "    trajectory: {kind: waypoints, waypoints: [{t_s: 5, offset_ned_m: [0, 0, 0]},"
        " {t_s: 2, offset_ned_m: [1, 0, 0]}]}\n",
        "wp.yaml",
    )
    with pytest.raises(ScenarioError, match="strictly increasing"):
        load_scenario(wp)


def test_unknown_name_and_bad_yaml(tmp_path: Path) -> None:
    with pytest.raises(ScenarioError) as err:
        load_scenario("no-such-scenario")
    assert "sym2" in str(err.value)  # lists what exists
    with pytest.raises(ScenarioError, match="not valid YAML"):
        load_scenario(_write(tmp_path, "targets: [\n"))
    with pytest.raises(ScenarioError, match="mapping"):
        load_scenario(_write(tmp_path, "- 1\n- 2\n", "list.yaml"))


def test_base_cycle_is_an_error(tmp_path: Path) -> None:
    _write(tmp_path, "base: b.yaml\n", "a.yaml")
    _write(tmp_path, "base: a.yaml\n", "b.yaml")
    with pytest.raises(ScenarioError, match="cycle"):
        load_scenario(tmp_path / "a.yaml")


def test_fault_spec_validates_when_built_in_code() -> None:
    f = FaultSpec(kind="camera_latency", at_s=1.0, duration_s=2.0, params={"latency_s": 0.25})
    assert f.params == {"latency_s": 0.25}
    filled = FaultSpec(kind="camera_freeze", at_s=0.0, duration_s=1.0)
    assert filled.params == {"mode": "stall", "repeat_seq": False}
    with pytest.raises(ValueError, match="duration_s > 0"):
        FaultSpec(kind="camera_freeze", at_s=0.0, duration_s=0.0)
    assert set(FAULT_KINDS) == {
        "link_loss",
        "camera_freeze",
        "frame_drop",
        "corrupt_frames",
        "camera_latency",
        "mode_switch",
        "low_battery",
    }


def test_scenario_objects_are_frozen() -> None:
    s = load_scenario("sym2")
    with pytest.raises(ValueError):
        s.camera.rate_hz = 30  # type: ignore[misc]


def _sphere_radii(name: str) -> dict[str, float]:
    return {t.id: t.radius_m for t in load_scenario(name).targets}


def test_paper_scenarios_have_the_papers_layout() -> None:
    """What makes each scenario the paper's: symmetry, the one asymmetry, the counts."""
    sym2 = load_scenario("sym2")
    left, right = sym2.targets
    (ln, le, ld), (rn, re, rd) = left.position_ned_m, right.position_ned_m
    assert (ln, ld) == (rn, rd) and le == -re != 0  # mirror images about the start heading
    assert left.shape == right.shape == "sphere" and left.radius_m == right.radius_m
    assert sym2.vehicle.start_yaw_deg == 0 and sym2.vehicle.start_ned_m == (0, 0, 0)

    asym2 = _sphere_radii("asym2")
    assert asym2["left_large"] == pytest.approx(1.5 * asym2["right_small"])
    assert [t.position_ned_m for t in load_scenario("asym2").targets] == [
        left.position_ned_m,
        right.position_ned_m,
    ]

    asym3 = load_scenario("asym3")
    assert len(asym3.targets) == 3 and len(set(_sphere_radii("asym3").values())) == 1
    by_id = {t.id: t.position_ned_m for t in asym3.targets}
    assert by_id["left"] == left.position_ned_m and by_id["right"] == right.position_ned_m
    gap_m = math.dist(by_id["left"], by_id["left_outer"])
    assert gap_m < math.dist(by_id["left"], by_id["right"]) / 2  # a group of two on the left

    six = load_scenario("six")
    assert len(six.targets) == 6 and {t.shape for t in six.targets} == {"sphere", "box"}
    assert all(t.trajectory is None and t.vanish_on_reach for t in six.targets)

    track3 = load_scenario("track3")
    assert len(track3.targets) == 3 and all(t.trajectory is not None for t in track3.targets)
