"""The local control socket: how the CLI's flight commands talk to the running service.

A Unix stream socket (default ``/run/companion/control.sock``), mode 0660 so only the service's
user and group can open it. Protocol: JSON lines. Each request is one line::

    {"id": 1, "cmd": "arm"}
    {"id": 2, "cmd": "takeoff", "args": {"altitude_m": 5.0}}

and each reply is one line::

    {"id": 1, "ok": true, "result": {...}}
    {"id": 2, "ok": false, "error": {"type": "SafetyError", "message": "..."}}

Commands: ``status`` (read-only; any number of clients), and the driving commands ``arm``,
``takeoff``, ``start``, ``stop``, ``land``, ``return``. Only one client drives at a time: the
first connection that sends a driving command becomes the driver until it disconnects; driving
commands from any other connection get ``{"ok": false, "error": {"type": "ControlSocketError",
...}}`` naming the driver's pid.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import os
import socket
import stat
import struct
from collections.abc import Awaitable, Callable
from pathlib import Path
from typing import Any

from companion.errors import CompanionError, ControlSocketError

DRIVING_COMMANDS = frozenset({"arm", "takeoff", "start", "stop", "land", "return"})
READ_COMMANDS = frozenset({"status"})
MAX_LINE_BYTES = 64 * 1024

Handler = Callable[[str, dict[str, Any]], Awaitable[dict[str, Any]]]


def _peer_pid(writer: asyncio.StreamWriter) -> int | None:
    sock = writer.get_extra_info("socket")
    if sock is None or not hasattr(socket, "SO_PEERCRED"):
        return None
    try:
        creds = sock.getsockopt(socket.SOL_SOCKET, socket.SO_PEERCRED, struct.calcsize("3i"))
    except OSError:
        return None
    pid, _uid, _gid = struct.unpack("3i", creds)
    return pid


class ControlServer:
    """Serves the control socket; ``handler(cmd, args)`` does the work and returns a result."""

    def __init__(self, path: Path, handler: Handler, mode: int = 0o660) -> None:
        self._path = Path(path)
        self._handler = handler
        self._mode = mode
        self._server: asyncio.base_events.Server | None = None
        self._driver: object | None = None
        self._driver_pid: int | None = None
        self._clients: set[asyncio.Task[None]] = set()

    @property
    def path(self) -> Path:
        return self._path

    async def start(self) -> None:
        path = self._path
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
        except PermissionError:
            raise ControlSocketError(
                f"{path}: cannot create {path.parent} (permission denied); under systemd "
                "RuntimeDirectory=companion creates it; elsewhere set control_socket.path to a "
                "writable place, e.g. /tmp/companion.sock"
            ) from None
        if path.exists() or path.is_symlink():
            if not stat.S_ISSOCK(path.lstat().st_mode):
                raise ControlSocketError(f"{path}: exists and is not a socket; refusing to replace")
            if await _is_live(path):
                raise ControlSocketError(
                    f"{path}: another companion service is already listening there"
                )
            path.unlink()
        old_umask = os.umask(0o777 & ~self._mode)  # never world-accessible, even for a moment
        try:
            self._server = await asyncio.start_unix_server(
                self._serve, path=str(path), limit=MAX_LINE_BYTES
            )
        except PermissionError:
            raise ControlSocketError(
                f"{path}: permission denied creating the control socket; set control_socket.path "
                "to a writable place"
            ) from None
        finally:
            os.umask(old_umask)
        os.chmod(path, self._mode)

    async def close(self) -> None:
        server, self._server = self._server, None
        if server is None:
            return
        server.close()
        for task in list(self._clients):
            task.cancel()
        for task in list(self._clients):
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await task
        await server.wait_closed()
        with contextlib.suppress(FileNotFoundError):
            self._path.unlink()

    async def _serve(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        task = asyncio.current_task()
        if task is None:
            raise RuntimeError("_serve: expected task is not None")
        self._clients.add(task)
        me = object()
        pid = _peer_pid(writer)
        try:
            while True:
                try:
                    line = await reader.readline()
                except (ValueError, asyncio.LimitOverrunError):
                    await _reply(writer, None, error=("ControlSocketError", "request too long"))
                    return
                if not line:
                    return
                reply = await self._answer(line, me, pid)
                writer.write((json.dumps(reply) + "\n").encode())
                await writer.drain()
        except (ConnectionError, BrokenPipeError):
            return
        finally:
            if self._driver is me:
                self._driver = None
                self._driver_pid = None
            self._clients.discard(task)
            writer.close()
            with contextlib.suppress(Exception):
                await writer.wait_closed()

    async def _answer(self, line: bytes, me: object, pid: int | None) -> dict[str, Any]:
        try:
            request = json.loads(line)
            if not isinstance(request, dict):
                raise ValueError("not an object")
        except ValueError:
            return _error(None, "ControlSocketError", "request is not a JSON object line")
        rid = request.get("id")
        cmd = request.get("cmd")
        args = request.get("args") or {}
        if not isinstance(cmd, str) or cmd not in DRIVING_COMMANDS | READ_COMMANDS:
            allowed = ", ".join(sorted(DRIVING_COMMANDS | READ_COMMANDS))
            return _error(rid, "ControlSocketError", f"unknown command {cmd!r}; allowed: {allowed}")
        if not isinstance(args, dict):
            return _error(rid, "ControlSocketError", f"{cmd}: 'args' must be a JSON object")
        if cmd in DRIVING_COMMANDS:
            if self._driver is None:
                self._driver, self._driver_pid = me, pid
            elif self._driver is not me:
                who = f"pid {self._driver_pid}" if self._driver_pid else "another client"
                return _error(
                    rid,
                    "ControlSocketError",
                    f"{cmd}: another client ({who}) is driving the vehicle; only one at a time",
                )
        try:
            result = await self._handler(cmd, args)
        except CompanionError as exc:
            return _error(rid, type(exc).__name__, str(exc))
        except (TypeError, ValueError) as exc:
            return _error(rid, "ControlSocketError", f"{cmd}: bad arguments: {exc}")
        except Exception as exc:  # a bug must not silently drop the client's connection
            return _error(rid, type(exc).__name__, f"{cmd}: internal error: {exc}")
        return {"id": rid, "ok": True, "result": result}


def _error(rid: Any, kind: str, message: str) -> dict[str, Any]:
    return {"id": rid, "ok": False, "error": {"type": kind, "message": message}}


async def _reply(writer: asyncio.StreamWriter, rid: Any, *, error: tuple[str, str]) -> None:
    writer.write((json.dumps(_error(rid, *error)) + "\n").encode())
    with contextlib.suppress(Exception):
        await writer.drain()


async def _is_live(path: Path) -> bool:
    try:
        _reader, writer = await asyncio.wait_for(asyncio.open_unix_connection(str(path)), 1.0)
    except (OSError, TimeoutError):
        return False
    writer.close()
    with contextlib.suppress(Exception):
        await writer.wait_closed()
    return True


class ControlClient:
    """The CLI's side: one connection, request/reply by id."""

    def __init__(self, path: Path, timeout_s: float = 300.0) -> None:
        self._path = Path(path)
        self._timeout_s = timeout_s
        self._reader: asyncio.StreamReader | None = None
        self._writer: asyncio.StreamWriter | None = None
        self._next_id = 0

    async def __aenter__(self) -> ControlClient:
        await self.connect()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()

    async def connect(self) -> None:
        try:
            self._reader, self._writer = await asyncio.wait_for(
                asyncio.open_unix_connection(str(self._path), limit=MAX_LINE_BYTES), 5.0
            )
        except FileNotFoundError:
            raise ControlSocketError(
                f"{self._path}: no control socket; is the service running "
                "(companion run --config FILE, or systemctl status companion)?"
            ) from None
        except PermissionError:
            raise ControlSocketError(
                f"{self._path}: permission denied; the socket is limited to the service's user "
                "and group (add yourself to that group, e.g. `sudo usermod -aG companion $USER`)"
            ) from None
        except (ConnectionRefusedError, TimeoutError, OSError) as exc:
            raise ControlSocketError(f"{self._path}: the service does not answer ({exc})") from None

    async def request(self, cmd: str, args: dict[str, Any] | None = None) -> dict[str, Any]:
        """Send one command; return its result or raise ``ControlSocketError`` with the message."""
        if self._reader is None or self._writer is None:
            await self.connect()
        if self._reader is None or self._writer is None:
            raise RuntimeError(
                "request: expected self._reader is not None and self._writer is not None"
            )
        self._next_id += 1
        rid = self._next_id
        line = json.dumps({"id": rid, "cmd": cmd, "args": args or {}}) + "\n"
        try:
            self._writer.write(line.encode())
            await self._writer.drain()
            async with asyncio.timeout(self._timeout_s):
                raw = await self._reader.readline()
        except TimeoutError:
            raise ControlSocketError(f"{cmd}: no reply within {self._timeout_s:g} s") from None
        except (ConnectionError, OSError) as exc:
            raise ControlSocketError(f"{cmd}: connection to the service lost ({exc})") from None
        if not raw:
            raise ControlSocketError(f"{cmd}: the service closed the connection")
        reply = json.loads(raw)
        if not reply.get("ok"):
            err = reply.get("error") or {}
            raise ControlSocketError(f"{err.get('type', 'Error')}: {err.get('message', '')}")
        return reply.get("result") or {}

    async def close(self) -> None:
        writer, self._writer = self._writer, None
        self._reader = None
        if writer is not None:
            writer.close()
            with contextlib.suppress(Exception):
                await writer.wait_closed()
