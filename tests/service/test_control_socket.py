"""The control socket: permissions, the JSON-lines protocol, one driving client at a time."""

from __future__ import annotations

import asyncio
import json
import os
import socket
import stat
from pathlib import Path
from typing import Any

import pytest

from companion.control_socket import ControlClient, ControlServer
from companion.errors import ControlSocketError, SafetyError


class Handler:
    def __init__(self) -> None:
        self.calls: list[tuple[str, dict[str, Any]]] = []

    async def __call__(self, cmd: str, args: dict[str, Any]) -> dict[str, Any]:
        self.calls.append((cmd, args))
        if cmd == "land":
            raise SafetyError("land: refused for the test")
        return {"cmd": cmd}


@pytest.fixture
async def server(tmp_path: Path):
    handler = Handler()
    srv = ControlServer(tmp_path / "c.sock", handler, mode=0o660)
    await srv.start()
    yield srv, handler
    await srv.close()


async def test_socket_is_created_with_user_and_group_permissions_only(server) -> None:
    srv, _ = server
    mode = os.stat(srv.path).st_mode
    assert stat.S_ISSOCK(mode)
    assert stat.S_IMODE(mode) == 0o660


async def test_requests_and_replies_are_json_lines(server) -> None:
    srv, handler = server
    reader, writer = await asyncio.open_unix_connection(str(srv.path))
    writer.write(b'{"id": 7, "cmd": "takeoff", "args": {"altitude_m": 4}}\n')
    await writer.drain()
    reply = json.loads(await reader.readline())
    assert reply == {"id": 7, "ok": True, "result": {"cmd": "takeoff"}}
    writer.write(b"not json\n")
    await writer.drain()
    bad = json.loads(await reader.readline())
    assert bad["ok"] is False and bad["error"]["type"] == "ControlSocketError"
    writer.write(b'{"id": 8, "cmd": "selfdestruct"}\n')
    await writer.drain()
    unknown = json.loads(await reader.readline())
    assert "unknown command 'selfdestruct'; allowed: arm, land" in unknown["error"]["message"]
    writer.close()
    assert handler.calls == [("takeoff", {"altitude_m": 4})]


async def test_handler_errors_come_back_typed(server) -> None:
    srv, _ = server
    async with ControlClient(srv.path) as client:
        with pytest.raises(ControlSocketError, match="SafetyError: land: refused"):
            await client.request("land")


async def test_only_one_client_drives_at_a_time(server) -> None:
    srv, handler = server
    first, second = ControlClient(srv.path), ControlClient(srv.path)
    await first.connect()
    await second.connect()
    assert await first.request("arm") == {"cmd": "arm"}
    busy = rf"another client \(pid {os.getpid()}\) is driving"
    with pytest.raises(ControlSocketError, match=busy):
        await second.request("start")
    assert await second.request("status") == {"cmd": "status"}  # reading is always allowed
    assert [c for c, _ in handler.calls] == ["arm", "status"]
    await first.close()
    await asyncio.sleep(0.05)  # the server notices the disconnect
    assert await second.request("start") == {"cmd": "start"}
    await second.close()


async def test_a_stale_socket_file_is_replaced_but_a_live_service_is_not(tmp_path: Path) -> None:
    path = tmp_path / "c.sock"
    stale = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    stale.bind(str(path))
    stale.close()  # leaves the file, nobody listening
    srv = ControlServer(path, Handler())
    await srv.start()
    try:
        other = ControlServer(path, Handler())
        with pytest.raises(ControlSocketError, match="already listening"):
            await other.start()
    finally:
        await srv.close()
    assert not path.exists()


async def test_a_regular_file_in_the_way_is_not_deleted(tmp_path: Path) -> None:
    path = tmp_path / "c.sock"
    path.write_text("precious")
    with pytest.raises(ControlSocketError, match="not a socket"):
        await ControlServer(path, Handler()).start()
    assert path.read_text() == "precious"


async def test_client_errors_say_what_to_do(tmp_path: Path) -> None:
    with pytest.raises(ControlSocketError, match="is the service running"):
        await ControlClient(tmp_path / "none.sock").connect()


def test_world_accessible_modes_are_refused_in_config() -> None:
    from pydantic import ValidationError

    from companion.config import ControlSocketConfig

    with pytest.raises(ValidationError, match="every local user"):
        ControlSocketConfig(mode="0666")
    assert ControlSocketConfig(mode="0600").mode == 0o600


async def test_malformed_requests_get_clear_errors_and_the_connection_survives(
    tmp_path: Path,
) -> None:
    async def handler(cmd: str, args: dict[str, Any]) -> dict[str, Any]:
        if cmd == "arm":
            raise RuntimeError("bug in the handler")
        return {"cmd": cmd}

    srv = ControlServer(tmp_path / "c.sock", handler)
    await srv.start()
    try:
        reader, writer = await asyncio.open_unix_connection(str(srv.path))

        async def ask(line: bytes) -> dict[str, Any]:
            writer.write(line + b"\n")
            await writer.drain()
            return json.loads(await asyncio.wait_for(reader.readline(), 5.0))

        unhashable = await ask(b'{"id": 1, "cmd": ["arm"]}')
        assert unhashable["error"]["type"] == "ControlSocketError"
        assert "unknown command ['arm']; allowed:" in unhashable["error"]["message"]
        bad_args = await ask(b'{"id": 2, "cmd": "takeoff", "args": [5]}')
        assert "'args' must be a JSON object" in bad_args["error"]["message"]
        internal = await ask(b'{"id": 3, "cmd": "arm"}')
        assert internal == {"id": 3, "ok": False, "error": {
            "type": "RuntimeError", "message": "arm: internal error: bug in the handler"}}
        assert (await ask(b'{"id": 4, "cmd": "status"}'))["ok"] is True  # still connected
        writer.close()
    finally:
        await srv.close()
