"""The local control socket: how the CLI's flight commands talk to the running service.

A Unix stream socket (default ``/run/companion/control.sock``), mode 0660 so only the service's
user and group can open it; a directory the server creates for it is 0750. Protocol: JSON lines.
Each request is one line::

    {"id": 1, "cmd": "arm"}
    {"id": 2, "cmd": "takeoff", "args": {"altitude_m": 5.0}}

and each reply is one line::

    {"id": 1, "ok": true, "result": {...}}
    {"id": 2, "ok": false, "error": {"type": "SafetyError", "message": "..."}}

Commands: ``status`` (read-only; any number of clients), and the driving commands ``arm``,
``takeoff``, ``start``, ``stop``, ``land``, ``return``.

Who may drive (:class:`DriverLease`): the connection whose driving command succeeded holds the
lease; driving commands from other connections are refused (``ControlSocketError`` naming the
driver's pid) while the lease is held. The lease ends when its connection closes or after
``driver_lease_s`` without a driving command from it (never while one of its commands runs). A
refused command (by the service or by the lease) does not make its sender the driver. ``land``,
``return`` and ``stop`` are the operator's way out: they are accepted from every connection the
socket admits, always, and do not move the lease.

Bounds (:class:`SocketLimits`): at most ``max_clients`` connections (the next one gets one error
line and is closed; fewer when the open-file limit leaves no room, with :data:`FD_RESERVE`
descriptors kept for the rest of the service; asyncio's own accept-error tracebacks are
rate-limited too); a connection that sends no request for ``idle_timeout_s`` is closed; a
request line is at most 64 KiB; a client that does not read its replies for ``write_timeout_s`` is
dropped; refusals and drops are logged at most once per ``log_interval_s`` (with a count of the
ones not logged). Requests other than driving commands share one budget of
``max_requests_per_s`` (served in arrival order), and ``status`` replies are computed at most once
per ``status_cache_s`` and shared by every client asking in that window, so any number of status
clients costs the event loop (and so the setpoint stream) a bounded amount of work.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import os
import resource
import socket
import stat
import struct
import time
from collections.abc import Awaitable, Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

from companion.control_policy import (
    AcceptErrorFilter,
    DriverLease,
    RateLimitedLog,
    SocketLimits,
)
from companion.errors import CompanionError, ControlSocketError

if TYPE_CHECKING:
    from companion.config import ControlSocketConfig

log = logging.getLogger(__name__)

DRIVING_COMMANDS = frozenset({"arm", "takeoff", "start", "stop", "land", "return"})
READ_COMMANDS = frozenset({"status"})
MAX_LINE_BYTES = 64 * 1024
#: Connections the kernel queues for accept. asyncio accepts up to this many per pass of the
#: event loop, so a small backlog spreads a connection storm over many passes (the setpoint
#: timer runs between them): 1,100 connections at once stretched the setpoint interval to
#: p99 131 ms with 100, 74 ms with 32.
BACKLOG = 32
#: File descriptors kept free when the process's open-file limit caps ``max_clients``: the rest
#: of the service (about 20 while flying: link, camera, log, eventfds) plus one accept burst of
#: connections that are refused (each holds a descriptor until its transport closes).
FD_RESERVE = 256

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
    return int(pid)


class ControlServer:
    """Serves the control socket; ``handler(cmd, args)`` does the work and returns a result."""

    def __init__(
        self,
        path: Path,
        handler: Handler,
        mode: int = 0o660,
        limits: SocketLimits | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self._path = Path(path)
        self._handler = handler
        self._mode = mode
        self._limits = limits if limits is not None else SocketLimits()
        self._clock = clock
        self._server: asyncio.base_events.Server | None = None
        self._lease = DriverLease(self._limits.driver_lease_s, clock)
        self._clients: set[asyncio.Task[None]] = set()
        self._max_clients = self._limits.max_clients
        self._closing = False
        self._refused_log = RateLimitedLog(self._limits.log_interval_s, clock)
        self._drop_log = RateLimitedLog(self._limits.log_interval_s, clock)
        self._accept_errors = AcceptErrorFilter(self._limits.log_interval_s, clock)
        self._status: tuple[float, bytes] | None = None  # (computed at, reply body without id)
        self._status_running: asyncio.Future[bytes] | None = None
        self._next_slot_s = 0.0  # the request budget (time.monotonic)
        #: Connections refused because ``max_clients`` were connected (since start).
        self.refused_clients = 0
        #: Connections closed for sending nothing within ``idle_timeout_s`` (since start).
        self.idle_drops = 0

    @classmethod
    def from_config(cls, cfg: ControlSocketConfig, handler: Handler) -> ControlServer:
        """The server the ``control_socket`` config section describes."""
        limits = SocketLimits(
            max_clients=cfg.max_clients,
            idle_timeout_s=cfg.idle_timeout_s,
            driver_lease_s=cfg.driver_lease_s,
            max_requests_per_s=cfg.max_requests_per_s,
        )
        return cls(cfg.path, handler, cfg.mode, limits)

    @property
    def path(self) -> Path:
        return self._path

    @property
    def max_clients(self) -> int:
        """The connection limit in force (``max_clients``, lowered to fit the open-file limit)."""
        return self._max_clients

    @property
    def clients(self) -> int:
        """Connections currently served."""
        return len(self._clients)

    async def start(self) -> None:
        path = self._path
        try:
            if not path.parent.exists():
                path.parent.mkdir(mode=0o750, parents=True)  # the service's user and group only
        except FileExistsError:
            pass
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
        self._max_clients = _fit_open_file_limit(self._limits.max_clients)
        old_umask = os.umask(0o777 & ~self._mode)  # never world-accessible, even for a moment
        try:
            self._server = await asyncio.start_unix_server(
                self._serve, path=str(path), limit=MAX_LINE_BYTES, backlog=BACKLOG
            )
        except PermissionError:
            raise ControlSocketError(
                f"{path}: permission denied creating the control socket; set control_socket.path "
                "to a writable place"
            ) from None
        finally:
            os.umask(old_umask)
        os.chmod(path, self._mode)
        logging.getLogger("asyncio").addFilter(self._accept_errors)

    async def close(self) -> None:
        server, self._server = self._server, None
        if server is None:
            return
        self._closing = True
        logging.getLogger("asyncio").removeFilter(self._accept_errors)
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
        if task is None:  # pragma: no cover - asyncio always runs this callback in a task
            raise RuntimeError("control socket connection outside a task")
        if len(self._clients) >= self._max_clients or self._closing:
            await self._refuse(writer)
            return
        self._clients.add(task)
        me = object()
        pid = _peer_pid(writer)
        limits = self._limits
        try:
            while True:
                try:
                    async with asyncio.timeout(limits.idle_timeout_s):
                        line = await reader.readline()
                except TimeoutError:
                    self.idle_drops += 1
                    self._drop_log.warning(
                        "control socket: closed a connection (pid %s) idle for %g s "
                        "(control_socket.idle_timeout_s)", pid, limits.idle_timeout_s)
                    await _reply(writer, None, error=(
                        "ControlSocketError",
                        f"no request for {limits.idle_timeout_s:g} s "
                        "(control_socket.idle_timeout_s); connection closed"))
                    return
                except (ValueError, asyncio.LimitOverrunError):
                    await _reply(writer, None, error=("ControlSocketError", "request too long"))
                    return
                if not line:
                    return
                data = await self._answer(line, me, pid)
                writer.write(data)
                try:
                    async with asyncio.timeout(limits.write_timeout_s):
                        await writer.drain()
                except TimeoutError:
                    self._drop_log.warning(
                        "control socket: dropped a client (pid %s) that did not read its replies "
                        "for %g s", pid, limits.write_timeout_s)
                    return
        except (ConnectionError, BrokenPipeError):
            return
        except asyncio.CancelledError:
            if self._closing:
                # Our own close(): end normally. A cancelled connection task makes Python 3.11's
                # asyncio log an ERROR traceback (its done-callback calls task.exception()).
                return
            raise
        finally:
            self._lease.release(me)
            self._clients.discard(task)
            writer.close()
            if not self._closing:
                with contextlib.suppress(Exception):
                    await writer.wait_closed()

    async def _refuse(self, writer: asyncio.StreamWriter) -> None:
        self.refused_clients += 1
        self._refused_log.warning(
            "control socket: refused a connection, %d clients connected "
            "(control_socket.max_clients = %d)", len(self._clients), self._max_clients)
        message = (
            f"too many clients ({len(self._clients)} connected; control_socket.max_clients is "
            f"{self._max_clients}); try again later"
        )
        try:
            writer.write((json.dumps(_error(None, "ControlSocketError", message)) + "\n").encode())
            with contextlib.suppress(Exception):
                async with asyncio.timeout(1.0):
                    await writer.drain()
        finally:
            writer.close()

    async def _answer(self, line: bytes, me: object, pid: int | None) -> bytes:
        try:
            request = json.loads(line)
            if not isinstance(request, dict):
                raise ValueError("not an object")
        except (ValueError, RecursionError):
            await self._pace()
            return _line(_error(None, "ControlSocketError", "request is not a JSON object line"))
        rid = request.get("id")
        cmd = request.get("cmd")
        args = request.get("args") or {}
        if not isinstance(cmd, str) or cmd not in DRIVING_COMMANDS | READ_COMMANDS:
            allowed = ", ".join(sorted(DRIVING_COMMANDS | READ_COMMANDS))
            shown = repr(cmd)
            if len(shown) > 80:
                shown = shown[:77] + "..."
            await self._pace()
            return _line(_error(rid, "ControlSocketError",
                                f"unknown command {shown}; allowed: {allowed}"))
        if not isinstance(args, dict):
            return _line(_error(rid, "ControlSocketError", f"{cmd}: 'args' must be a JSON object"))
        if cmd == "status":
            await self._pace()
            return await self._status_reply(rid)
        refusal = self._lease.refusal(me, cmd)
        if refusal is not None:
            return _line(_error(rid, "ControlSocketError", refusal))
        started = self._lease.begin(me, pid, cmd)
        ok = False
        try:
            reply = await self._run(rid, cmd, args)
            ok = bool(reply["ok"])
        finally:
            self._lease.end(me, pid, started, ok)
            self._status = None  # a status asked after this command shows its effect
        return _line(reply)

    async def _run(self, rid: Any, cmd: str, args: dict[str, Any]) -> dict[str, Any]:
        try:
            result = await self._handler(cmd, args)
        except CompanionError as exc:
            return _error(rid, type(exc).__name__, str(exc))
        except (TypeError, ValueError) as exc:
            return _error(rid, "ControlSocketError", f"{cmd}: bad arguments: {exc}")
        except Exception as exc:  # a bug must not silently drop the client's connection
            return _error(rid, type(exc).__name__, f"{cmd}: internal error: {exc}")
        return {"id": rid, "ok": True, "result": result}

    async def _pace(self) -> None:
        """Wait for the shared request budget: at most ``max_requests_per_s`` non-driving
        requests (after a burst of ``request_burst``) over all clients, served in arrival order,
        so the socket's share of the event loop is bounded however many clients ask. Driving
        commands never wait here."""
        limits = self._limits
        period_s = 1.0 / limits.max_requests_per_s
        now = time.monotonic()
        slot = max(now - limits.request_burst * period_s, self._next_slot_s)
        self._next_slot_s = slot + period_s
        if slot > now:
            await asyncio.sleep(slot - now)

    async def _status_reply(self, rid: Any) -> bytes:
        """``status``, computed (and JSON-encoded) at most once per ``status_cache_s``."""
        cached = self._status
        if cached is not None and self._clock() - cached[0] <= self._limits.status_cache_s:
            body = cached[1]
        elif self._status_running is not None:
            body = await asyncio.shield(self._status_running)
        else:
            future: asyncio.Future[bytes] = asyncio.get_running_loop().create_future()
            self._status_running = future
            try:
                reply = await self._run(None, "status", {})
                del reply["id"]
                body = json.dumps(reply)[1:].encode()  # '"ok": ..., "result": ...}'
                if reply["ok"]:
                    self._status = (self._clock(), body)
                future.set_result(body)
            except BaseException:  # cancelled (close()): the waiters are being cancelled too
                future.cancel()
                raise
            finally:
                self._status_running = None
        return b'{"id": ' + json.dumps(rid).encode() + b", " + body + b"\n"


def _fit_open_file_limit(wanted: int) -> int:
    """``wanted``, or fewer so that the clients plus :data:`FD_RESERVE` fit the soft open-file
    limit (logged, naming ``LimitNOFILE``)."""
    soft, _hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    if soft == resource.RLIM_INFINITY or wanted + FD_RESERVE <= soft:
        return wanted
    fitted = max(1, soft - FD_RESERVE)
    log.warning(
        "control socket: max_clients %d lowered to %d to fit the open-file limit %d "
        "(raise LimitNOFILE in the systemd unit or `ulimit -n`)", wanted, fitted, soft)
    return fitted


def _line(reply: dict[str, Any]) -> bytes:
    return (json.dumps(reply) + "\n").encode()


def _error(rid: Any, kind: str, message: str) -> dict[str, Any]:
    return {"id": rid, "ok": False, "error": {"type": kind, "message": message}}


async def _reply(writer: asyncio.StreamWriter, rid: Any, *, error: tuple[str, str]) -> None:
    writer.write((json.dumps(_error(rid, *error)) + "\n").encode())
    with contextlib.suppress(Exception):
        await writer.drain()


async def _connect_unix(path: Path, timeout_s: float) -> socket.socket:
    """A connected Unix stream socket (non-blocking). While the service's accept backlog is full
    the kernel answers EAGAIN (asyncio's own connect would take that for success and hand back
    an unconnected socket): retry until ``timeout_s``, then TimeoutError."""
    deadline_s = time.monotonic() + timeout_s
    while True:
        sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        sock.setblocking(False)
        try:
            sock.connect(str(path))
            return sock
        except BlockingIOError:
            sock.close()
            if time.monotonic() >= deadline_s:
                raise TimeoutError(f"the accept queue stayed full for {timeout_s:g} s") from None
            await asyncio.sleep(0.01)
        except BaseException:
            sock.close()
            raise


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
            sock = await _connect_unix(self._path, 5.0)
            self._reader, self._writer = await asyncio.open_unix_connection(
                sock=sock, limit=MAX_LINE_BYTES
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
