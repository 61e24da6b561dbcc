"""`python -m sitl` as a subprocess: ready line, MAVSDK, control endpoint, clean SIGTERM."""

from __future__ import annotations

import asyncio
import json
import os
import signal
import sys
from pathlib import Path

import pytest

from sitl.truth import read_truth
from tests.sitl_vehicle.helpers import free_udp_port
from tests.sitl_vehicle.mavsdk_client import connect

pytestmark = pytest.mark.sitl
REPO = Path(__file__).resolve().parents[2]


async def control(port: int, request: dict) -> dict:
    reader, writer = await asyncio.open_connection("127.0.0.1", port)
    writer.write((json.dumps(request) + "\n").encode())
    await writer.drain()
    reply = json.loads(await reader.readline())
    writer.close()
    await writer.wait_closed()
    return reply


async def _spawn(*entry: str, truth: Path) -> tuple[asyncio.subprocess.Process, int]:
    """``python <entry...>`` on free ports (a free UDP port for MAVLink, 0 for the others) with
    the truth file; returns the process (stdout and stderr piped) and the MAVLink port."""
    mav_port = free_udp_port()
    cmd = [
        sys.executable, *entry,
        "--mavlink-port", str(mav_port),
        "--bind-port", "0",
        "--camera-port", "0",
        "--control-port", "0",
        "--truth", str(truth),
    ]  # fmt: skip
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    proc = await asyncio.create_subprocess_exec(
        *cmd, cwd=REPO, env=env, stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.PIPE
    )
    return proc, mav_port


async def test_python_m_sitl_ready_line_mavsdk_and_clean_sigterm(tmp_path):
    truth = tmp_path / "truth.jsonl"
    proc, mav_port = await _spawn("-m", "sitl", "--autopilot", "px4", truth=truth)
    try:
        async with asyncio.timeout(30):
            line = await proc.stdout.readline()
        info = json.loads(line)
        assert info["ready"] is True and info["autopilot"] == "px4" and info["scenario"] == "sym2"
        assert info["mavlink_url"] == f"udpin://127.0.0.1:{mav_port}"
        assert info["camera_url"].startswith("http://127.0.0.1:")
        assert info["camera_url"].endswith("/stream.mjpg")
        assert Path(info["truth_path"]) == truth

        async with connect(info["mavlink_url"]) as c:
            await c.action.arm()
            status = await control(info["control_port"], {"cmd": "status"})
            assert status["ok"] and status["armed"] and status["mode"] == "HOLD"
            bad = await control(info["control_port"], {"fault": "meteor_strike"})
            assert not bad["ok"] and "allowed" in bad["error"]
            ack = await control(info["control_port"], {"fault": "camera_freeze", "duration_s": 0.5})
            assert ack["ok"] and ack["fault"] == "camera_freeze"

        proc.send_signal(signal.SIGTERM)
        async with asyncio.timeout(10):
            rc = await proc.wait()
        assert rc == 0
    finally:
        if proc.returncode is None:
            proc.kill()
            await proc.wait()
    records = read_truth(truth)
    assert records[0]["event"] == "start" and records[-1]["event"] == "stop"
    assert [r["kind"] for r in records if r["event"] == "fault_begin"] == ["camera_freeze"]
    assert any(r["event"] == "armed" for r in records)


async def test_sitl_process_helper_ardupilot_and_errors(tmp_path):
    """The one launcher (companion.missions.sitl_process) without explicit ports: a free MAVLink
    port, the others chosen by the SITL and read from its ready line."""
    from companion.errors import MissionError
    from companion.missions.sitl_process import SitlProcess, SitlRequest

    truth = tmp_path / "t.jsonl"
    request = SitlRequest(truth_path=truth, autopilot="ardupilot", extra_args=("--no-camera",))
    async with SitlProcess(request) as p:
        assert p.ready.camera_url is None and p.ready.raw["autopilot"] == "ardupilot"
        async with connect(p.ready.mavlink_url, ardupilot=True) as c:
            assert await c.param.get_param_float("GUID_TIMEOUT") == pytest.approx(3.0)
    assert p.returncode == 0
    assert read_truth(truth)[-1]["event"] == "stop"
    with pytest.raises(MissionError, match="exited with code 2"):
        async with SitlProcess(SitlRequest(scenario="no-such-scenario", truth_path=truth)):
            pass


async def test_companion_sitl_defaults_prints_addresses_and_stops_on_sigint(tmp_path):
    """`companion sitl` with no scenario named: sym2 on PX4, addresses on stderr, the ready line
    on stdout; it runs until interrupted (Ctrl-C) and then leaves a complete truth file."""
    truth = tmp_path / "truth.jsonl"
    proc, mav_port = await _spawn("-m", "companion", "sitl", truth=truth)
    try:
        async with asyncio.timeout(30):
            info = json.loads(await proc.stdout.readline())
        assert info["ready"] is True
        assert (info["scenario"], info["autopilot"]) == ("sym2", "px4")
        assert info["mavlink_url"] == f"udpin://127.0.0.1:{mav_port}"
        await asyncio.sleep(1.5)  # still running: it only stops when told
        assert proc.returncode is None
        status = await control(info["control_port"], {"cmd": "status"})
        assert status["ok"] and status["t_s"] > 1.0
        proc.send_signal(signal.SIGINT)
        async with asyncio.timeout(10):
            stdout_rest, stderr = await proc.communicate()
    finally:
        if proc.returncode is None:
            proc.kill()
            await proc.wait()
    assert proc.returncode == 0 and stdout_rest == b""  # one JSON line on stdout, nothing else
    text = stderr.decode()
    for address in (info["mavlink_url"], info["camera_url"], str(info["control_port"]), str(truth)):
        assert address in text, (address, text)
    assert "stopped (SIGINT)" in text
    records = read_truth(truth)
    assert records[0]["scenario"] == "sym2" and records[-1]["event"] == "stop"
