"""Start the SITL vehicle as a subprocess on free loopback ports (for ``sitl``-marked tests)."""

from __future__ import annotations

import asyncio
import contextlib
import json
import socket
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
    more ``python -m sitl`` options (e.g. ``--rtp-port``). Started by the one launcher,
    :class:`companion.missions.sitl_process.SitlProcess`."""
    from companion.missions.sitl_process import SitlProcess, SitlRequest

    request = SitlRequest(
        scenario=scenario,
        truth_path=tmp_path / "truth.jsonl",
        autopilot=autopilot,  # type: ignore[arg-type]
        extra_args=(() if camera else ("--no-camera",)) + tuple(extra_args),
    )
    async with SitlProcess(request, ready_timeout_s=30.0) as sitl:
        info = sitl.ready.raw
        assert info["ready"] is True
        yield info


async def sitl_control(port: int, request: dict[str, Any]) -> dict[str, Any]:
    reader, writer = await asyncio.open_connection("127.0.0.1", port)
    try:
        writer.write((json.dumps(request) + "\n").encode())
        await writer.drain()
        return json.loads(await asyncio.wait_for(reader.readline(), 10.0))
    finally:
        writer.close()
