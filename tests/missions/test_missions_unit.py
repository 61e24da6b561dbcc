"""Unit tests of the mission plumbing: config merge, truth tailing, decision geometry,
Monte-Carlo aggregation, the SITL command line and the ready line."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from companion.errors import ConfigError
from companion.missions.config import build_service_config, deep_merge
from companion.missions.montecarlo import aggregate
from companion.missions.ports import SitlPorts
from companion.missions.sitl_process import SitlRequest, parse_ready_line, sitl_command
from companion.missions.summary import decision_geometry
from companion.missions.truth import Truth, TruthTail

PORTS = SitlPorts(mavlink_port=40001, bind_port=40002, camera_port=40003, control_port=40004)


def test_deep_merge_merges_nested_and_replaces_on_a_new_kind():
    base = {"evidence": {"kind": "hsv", "saturation_min": 0.3}, "link": {"a": 1, "b": 2}}
    merged = deep_merge(base, {"link": {"b": 3}, "evidence": {"kind": "flow"}})
    assert merged["link"] == {"a": 1, "b": 3}
    assert merged["evidence"] == {"kind": "flow"}
    assert deep_merge(base, {"evidence": {"saturation_min": 0.5}})["evidence"] == {
        "kind": "hsv",
        "saturation_min": 0.5,
    }
    assert base["link"] == {"a": 1, "b": 2}  # not modified


def test_service_config_has_the_sitl_addresses(tmp_path):
    cfg = build_service_config(
        mavlink_url=PORTS.mavlink_url,
        camera_url=PORTS.camera_url,
        log_dir=tmp_path / "logs",
        overrides={"evidence": {"kind": "flow"}},
    )
    assert cfg.link.address == "udpin://127.0.0.1:40001"
    assert cfg.camera.url == "http://127.0.0.1:40003/stream.mjpg"
    assert cfg.evidence.kind == "flow"
    assert cfg.control_socket.enabled is False
    assert Path(cfg.recorder.directory) == tmp_path / "logs"


def test_a_bad_override_names_the_key(tmp_path):
    with pytest.raises(ConfigError, match="speed_m_s"):
        build_service_config(
            mavlink_url=PORTS.mavlink_url,
            camera_url=PORTS.camera_url,
            log_dir=tmp_path,
            overrides={"controller": {"speed_m_s": -1.0}},
        )


def test_sitl_command_and_ready_line(tmp_path):
    request = SitlRequest(scenario="six", truth_path=tmp_path / "t.jsonl", seed=4)
    argv = sitl_command(request, PORTS)
    for flag, value in (("--mavlink-port", "40001"), ("--bind-port", "40002"),
                        ("--camera-port", "40003"), ("--control-port", "40004"),
                        ("--scenario", "six"), ("--seed", "4")):  # fmt: skip
        assert argv[argv.index(flag) + 1] == value
    assert parse_ready_line("sitl: listening\n", PORTS, request) is None
    assert parse_ready_line('{"ready": false}', PORTS, request) is None
    line = json.dumps({"ready": True, "mavlink_url": "udpin://127.0.0.1:40001",
                       "camera_url": "http://127.0.0.1:40003/stream.mjpg", "control_port": 40004,
                       "autopilot": "px4", "scenario": "six"})  # fmt: skip
    ready = parse_ready_line(line, PORTS, request)
    assert ready is not None and ready.control_port == 40004 and ready.autopilot == "px4"


def _state(t: float, n: float, e: float, yaw: float = 0.0) -> dict:
    return {"event": "state", "t_s": t, "wall_time_s": 100.0 + t, "position_ned_m": [n, e, -2.5],
            "velocity_ned_m_s": [1.0, 0.0, 0.0], "yaw_deg": yaw, "in_air": True,
            "mode": "OFFBOARD"}  # fmt: skip


def test_truth_tail_reads_only_complete_lines(tmp_path):
    path = tmp_path / "truth.jsonl"
    tail = TruthTail(path)
    assert tail.poll() == []  # no file yet
    first = json.dumps(_state(0.0, 0.0, 0.0)) + "\n"
    second = json.dumps(_state(1.0, 1.0, 0.0))
    path.write_text(first + second[:10])
    assert len(tail.poll()) == 1
    with path.open("a") as f:
        f.write(second[10:] + "\n")
    assert len(tail.poll()) == 1 and len(tail.records) == 2
    truth = tail.truth()
    assert truth.position_at(100.5)[0] == pytest.approx(0.5)


def test_decision_geometry_bearings_and_separation():
    targets = {"event": "targets", "t_s": 0.0, "wall_time_s": 100.0,
               "targets": [{"id": "left", "position_ned_m": [10.0, -10.0, -2.5]},
                           {"id": "right", "position_ned_m": [10.0, 10.0, -2.5]}]}  # fmt: skip
    truth = Truth([_state(0.0, 0.0, 0.0), targets, _state(1.0, 0.0, 0.0)])
    geo = decision_geometry(truth, 100.5, "right")
    assert geo is not None
    assert geo.bearings_deg == {"left": -45.0, "right": 45.0}
    assert geo.separation_deg == pytest.approx(90.0)
    assert geo.distances_m["left"] == pytest.approx(14.142, abs=1e-3)


def test_aggregate_counts_the_split_and_the_geometry():
    runs = [
        {"seed": 1, "success": True, "reached_target": "left", "decision_time_s": 8.0,
         "decision_position_m": [6.0, 0.0, -2.5], "decision_before_arrival": True,
         "decision_geometry": {"separation_deg": 60.0, "distances_m": {"a": 8.0, "b": 8.0}}},
        {"seed": 2, "success": True, "reached_target": "right", "decision_time_s": 10.0,
         "decision_position_m": [7.0, 0.0, -2.5], "decision_before_arrival": True,
         "decision_geometry": {"separation_deg": 70.0, "distances_m": {"a": 6.0, "b": 6.0}}},
        {"seed": 3, "success": False, "reached_target": None, "failure": "timeout"},
    ]  # fmt: skip
    out = aggregate("sym2", runs)
    assert out["decision_split"] == {"None": 1, "left": 1, "right": 1}
    assert out["succeeded"] == 2 and out["decided_before_arrival"] == 2
    assert out["decision_separation_deg"]["mean"] == pytest.approx(65.0)
    assert out["decision_distance_m"]["mean"] == pytest.approx(7.0)
    assert out["failures"] == {"3": "timeout"}


def test_reversals_are_counted_in_the_mission_summary_and_the_monte_carlo():
    """Issue 11: a change of mind after the commitment (the loop's ``reversal`` event) is
    counted per mission (after the mission start) and over a Monte-Carlo batch."""
    from companion.missions.summary import summarise

    truth = Truth([_state(0.0, 0.0, 0.0), _state(1.0, 0.0, 0.0)])
    events = [(99.0, "reversal"), (100.5, "committed"), (101.0, "reversal"), (102.0, "reversal")]
    s = summarise(
        spec_scenario="sym2", autopilot="px4", seed=1, truth=truth, targets_to_reach=1,
        mission_start_wall_s=100.2, mission_end_wall_s=None, loop_events=events, samples=[],
        latency_ms={}, log_path=None, truth_path=Path("truth.jsonl"),
    )  # fmt: skip
    assert s.reversals == 2  # the one before the mission started does not count
    assert s.as_json()["reversals"] == 2
    out = aggregate("sym2", [{"seed": 1, "reversals": 2}, {"seed": 2, "reversals": 0}, {"seed": 3}])
    assert out["reversals"] == 2 and out["runs_with_reversal"] == 1
