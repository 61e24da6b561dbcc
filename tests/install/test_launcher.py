"""The one SITL launcher (companion.missions.sitl_process): the truth file is where the caller
asked, relative to the caller's working directory; the SITL dies with its launcher."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from companion.missions.ports import SitlPorts
from companion.missions.sitl_process import SitlProcess, SitlRequest, sitl_command
from companion.missions.truth import read_truth

pytestmark = pytest.mark.sitl


def test_command_is_python_m_sitl_with_absolute_paths(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)
    (tmp_path / "mine.yaml").write_text("base: sym2\n")
    request = SitlRequest(scenario="mine.yaml", truth_path=Path("run/truth.jsonl"))
    argv = sitl_command(request, SitlPorts(40001, 40002, 40003, 40004))
    assert argv[:4] == [sys.executable, "-m", "sitl", "--die-with-parent"]
    assert argv[argv.index("--truth") + 1] == str(tmp_path / "run" / "truth.jsonl")
    assert argv[argv.index("--scenario") + 1] == str(tmp_path / "mine.yaml")
    named = sitl_command(SitlRequest(scenario="sym2"))  # a shipped name stays a name
    assert named[named.index("--scenario") + 1] == "sym2"
    assert named[named.index("--bind-port") + 1] == "0"  # no ports given: the SITL picks


async def test_relative_truth_path_is_relative_to_the_callers_directory(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)
    async with SitlProcess(
        SitlRequest(truth_path=Path("out/t.jsonl"), extra_args=("--no-camera",))
    ) as sitl:
        assert sitl.ready.truth_path == tmp_path / "out" / "t.jsonl"
    records = read_truth(tmp_path / "out" / "t.jsonl")
    assert records[0]["event"] == "start" and records[-1]["event"] == "stop"
    assert (tmp_path / "out" / "t.sitl.log").is_file()


_LAUNCHER = """
import asyncio, sys
from pathlib import Path
from companion.missions.sitl_process import SitlProcess, SitlRequest

async def main():
    sitl = SitlProcess(SitlRequest(truth_path=Path(sys.argv[1]), extra_args=("--no-camera",)))
    await sitl.start()
    print(sitl.pid, flush=True)
    await asyncio.sleep(120)

asyncio.run(main())
"""


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:
        with open(f"/proc/{pid}/stat") as f:  # a zombie waiting for its reaper counts as gone
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except FileNotFoundError:
        return False


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="PR_SET_PDEATHSIG is Linux's")
def test_the_sitl_dies_when_its_launcher_is_killed(tmp_path: Path) -> None:
    launcher = subprocess.Popen(
        [sys.executable, "-c", _LAUNCHER, str(tmp_path / "t.jsonl")],
        stdout=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        assert launcher.stdout is not None
        sitl_pid = int(launcher.stdout.readline())
        assert _alive(sitl_pid)
        launcher.send_signal(signal.SIGKILL)  # no cleanup code of ours runs
        launcher.wait(10)
        deadline = time.monotonic() + 15
        while _alive(sitl_pid) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert not _alive(sitl_pid), "the SITL outlived its launcher"
    finally:
        if launcher.poll() is None:
            launcher.kill()
            launcher.wait()
        if launcher.stdout is not None:
            launcher.stdout.close()
    # It stopped cleanly on the SIGTERM the kernel sent: the truth file is complete.
    assert read_truth(tmp_path / "t.jsonl")[-1]["event"] == "stop"
