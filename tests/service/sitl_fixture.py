"""Start the SITL vehicle as a subprocess on free loopback ports (for ``sitl``-marked tests)."""

from __future__ import annotations

import asyncio
import contextlib
import json
import os
import socket
import subprocess
import sys
from collections.abc import AsyncIterator
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[2]


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@contextlib.asynccontextmanager
async def running_sitl(
    tmp_path: Path, autopilot: str, scenario: str = "sym2", camera: bool = False,
    extra_args: tuple[str, ...] = (),
) -> AsyncIterator[dict[str, Any]]:
    """Yields the SITL's ready line (``mavlink_url``, ``control_port``, ...); ``extra_args`` are
    more ``python -m sitl`` options (e.g. ``--rtp-port``)."""
    port = free_udp_port()
    args = [
        sys.executable, "-m", "sitl", "--scenario", scenario, "--autopilot", autopilot,
        "--mavlink-port", str(port), "--bind-port", "0", "--camera-port", "0",
        "--control-port", "0", "--truth", str(tmp_path / "truth.jsonl"),
    ]
    if not camera:
        args.append("--no-camera")
    args += extra_args
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    proc = await asyncio.create_subprocess_exec(
        *args, cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL
    )
    try:
        assert proc.stdout is not None
        line = await asyncio.wait_for(proc.stdout.readline(), 30.0)
        info = json.loads(line)
        assert info["ready"] is True
        yield info
    finally:
        if proc.returncode is None:
            proc.terminate()
            try:
                await asyncio.wait_for(proc.wait(), 10.0)
            except TimeoutError:
                proc.kill()
                await proc.wait()


async def sitl_control(port: int, request: dict[str, Any]) -> dict[str, Any]:
    reader, writer = await asyncio.open_connection("127.0.0.1", port)
    try:
        writer.write((json.dumps(request) + "\n").encode())
        await writer.drain()
        return json.loads(await asyncio.wait_for(reader.readline(), 10.0))
    finally:
        writer.close()
