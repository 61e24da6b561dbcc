"""`companion run` as a real process (as systemd runs it) against the SITL: READY=1, the flight
commands over the control socket, WATCHDOG=1 while flying, and SIGTERM's shutdown phases."""

from __future__ import annotations

import asyncio
import os
import signal
import socket
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from companion.control_socket import ControlClient
from companion.recorder import channels as ch
from companion.recorder import read_log

from .sitl_fixture import REPO, running_sitl, sitl_control

pytestmark = [pytest.mark.sitl, pytest.mark.timeout(180)]


class Notifications:
    """Drains the notify socket continuously (as systemd does) and remembers what came."""

    def __init__(self, sink: socket.socket) -> None:
        self.sink = sink
        self.got: list[str] = []

    async def drain(self) -> None:
        loop = asyncio.get_running_loop()
        while True:
            self.got.append((await loop.sock_recv(self.sink, 4096)).decode())

    async def wait_for(self, wanted: str, timeout_s: float) -> None:
        async with asyncio.timeout(timeout_s):
            while not any(wanted in m for m in self.got):
                await asyncio.sleep(0.02)


async def test_companion_run_notifies_systemd_flies_and_shuts_down_on_sigterm(
    tmp_path: Path,
) -> None:
    async with running_sitl(tmp_path, "px4", camera=True) as info:
        sock_path = tmp_path / "control.sock"
        cfg = {
            "link": {"address": info["mavlink_url"], "connect_timeout_s": 20.0},
            "camera": {"kind": "mjpeg", "url": info["camera_url"]},
            "recorder": {"directory": str(tmp_path / "logs")},
            "control_socket": {"path": str(sock_path)},
        }
        cfg_path = tmp_path / "companion.yaml"
        cfg_path.write_text(yaml.safe_dump(cfg))
        notify_path = tmp_path / "notify"
        sink = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        sink.bind(str(notify_path))
        sink.setblocking(False)
        notes = Notifications(sink)
        draining = asyncio.create_task(notes.drain())
        env = {**os.environ, "PYTHONPATH": str(REPO), "NOTIFY_SOCKET": str(notify_path),
               "WATCHDOG_USEC": "2000000"}
        proc = await asyncio.create_subprocess_exec(
            sys.executable, "-m", "companion", "run", "--config", str(cfg_path),
            cwd=REPO, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
        )
        try:
            await notes.wait_for("READY=1", 30.0)
            assert oct(sock_path.stat().st_mode & 0o777) == oct(0o660)
            async with ControlClient(sock_path) as client:
                await client.request("arm")
                await client.request("takeoff", {"altitude_m": 5.0})
                await client.request("start")
                status = await client.request("status")
                assert status["loop"]["mode"] == "active"
            await notes.wait_for("WATCHDOG=1", 5.0)
            await asyncio.sleep(1.0)
            proc.send_signal(signal.SIGTERM)
            await notes.wait_for("STOPPING=1", 15.0)
            assert await asyncio.wait_for(proc.wait(), 20.0) == 0
            vehicle = await sitl_control(info["control_port"], {"cmd": "status"})
            assert vehicle["mode"] in ("AUTO.LOITER", "HOLD", "LOITER"), vehicle  # left offboard
            assert vehicle["in_air"] is True  # it holds; it did not drop
            assert not sock_path.exists()
            logs = list((tmp_path / "logs").iterdir())
            assert len(logs) == 1
            setpoints = [r for r in read_log(logs[0], [ch.SETPOINT])]
            assert len(setpoints) > 20  # flushed on shutdown, readable
        finally:
            if proc.returncode is None:
                proc.kill()
                await proc.wait()
            draining.cancel()
            sink.close()
