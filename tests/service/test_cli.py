"""The CLI as a new user meets it: bad config files, no service running, a running service."""

from __future__ import annotations

import asyncio
import json
import threading
import time
from pathlib import Path

import pytest
from typer.testing import CliRunner

from companion.cli import app
from companion.service import run_service
from companion.vehicle.fake import FakeLink

from .conftest import FakeCamera, FakeController, FakeEvidence, make_frame, service_config

BAD_FILES = {
    "unknown key": ("safety:\n  max_sped_m_s: 2\n", ["safety.max_sped_m_s: unknown key",
                                                    "max_speed_m_s"]),
    "out of range": ("safety:\n  max_speed_m_s: 99\n", ["safety.max_speed_m_s",
                                                       "allowed: > 0.0 and <= 20.0"]),
    "wrong type": ("loop:\n  setpoint_rate_hz: fast\n", ["loop.setpoint_rate_hz",
                                                        "valid number"]),
    "yaml syntax": ("safety: {max_speed_m_s: 2\n", ["YAML syntax error at line"]),
}


@pytest.fixture
def no_motors(monkeypatch: pytest.MonkeyPatch) -> list[str]:
    """Fail loudly if anything tries to build a vehicle link."""
    built: list[str] = []

    def forbidden(config: object) -> None:
        built.append("link")
        raise AssertionError("a vehicle link was built from a bad config")

    monkeypatch.setattr("companion.vehicle.open_link", forbidden)
    return built


@pytest.mark.parametrize("case", sorted(BAD_FILES))
@pytest.mark.parametrize("command", [["run", "--config"], ["config", "check"]])
def test_bad_config_files_exit_non_zero_with_a_useful_message(
    tmp_path: Path, case: str, command: list[str], no_motors: list[str]
) -> None:
    text, expected = BAD_FILES[case]
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    result = CliRunner().invoke(app, [*command, str(path)])
    assert result.exit_code == 2
    assert str(path) in result.output
    for part in expected:
        assert part in result.output
    assert no_motors == []


def test_missing_config_file(tmp_path: Path, no_motors: list[str]) -> None:
    result = CliRunner().invoke(app, ["run", "--config", str(tmp_path / "nope.yaml")])
    assert result.exit_code == 2
    assert "no such configuration file" in result.output
    assert no_motors == []


def test_config_check_accepts_the_shipped_file() -> None:
    repo = Path(__file__).resolve().parents[2]
    result = CliRunner().invoke(app, ["config", "check", str(repo / "config" / "companion.yaml")])
    assert result.exit_code == 0
    assert "OK" in result.output


def test_flight_commands_without_a_service_say_what_to_do(tmp_path: Path) -> None:
    result = CliRunner().invoke(app, ["arm", "--socket", str(tmp_path / "none.sock")])
    assert result.exit_code == 1
    assert "is the service running" in result.output


def test_help_of_every_service_command_reads() -> None:
    for command in ["run", "arm", "takeoff", "start", "stop", "land", "return", "status"]:
        result = CliRunner().invoke(app, [command, "--help"])
        assert result.exit_code == 0, command
        assert "Usage" in result.output


class ServiceThread:
    """The service on fakes in its own thread and event loop, with a real control socket."""

    def __init__(self, socket_path: Path) -> None:
        self.socket_path = socket_path
        self.link = FakeLink()
        self.ready = threading.Event()
        self.loop = asyncio.new_event_loop()
        self._stop: asyncio.Event | None = None
        self.thread = threading.Thread(target=self.loop.run_until_complete, args=(self._main(),))

    async def _main(self) -> None:
        self._stop = asyncio.Event()
        cfg = service_config(control_socket={"enabled": True, "path": str(self.socket_path)})
        camera = FakeCamera()
        async with run_service(cfg, link=self.link, camera=camera, evidence=FakeEvidence(),
                               controller=FakeController()):
            self.ready.set()
            seq = 0
            while not self._stop.is_set():
                seq += 1
                camera.push(make_frame(seq, time.time()))
                self.link.refresh()
                await asyncio.sleep(1 / 30)

    def __enter__(self) -> ServiceThread:
        self.thread.start()
        assert self.ready.wait(10.0)
        return self

    def __exit__(self, *exc: object) -> None:
        assert self._stop is not None
        self.loop.call_soon_threadsafe(self._stop.set)
        self.thread.join(10.0)
        self.loop.close()


def test_flight_commands_drive_a_running_service(tmp_path: Path) -> None:
    sock = tmp_path / "c.sock"
    runner = CliRunner()
    with ServiceThread(sock) as svc:
        result = runner.invoke(app, ["arm", "--socket", str(sock)])
        assert result.exit_code == 0, result.output
        assert "armed (px4)" in result.output
        assert svc.link.telemetry().armed
        result = runner.invoke(app, ["takeoff", "--altitude", "100", "--socket", str(sock)])
        assert result.exit_code == 1
        assert "altitude 100 m; allowed: between" in result.output
        result = runner.invoke(app, ["takeoff", "--altitude", "6", "--socket", str(sock)])
        assert result.exit_code == 0, result.output
        result = runner.invoke(app, ["status", "--json", "--socket", str(sock)])
        status = json.loads(result.output.strip().splitlines()[-1])
        assert status["link"]["armed"] is True and status["link"]["relative_altitude_m"] == 6.0
        result = runner.invoke(app, ["status", "--once", "--socket", str(sock)])
        assert result.exit_code == 0
        for row in ["link", "mode", "armed", "altitude", "frame age", "loop latency",
                    "decision state", "chosen direction", "dominant eigenvalue", "command"]:
            assert row in result.output


def test_companion_run_limits_blas_threads_before_numpy_loads() -> None:
    import subprocess
    import sys

    code = (
        "import os, sys\n"
        "for n in ('OPENBLAS_NUM_THREADS', 'OMP_NUM_THREADS', 'MKL_NUM_THREADS'):\n"
        "    os.environ.pop(n, None)\n"
        "from typer.testing import CliRunner\n"
        "from companion.cli import app\n"
        "loaded = []\n"
        "real = os.environ.setdefault\n"
        "def spy(k, v):\n"
        "    loaded.append('numpy' in sys.modules)\n"
        "    return real(k, v)\n"
        "os.environ.setdefault = spy\n"
        "CliRunner().invoke(app, ['run', '--config', '/nonexistent/companion.yaml'])\n"
        "print(os.environ.get('OPENBLAS_NUM_THREADS'), os.environ.get('OMP_NUM_THREADS'), "
        "loaded)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=60, check=True).stdout.split("\n")[-2]
    assert out == "1 1 [False, False, False]"
