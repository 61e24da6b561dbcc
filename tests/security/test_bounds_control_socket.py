"""The control socket's bounds (issue 13 items 3, 4, 9) and a clean shutdown with a client
connected (issue 12): land/return/stop always accepted, the driver lease expires when idle, a
refused command does not make its sender the driver, a connection limit, idle timeouts, a
rate-limited log, status coalesced, the socket directory 0750."""

from __future__ import annotations

import asyncio
import json
import logging
import os
import signal
import stat
import time
from pathlib import Path
from typing import Any

import pytest

from companion import control_socket
from companion.control_socket import ControlClient, ControlServer, SocketLimits
from companion.errors import ControlSocketError, SafetyError
from companion.service import CompanionService
from companion.vehicle.fake import FakeLink
from tests.service.conftest import (
    FakeCamera,
    FakeController,
    FakeEvidence,
    ListRecorder,
    make_frame,
    service_config,
)


class Clock:
    def __init__(self) -> None:
        self.t_s = 100.0

    def __call__(self) -> float:
        return self.t_s


class Handler:
    def __init__(self, refuse: frozenset[str] = frozenset()) -> None:
        self.calls: list[str] = []
        self.refuse = refuse

    async def __call__(self, cmd: str, args: dict[str, Any]) -> dict[str, Any]:
        self.calls.append(cmd)
        if cmd in self.refuse:
            raise SafetyError(f"{cmd}: refused for the test")
        return {"cmd": cmd}


async def started(tmp_path: Path, handler: Any, **limits: Any) -> ControlServer:
    clock = limits.pop("clock", time.monotonic)
    srv = ControlServer(tmp_path / "c.sock", handler, limits=SocketLimits(**limits), clock=clock)
    await srv.start()
    return srv


# --- item 3: who may drive --------------------------------------------------------------------


async def test_land_return_and_stop_are_accepted_while_another_client_drives(
    tmp_path: Path,
) -> None:
    handler = Handler()
    srv = await started(tmp_path, handler)
    try:
        async with ControlClient(srv.path) as driver, ControlClient(srv.path) as operator:
            assert await driver.request("arm") == {"cmd": "arm"}
            with pytest.raises(ControlSocketError, match="is driving the vehicle"):
                await operator.request("start")
            for cmd in ("stop", "land", "return"):
                assert await operator.request(cmd) == {"cmd": cmd}
            # they did not move the lease: the driver still drives, the operator still may not
            assert await driver.request("start") == {"cmd": "start"}
            with pytest.raises(ControlSocketError, match="always accepted"):
                await operator.request("takeoff")
    finally:
        await srv.close()
    assert handler.calls == ["arm", "stop", "land", "return", "start"]


async def test_the_driver_lease_expires_when_the_driver_is_idle(tmp_path: Path) -> None:
    clock = Clock()
    srv = await started(tmp_path, Handler(), driver_lease_s=10.0, clock=clock)
    try:
        async with ControlClient(srv.path) as driver, ControlClient(srv.path) as other:
            await driver.request("arm")
            clock.t_s += 9.0
            with pytest.raises(ControlSocketError, match=r"10 s after its last driving command"):
                await other.request("start")
            await driver.request("status")  # reading does not renew the lease
            clock.t_s += 1.5  # 10.5 s after the driver's last driving command
            assert await other.request("start") == {"cmd": "start"}
            with pytest.raises(ControlSocketError, match="is driving"):
                await driver.request("takeoff")  # the lease moved to the other client
    finally:
        await srv.close()


async def test_the_lease_does_not_expire_while_the_drivers_command_runs(tmp_path: Path) -> None:
    clock = Clock()
    release = asyncio.Event()

    async def handler(cmd: str, args: dict[str, Any]) -> dict[str, Any]:
        if cmd == "takeoff":
            await release.wait()
        return {"cmd": cmd}

    srv = await started(tmp_path, handler, driver_lease_s=10.0, clock=clock)
    try:
        async with ControlClient(srv.path) as driver, ControlClient(srv.path) as other:
            takeoff = asyncio.create_task(driver.request("takeoff"))
            await asyncio.sleep(0.1)
            clock.t_s += 60.0  # a long takeoff
            with pytest.raises(ControlSocketError, match="is driving"):
                await other.request("arm")
            release.set()
            assert await takeoff == {"cmd": "takeoff"}
            with pytest.raises(ControlSocketError, match="is driving"):
                await other.request("arm")  # renewed when the takeoff ended
    finally:
        await srv.close()


async def test_a_refused_command_does_not_make_its_sender_the_driver(tmp_path: Path) -> None:
    srv = await started(tmp_path, Handler(refuse=frozenset({"takeoff"})))
    try:
        async with ControlClient(srv.path) as first, ControlClient(srv.path) as second:
            with pytest.raises(ControlSocketError, match="SafetyError: takeoff: refused"):
                await first.request("takeoff")
            assert await second.request("arm") == {"cmd": "arm"}  # nobody held the lease
            with pytest.raises(ControlSocketError, match="is driving"):
                await first.request("arm")
    finally:
        await srv.close()


# --- item 4: bounded clients ------------------------------------------------------------------


async def _read_reply(reader: asyncio.StreamReader) -> dict[str, Any]:
    return json.loads(await asyncio.wait_for(reader.readline(), 5.0))


async def test_the_client_after_the_limit_is_refused_cleanly_and_logged_once(
    tmp_path: Path, caplog: pytest.LogCaptureFixture,
) -> None:
    srv = await started(tmp_path, Handler())  # the default limit: 1000 clients
    assert srv.max_clients == 1000
    held: list[asyncio.StreamWriter] = []
    try:
        for _ in range(1000):
            _reader, writer = await asyncio.open_unix_connection(str(srv.path))
            held.append(writer)
        async with asyncio.timeout(10.0):
            while srv.clients < 1000:
                await asyncio.sleep(0.01)
        caplog.clear()
        with caplog.at_level(logging.WARNING, logger="companion.control_socket"):
            for _ in range(20):
                reader, writer = await asyncio.open_unix_connection(str(srv.path))
                reply = await _read_reply(reader)
                assert reply["ok"] is False
                assert "too many clients (1000 connected; control_socket.max_clients is 1000)" \
                    in reply["error"]["message"]
                assert await asyncio.wait_for(reader.read(), 5.0) == b""  # and closed
                writer.close()
        assert srv.refused_clients == 20
        refusals = [r for r in caplog.records if "refused a connection" in r.getMessage()]
        assert len(refusals) == 1  # 20 refusals, one log line per log_interval_s
        # a freed place is usable again, and the held clients are served meanwhile
        held.pop().close()
        async with asyncio.timeout(5.0):
            while srv.clients >= 1000:
                await asyncio.sleep(0.01)
        async with ControlClient(srv.path) as client:
            assert await client.request("status") == {"cmd": "status"}
    finally:
        for writer in held:
            writer.close()
        await srv.close()


async def test_idle_connections_are_closed_with_a_reason(tmp_path: Path) -> None:
    srv = await started(tmp_path, Handler(), idle_timeout_s=0.3)
    try:
        reader, writer = await asyncio.open_unix_connection(str(srv.path))
        busy = ControlClient(srv.path)
        for _ in range(4):  # a client that keeps asking stays connected
            assert await busy.request("status") == {"cmd": "status"}
            await asyncio.sleep(0.1)
        reply = await _read_reply(reader)
        assert "no request for 0.3 s (control_socket.idle_timeout_s)" in reply["error"]["message"]
        assert await asyncio.wait_for(reader.read(), 5.0) == b""
        assert srv.idle_drops == 1
        assert await busy.request("status") == {"cmd": "status"}
        await busy.close()
        writer.close()
    finally:
        await srv.close()


async def test_max_clients_is_lowered_to_fit_the_open_file_limit(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture,
) -> None:
    monkeypatch.setattr(control_socket.resource, "getrlimit", lambda _which: (1024, 4096))
    with caplog.at_level(logging.WARNING, logger="companion.control_socket"):
        srv = await started(tmp_path, Handler())
    try:
        assert srv.max_clients == 1024 - control_socket.FD_RESERVE
        assert "raise LimitNOFILE" in caplog.text
    finally:
        await srv.close()


async def test_concurrent_status_requests_share_one_computation(tmp_path: Path) -> None:
    calls = 0

    async def handler(cmd: str, args: dict[str, Any]) -> dict[str, Any]:
        nonlocal calls
        calls += 1
        await asyncio.sleep(0.02)
        return {"n": calls}

    srv = await started(tmp_path, handler, status_cache_s=1.0)
    try:
        clients = [ControlClient(srv.path) for _ in range(100)]  # > BACKLOG connecting at once
        replies = await asyncio.gather(*(c.request("status") for c in clients))
        assert replies == [{"n": 1}] * 100 and calls == 1
        for c in clients:
            await c.close()
    finally:
        await srv.close()


def test_limits_are_configurable_and_checked() -> None:
    from pydantic import ValidationError

    from companion.config import ControlSocketConfig

    cfg = ControlSocketConfig(max_clients=8, idle_timeout_s=5.0, driver_lease_s=3.0)
    srv = ControlServer.from_config(cfg, Handler())
    assert (srv._limits.max_clients, srv._limits.idle_timeout_s, srv._limits.driver_lease_s) == (
        8, 5.0, 3.0)
    with pytest.raises(ValidationError, match="greater than or equal to 1"):
        ControlSocketConfig(max_clients=0)


# --- item 9: the directory the server creates -------------------------------------------------


async def test_the_socket_directory_it_creates_is_0750(tmp_path: Path) -> None:
    old = os.umask(0o022)
    try:
        srv = ControlServer(tmp_path / "run" / "companion" / "c.sock", Handler())
        await srv.start()
    finally:
        os.umask(old)
    try:
        assert stat.S_IMODE(os.stat(tmp_path / "run" / "companion").st_mode) == 0o750
        assert stat.S_IMODE(os.stat(srv.path).st_mode) == 0o660
    finally:
        await srv.close()


# --- issue 12: SIGTERM with a status client connected ----------------------------------------


def _errors(caplog: pytest.LogCaptureFixture) -> list[str]:
    return [r.getMessage() for r in caplog.records if r.levelno >= logging.ERROR]


async def test_closing_with_clients_connected_logs_no_error(
    tmp_path: Path, caplog: pytest.LogCaptureFixture,
) -> None:
    srv = await started(tmp_path, Handler())
    client = ControlClient(srv.path)
    assert await client.request("status") == {"cmd": "status"}  # connected, waiting in readline
    with caplog.at_level(logging.DEBUG):
        await srv.close()
        await asyncio.sleep(0.1)  # asyncio's done-callbacks run
    assert _errors(caplog) == []
    await client.close()


async def test_sigterm_while_a_status_client_is_connected_logs_no_error(
    tmp_path: Path, caplog: pytest.LogCaptureFixture,
) -> None:
    link, camera = FakeLink(), FakeCamera()
    cfg = service_config(control_socket={"enabled": True, "path": str(tmp_path / "c.sock")})
    svc = CompanionService(cfg, link=link, camera=camera, evidence=FakeEvidence(),
                           controller=FakeController(), recorder=ListRecorder())
    old = signal.getsignal(signal.SIGTERM)
    with caplog.at_level(logging.DEBUG):
        serving = asyncio.create_task(svc.serve(install_signal_handlers=True))
        await svc.wait_started()
        camera.push(make_frame(1, time.time()))
        link.refresh()
        client = ControlClient(tmp_path / "c.sock")
        assert (await client.request("status"))["phase"] == "running"
        os.kill(os.getpid(), signal.SIGTERM)
        await asyncio.wait_for(serving, 10.0)
        await asyncio.sleep(0.1)
    assert signal.getsignal(signal.SIGTERM) is old
    assert svc.exit_signal == signal.SIGTERM
    assert _errors(caplog) == []
    with pytest.raises(ControlSocketError, match="closed the connection|connection .* lost"):
        await client.request("status")
    await client.close()


async def test_status_clients_share_a_request_budget_and_land_never_waits_for_it(
    tmp_path: Path,
) -> None:
    handler = Handler()
    srv = await started(tmp_path, handler, max_requests_per_s=5.0, request_burst=1,
                        status_cache_s=0.0)
    try:
        readers = [ControlClient(srv.path) for _ in range(10)]
        queued = [asyncio.create_task(c.request("status")) for c in readers]
        await asyncio.sleep(0.1)  # all ten are waiting for the budget (one every 0.2 s)
        async with ControlClient(srv.path) as operator:
            assert await operator.request("land") == {"cmd": "land"}
        waiting = sum(not t.done() for t in queued)
        assert waiting >= 5  # land went ahead of the queued status requests
        assert await asyncio.gather(*queued) == [{"cmd": "status"}] * 10
        for c in readers:
            await c.close()
    finally:
        await srv.close()


async def test_asyncio_accept_errors_are_rate_limited_while_the_server_runs(
    tmp_path: Path, caplog: pytest.LogCaptureFixture,
) -> None:
    """Out of descriptors, asyncio logs one traceback per failed accept; keep one per 10 s."""
    srv = await started(tmp_path, Handler())
    asyncio_log = logging.getLogger("asyncio")
    try:
        with caplog.at_level(logging.ERROR, logger="asyncio"):
            for _ in range(50):
                asyncio_log.error("socket.accept() out of system resource\nsocket: <...>")
            asyncio_log.error("another asyncio error")  # not filtered
    finally:
        await srv.close()
    accepts = [r for r in caplog.records if "accept() out of system" in r.getMessage()]
    assert len(accepts) == 1
    assert any(r.getMessage() == "another asyncio error" for r in caplog.records)
    with caplog.at_level(logging.ERROR, logger="asyncio"):
        asyncio_log.error("socket.accept() out of system resource")  # after close: not filtered
    assert len([r for r in caplog.records if "accept() out of system" in r.getMessage()]) == 2


async def test_a_status_after_a_driving_command_is_never_served_from_before_it(
    tmp_path: Path,
) -> None:
    state = {"armed": False}

    async def handler(cmd: str, args: dict[str, Any]) -> dict[str, Any]:
        if cmd == "arm":
            state["armed"] = True
        return dict(state)

    srv = await started(tmp_path, handler, status_cache_s=60.0)
    try:
        async with ControlClient(srv.path) as client:
            assert await client.request("status") == {"armed": False}
            await client.request("arm")
            assert await client.request("status") == {"armed": True}
    finally:
        await srv.close()
