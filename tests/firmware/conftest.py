"""Real firmware in the loop: one booted PX4 SIH and one ArduCopter SITL per test module (both
from ../shared/firmware, or COMPANION_PX4_SIH / COMPANION_ARDUCOPTER), skipped with the reason
when absent. ArduCopter needs about 41 s to become armable: share it."""

from __future__ import annotations

from collections.abc import AsyncIterator
from pathlib import Path

import pytest
import pytest_asyncio

from companion.missions.firmware import (
    ENV_VARS,
    FOLDERS,
    FirmwareKind,
    FirmwareProcess,
    FirmwareRequest,
    find_firmware,
    firmware_process,
)


def firmware_or_skip(kind: FirmwareKind) -> Path:
    path = find_firmware(kind)
    if path is None:
        pytest.skip(
            f"no {kind} firmware: neither ${ENV_VARS[kind]} nor ../shared/firmware/{FOLDERS[kind]} "
            "(relative to the project root) holds a usable build"
        )
    return path


@pytest_asyncio.fixture(scope="module", loop_scope="module", params=["px4", "ardupilot"])
async def fw(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory
             ) -> AsyncIterator[FirmwareProcess]:
    kind: FirmwareKind = request.param
    location = firmware_or_skip(kind)
    workdir = tmp_path_factory.mktemp(f"fw-{kind}")
    async with firmware_process(FirmwareRequest(kind, location, workdir=workdir)) as proc:
        yield proc
