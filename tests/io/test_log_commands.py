"""`companion replay` and `companion report` on a recorded synthetic flight."""

from __future__ import annotations

import numpy as np
import pytest
import yaml
from typer.testing import CliRunner

from companion.cli import app
from companion.controller import ControllerConfig, NeuralController
from companion.evidence import create_stage
from companion.recorder import FlightRecorder, channels
from companion.recorder.replay import replay_log
from tests.io.flight import CONTROLLER, DT_S, EVIDENCE, N_STEPS, flight_frame, fly_and_record

runner = CliRunner()


@pytest.fixture(scope="module")
def flight(tmp_path_factory):
    path = tmp_path_factory.mktemp("flight") / "log"
    committed = fly_and_record(path)
    assert committed, "the synthetic flight must contain a decision"
    return path


def test_replay_reproduces_the_recorded_decisions(flight):
    result = replay_log(flight)
    assert result.match
    assert result.steps == result.steps_with_frame == N_STEPS
    assert len(result.recorded) == len(result.replayed) >= 1
    assert all(p.ok and p.angle_deg is not None and p.angle_deg < 5 for p in result.pairs)
    agreement = result.eigen_agreement()
    assert agreement is not None and agreement[0] < 0.05


def test_replay_detects_a_different_direction(tmp_path):
    fly_and_record(tmp_path / "log", tamper_direction=True)
    result = replay_log(tmp_path / "log")
    assert not result.match
    cli = runner.invoke(app, ["replay", str(tmp_path / "log")])
    assert cli.exit_code == 1
    assert "MISMATCH" in cli.output


def test_replay_cli_reports_a_match(flight):
    cli = runner.invoke(app, ["replay", str(flight)])
    assert cli.exit_code == 0, cli.output
    assert "MATCH" in cli.output and f"updates: {N_STEPS}" in cli.output


def test_replay_with_a_config_file_and_without_any_config(tmp_path, flight):
    cfg = tmp_path / "companion.yaml"
    cfg.write_text(yaml.safe_dump({"evidence": EVIDENCE, "controller": CONTROLLER}))
    assert replay_log(flight, cfg).match
    bare = tmp_path / "bare"
    rec = FlightRecorder.open(bare)
    rec.log(channels.TELEMETRY, 1.0, {"yaw_deg": 0.0})
    rec.close()
    cli = runner.invoke(app, ["replay", str(bare)])
    assert cli.exit_code == 2
    assert "--config" in cli.output


def test_replay_reads_the_services_older_channel_names(tmp_path):
    """channels frame/controller/events, images without seq, one image every 2nd update."""
    stage = create_stage(EVIDENCE)
    controller = NeuralController.from_config(ControllerConfig.model_validate(CONTROLLER))
    rec = FlightRecorder.open(tmp_path / "log")
    prev_phase = None
    for i in range(N_STEPS):
        frame = flight_frame(i)
        out = controller.update(stage.process(frame), DT_S)
        now = frame.t_capture_s + 0.01
        if out.committed_now:
            rec.log("events", now, {"event": "committed"})
        rec.log("controller", now, {
            "seq": frame.seq, "t_capture_s": frame.t_capture_s, "phase": out.phase.value,
            "eigenvalue_real": float(np.real(out.eigenvalue)),
            "direction_body": list(out.direction_body) if out.direction_body else None,
        })
        if i % 2 == 0:
            rec.log_image("frame", frame.t_capture_s, frame.image_bgr)
        prev_phase = out.phase
    rec.close()
    assert prev_phase is not None
    cfg = tmp_path / "c.yaml"
    cfg.write_text(yaml.safe_dump({"evidence": EVIDENCE, "controller": CONTROLLER}))
    result = replay_log(tmp_path / "log", cfg, time_tolerance_s=0.5)
    assert result.steps == N_STEPS and result.steps_with_frame == N_STEPS // 2
    assert result.recorded  # derived from the phase turning to "committed"
    assert result.match


def test_report_writes_the_figures(tmp_path, flight):
    cli = runner.invoke(app, ["report", str(flight), "--out", str(tmp_path / "fig")])
    assert cli.exit_code == 0, cli.output
    names = sorted(p.name for p in (tmp_path / "fig").iterdir())
    assert names == ["activity.png", "eigenvalue.png", "heading.png", "trajectory.png"]
    for name in names:
        assert (tmp_path / "fig" / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_report_on_a_missing_log_is_a_clear_error(tmp_path):
    cli = runner.invoke(app, ["report", str(tmp_path / "nope"), "--out", str(tmp_path / "f")])
    assert cli.exit_code == 2
    assert "no such file" in cli.output


def test_replay_resizes_frames_logged_smaller_than_flown(tmp_path):
    fly_and_record(tmp_path / "log", image_max_width_px=128)
    result = replay_log(tmp_path / "log")
    assert result.resized_frames == N_STEPS
    assert result.match  # the decision survives the 2x reduction of the logged frames


def test_replay_names_the_bad_key_of_an_incompatible_config(tmp_path, flight):
    cfg = tmp_path / "c.yaml"
    cfg.write_text(yaml.safe_dump({"evidence": EVIDENCE, "controller": {"no_such_key": 1}}))
    cli = runner.invoke(app, ["replay", str(flight), "--config", str(cfg)])
    assert cli.exit_code == 2
    assert "controller.no_such_key" in cli.output
