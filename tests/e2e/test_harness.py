"""The e2e harness itself: free ports, the SITL subprocess, its control endpoint, teardown."""

from __future__ import annotations

import pytest

from companion.errors import MissionError
from companion.missions.ports import free_ports
from companion.missions.sitl_process import SitlProcess, SitlRequest
from companion.missions.truth import read_truth

pytestmark = pytest.mark.sitl


def test_free_ports_are_distinct():
    ports = free_ports()
    numbers = [ports.mavlink_port, ports.bind_port, ports.camera_port, ports.control_port]
    assert len(set(numbers)) == 4 and all(1024 <= p <= 65535 for p in numbers)


async def test_sitl_subprocess_ready_control_and_teardown(tmp_path):
    ports = free_ports()
    sitl = SitlProcess(SitlRequest(scenario="sym2", truth_path=tmp_path / "truth.jsonl"), ports)
    async with sitl:
        ready = sitl.ready
        assert ready.mavlink_url == f"udpin://127.0.0.1:{ports.mavlink_port}"
        assert ready.camera_url == f"http://127.0.0.1:{ports.camera_port}/stream.mjpg"
        status = await sitl.status()
        assert status["ok"] and status["armed"] is False and status["mode"]
        with pytest.raises(MissionError, match="refused fault 'nonsense'"):
            await sitl.inject("nonsense")
        pid = sitl.pid
    assert sitl.returncode is not None and pid is not None
    records = read_truth(tmp_path / "truth.jsonl")
    assert records[0]["event"] == "start" and records[-1]["event"] == "stop"


async def test_sitl_start_failure_is_a_clear_error(tmp_path):
    sitl = SitlProcess(
        SitlRequest(scenario="no-such-scenario", truth_path=tmp_path / "t.jsonl"), free_ports()
    )
    with pytest.raises(MissionError, match="exited with code"):
        await sitl.start()
    assert sitl.returncode is not None
