"""Start ``python -m sitl`` as a subprocess and wait for its ready line (for tests and tools).

::

    async with sitl_process("--autopilot", "ardupilot", "--scenario", "six") as sitl:
        await mavsdk.add_any_connection(sitl.info["mavlink_url"])
        ...
    records = read_truth(sitl.truth_path)

Unless given, ``--mavlink-port`` is a free UDP port and ``--bind-port``, ``--camera-port`` and
``--control-port`` are 0 (any free port), so parallel runs never collide; the ready line says
which ports were bound. Leaving the block sends SIGTERM and waits for a clean exit (then kills).
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import os
import signal
import socket
import sys
from collections.abc import AsyncIterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

REPO_ROOT = Path(__file__).resolve().parents[1]


class SitlProcessError(RuntimeError):
    """The SITL subprocess exited or stayed silent before printing its ready line."""


def free_udp_port() -> int:
    """A UDP port on 127.0.0.1 that was free a moment ago."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@dataclass
class SitlProcess:
    process: asyncio.subprocess.Process
    info: dict[str, Any]  # the ready line

    @property
    def mavlink_url(self) -> str:
        return str(self.info["mavlink_url"])

    @property
    def camera_url(self) -> str | None:
        return self.info["camera_url"]

    @property
    def control_port(self) -> int:
        return int(self.info["control_port"])

    @property
    def truth_path(self) -> Path:
        return Path(self.info["truth_path"])

    async def stop(self, timeout_s: float = 10.0) -> int:
        """SIGTERM, wait for the exit code; kill after ``timeout_s``. Idempotent."""
        proc = self.process
        if proc.returncode is None:
            with contextlib.suppress(ProcessLookupError):
                proc.send_signal(signal.SIGTERM)
            try:
                async with asyncio.timeout(timeout_s):
                    await proc.wait()
            except TimeoutError:
                proc.kill()
                await proc.wait()
        if proc.returncode is None:
            raise RuntimeError("stop: expected proc.returncode is not None")
        return proc.returncode


def _has(args: tuple[str, ...], flag: str) -> bool:
    return any(a == flag or a.startswith(flag + "=") for a in args)


@contextlib.asynccontextmanager
async def sitl_process(
    *args: str,
    ready_timeout_s: float = 60.0,
    stderr: int | None = asyncio.subprocess.DEVNULL,
) -> AsyncIterator[SitlProcess]:
    """Run ``python -m sitl *args`` (from the repository root) until the block ends."""
    argv = list(args)
    if not _has(args, "--mavlink-port") and not _has(args, "--instance"):
        argv += ["--mavlink-port", str(free_udp_port())]
    for flag in ("--bind-port", "--camera-port", "--control-port"):
        if not _has(args, flag) and not _has(args, "--instance"):
            argv += [flag, "0"]
    env = {
        **os.environ,
        "PYTHONPATH": os.pathsep.join([str(REPO_ROOT), os.environ.get("PYTHONPATH", "")]),
    }
    proc = await asyncio.create_subprocess_exec(
        sys.executable, "-m", "sitl", *argv,
        cwd=REPO_ROOT, env=env, stdout=asyncio.subprocess.PIPE, stderr=stderr,
    )  # fmt: skip
    handle: SitlProcess | None = None
    try:
        if proc.stdout is None:
            raise RuntimeError("sitl_process: expected proc.stdout is not None")
        try:
            async with asyncio.timeout(ready_timeout_s):
                line = await proc.stdout.readline()
        except TimeoutError:
            raise SitlProcessError(f"no ready line within {ready_timeout_s} s: {argv}") from None
        if not line:
            await proc.wait()
            raise SitlProcessError(f"python -m sitl exited with {proc.returncode}: {argv}")
        info = json.loads(line)
        if not info.get("ready"):
            raise SitlProcessError(f"unexpected first line from python -m sitl: {line!r}")
        handle = SitlProcess(proc, info)
        yield handle
    finally:
        if handle is None:
            handle = SitlProcess(proc, {})
        await handle.stop()
