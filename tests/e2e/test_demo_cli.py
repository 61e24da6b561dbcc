"""``companion demo --headless --json`` as a user runs it: a subprocess, judged from its last
stdout line and from the SITL's ground truth."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from sitl.truth import events, read_truth

pytestmark = [pytest.mark.sitl, pytest.mark.slow]

REPO_ROOT = Path(__file__).resolve().parents[2]


def test_demo_cli_headless_json_symmetric_two_targets(tmp_path):
    env = dict(os.environ)
    env["PYTHONPATH"] = str(REPO_ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    out = tmp_path / "demo"
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "companion",
            "demo",
            "--headless",
            "--json",
            "--out",
            str(out),
            "--seed",
            "3",
            "--timeout-s",
            "60",
        ],
        cwd=REPO_ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=240,
        check=False,
    )
    lines = [line for line in proc.stdout.splitlines() if line.strip()]
    assert lines, f"no output; stderr:\n{proc.stderr[-3000:]}"
    result = json.loads(lines[-1])
    assert proc.returncode == 0, (result, proc.stderr[-3000:])
    for key in (
        "reached_target",
        "decision_time_s",
        "decision_position_m",
        "flight_time_s",
        "loop_latency_ms",
        "log_path",
        "report_paths",
    ):
        assert key in result
    # judged from the ground truth the SITL wrote
    truth = read_truth(result["truth_path"])
    reached = events(truth, "target_reached")
    assert reached and reached[0]["id"] == result["reached_target"] in ("left", "right")
    assert result["decision_time_s"] is not None and result["decision_before_arrival"] is True
    assert len(result["decision_position_m"]) == 3
    assert set(result["loop_latency_ms"]) >= {"p50", "p99"}
    assert result["loop_latency_ms"]["p99"] >= result["loop_latency_ms"]["p50"] > 0
    assert Path(result["log_path"]).exists()
    assert result["report_paths"] and all(Path(p).is_file() for p in result["report_paths"])
    assert events(truth, "touchdown"), "the demo did not land"
    # both processes shut down cleanly: the SITL wrote its stop record on SIGTERM
    assert truth[-1]["event"] == "stop"
