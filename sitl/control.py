"""Runtime control endpoint: loopback TCP, one JSON object per line in, one JSON reply per line.

Requests:

- ``{"fault": "link_loss", "duration_s": 2}`` (optionally ``"params": {...}``): apply a fault now.
  Reply ``{"ok": true, "fault": "link_loss", "t_s": 12.3, "duration_s": 2}``.
- ``{"cmd": "status"}``: ``{"ok": true, "t_s", "mode", "armed", "in_air", "position_ned_m",
  "yaw_deg", "battery_percent", "link_up", "active_faults"}``.
- anything else: ``{"ok": false, "error": "<what was wrong and what is allowed>"}``.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
from collections.abc import Callable
from typing import Any

from sitl.faults import FaultError, FaultInjector

log = logging.getLogger(__name__)

MAX_LINE_BYTES = 64 * 1024


class ControlServer:
    def __init__(
        self,
        faults: FaultInjector,
        status: Callable[[], dict[str, Any]],
        host: str = "127.0.0.1",
        port: int = 0,
    ) -> None:
        self._faults = faults
        self._status = status
        self.host = host
        self.port = port
        self._server: asyncio.Server | None = None
        self._clients: set[asyncio.Task[None]] = set()

    async def start(self) -> None:
        self._server = await asyncio.start_server(
            self._on_client, self.host, self.port, limit=MAX_LINE_BYTES
        )
        self.port = self._server.sockets[0].getsockname()[1]

    async def close(self) -> None:
        if self._server is not None:
            self._server.close()
            for task in list(self._clients):
                task.cancel()
            for task in list(self._clients):
                with contextlib.suppress(asyncio.CancelledError, Exception):
                    await task
            with contextlib.suppress(Exception):
                await self._server.wait_closed()
            self._server = None

    async def _on_client(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        task = asyncio.current_task()
        if task is None:
            raise RuntimeError("_on_client: expected task is not None")
        self._clients.add(task)
        try:
            while True:
                try:
                    line = await reader.readline()
                except (ValueError, asyncio.LimitOverrunError):
                    writer.write(
                        _reply(
                            {"ok": False, "error": f"request longer than {MAX_LINE_BYTES} bytes"}
                        )
                    )
                    break
                if not line:
                    break
                if not line.strip():
                    continue
                writer.write(_reply(self.handle_line(line)))
                await writer.drain()
        except (ConnectionError, asyncio.IncompleteReadError):
            pass
        finally:
            self._clients.discard(task)
            writer.close()
            with contextlib.suppress(Exception):
                await writer.wait_closed()

    def handle_line(self, line: bytes) -> dict[str, Any]:
        try:
            request = json.loads(line)
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            return {"ok": False, "error": f"not JSON: {exc}"}
        if not isinstance(request, dict):
            return {"ok": False, "error": "request must be a JSON object"}
        if "fault" in request:
            extra = sorted(set(request) - {"fault", "duration_s", "params"})
            if extra:
                return {
                    "ok": False,
                    "error": f"unknown keys {extra}; allowed: fault, duration_s, params",
                }
            try:
                fault = self._faults.trigger(
                    str(request["fault"]),
                    request.get("duration_s", 0.0),
                    request.get("params") or {},
                )
            except FaultError as exc:
                return {"ok": False, "error": str(exc)}
            return {
                "ok": True,
                "fault": fault.kind,
                "t_s": round(fault.at_s, 4),
                "duration_s": fault.duration_s,
            }
        if request.get("cmd") == "status":
            return {"ok": True, **self._status()}
        return {"ok": False, "error": 'expected {"fault": KIND, ...} or {"cmd": "status"}'}


def _reply(obj: dict[str, Any]) -> bytes:
    return (json.dumps(obj, default=str) + "\n").encode()
