"""Fixtures for the world/camera tests: a stream server on a free loopback port."""

from __future__ import annotations

from collections.abc import AsyncIterator

import pytest

from sitl.stream import MjpegServer


@pytest.fixture
async def server() -> AsyncIterator[MjpegServer]:
    srv = MjpegServer("127.0.0.1", 0)
    await srv.start()
    try:
        yield srv
    finally:
        await srv.stop()
