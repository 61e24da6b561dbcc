"""A dead recorder is visible (issue 13 item 8): with the disk full (ENOSPC: writes to
/dev/full) the recorder stops, the flight goes on, and the recorder, the service's status, the
``companion status`` table and the mission summary all say so."""

from __future__ import annotations

import asyncio
import os
import time
from pathlib import Path

import pytest

from companion.recorder import FlightRecorder, RecorderConfig, channels, recorder_status

pytestmark = pytest.mark.skipif(not os.path.exists("/dev/full"),
                                reason="needs /dev/full (Linux) to fill the disk")


def _full_disk_after_first_segment(log_dir: Path) -> None:
    """The next segment the recorder opens is /dev/full: every write fails with ENOSPC."""
    (log_dir / "segment-000002.mcap").symlink_to("/dev/full")


def _wait(predicate, timeout_s: float = 10.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not predicate():
        assert time.monotonic() < deadline, "timed out"
        time.sleep(0.02)


def test_a_full_disk_stops_the_recorder_and_it_says_why(tmp_path: Path, caplog) -> None:
    rec = FlightRecorder.open(tmp_path / "log", RecorderConfig(segment_s=1.0,
                                                              flush_interval_s=0.05))
    _full_disk_after_first_segment(tmp_path / "log")
    assert rec.healthy and rec.error is None
    assert recorder_status(rec)["ok"] is True
    t0 = time.monotonic()
    while rec.healthy and time.monotonic() - t0 < 10.0:
        rec.log(channels.TELEMETRY, time.time(), {"x": 1.0})
        time.sleep(0.01)
    assert not rec.healthy
    assert "No space left on device" in (rec.error or "")
    assert rec.log(channels.TELEMETRY, time.time(), {"x": 1.0}) is False  # refused, counted
    assert rec.flush(0.1) is False
    status = recorder_status(rec)
    assert status["ok"] is False and "No space left on device" in status["error"]
    assert status["dropped"] >= 1 and rec.stats().error == status["error"]
    rec.close()  # still idempotent and quiet
    rec.close()
    assert "flight recorder stopped on an error" in caplog.text


def test_recorders_without_stats_are_reported_ok() -> None:
    class Null:
        def log(self, *args: object) -> bool:
            return True

    assert recorder_status(Null()) == {"ok": True, "error": None, "written": None,
                                       "dropped": None}


async def test_the_service_status_and_the_status_table_show_a_dead_recorder(
    tmp_path: Path,
) -> None:
    from rich.console import Console

    from companion.commands.service import status_table
    from companion.service import run_service
    from companion.vehicle.fake import FakeLink
    from tests.service.conftest import FakeCamera, FakeController, FakeEvidence, service_config

    cfg = service_config(recorder={"enabled": True, "directory": str(tmp_path),
                                   "segment_s": 1.0, "flush_interval_s": 0.05})
    link = FakeLink()
    async with run_service(cfg, link=link, camera=FakeCamera(), evidence=FakeEvidence(),
                           controller=FakeController()) as svc:
        assert svc.status()["recorder"]["ok"] is True
        assert svc.log_path is not None
        _full_disk_after_first_segment(svc.log_path)
        async with asyncio.timeout(10.0):
            while svc.status()["recorder"]["ok"]:
                link.refresh()
                await asyncio.sleep(0.05)
        status = svc.status()
        assert "No space left on device" in status["recorder"]["error"]
        assert status["phase"] == "running"  # the flight goes on
    console = Console(width=200, record=True)
    console.print(status_table(status))
    text = console.export_text()
    assert "recorder" in text and "STOPPED" in text and "No space left on device" in text


def test_the_mission_summary_reports_a_dead_recorder(tmp_path: Path) -> None:
    from companion.missions.demo import summary_lines
    from companion.missions.summary import summarise
    from companion.missions.truth import Truth

    truth_path = tmp_path / "truth.jsonl"
    truth_path.write_text("")
    samples = [
        (1.0, {"recorder": {"ok": True, "error": None}}),
        (2.0, {"recorder": {"ok": False, "error": "OSError: [Errno 28] No space left on device"}}),
        (3.0, {}),
    ]
    summary = summarise(
        spec_scenario="sym2", autopilot="px4", seed=0, truth=Truth([]),
        targets_to_reach=1, mission_start_wall_s=None, mission_end_wall_s=None,
        loop_events=[], samples=samples, latency_ms={}, log_path=tmp_path / "log",
        truth_path=truth_path,
    )
    assert summary.recorder_error == "OSError: [Errno 28] No space left on device"
    assert summary.as_json()["recorder_error"] == summary.recorder_error
    lines = "\n".join(summary_lines(summary))
    assert "flight log: " in lines and "RECORDER STOPPED: OSError: [Errno 28] No space" in lines
