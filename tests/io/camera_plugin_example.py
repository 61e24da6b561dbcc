"""A third-party camera kind, as a plugin package would ship it (used by test_camera_registry):
a synthetic test pattern at ``fps_hz``, stamped at generation."""

from __future__ import annotations

import asyncio
import time
from typing import Literal

import numpy as np
from pydantic import Field

from companion.camera import CameraPlugin, CameraSourceConfig, CameraStats, CaptureTimeSource
from companion.errors import CameraError
from companion.types import Frame


class PatternConfig(CameraSourceConfig):
    kind: Literal["pattern"] = "pattern"
    fps_hz: float = Field(50.0, gt=0.0, le=1000.0)


class PatternSource:
    capture_time_source = CaptureTimeSource.SENDER

    def __init__(self, config: PatternConfig) -> None:
        self.config = config
        self._seq = -1
        self._open = False
        self._latest: Frame | None = None

    @property
    def name(self) -> str:
        return "pattern"

    async def open(self) -> None:
        self._open = True

    async def recv(self) -> Frame:
        if not self._open:
            raise CameraError("camera pattern: recv() called before open() or after close()")
        await asyncio.sleep(1.0 / self.config.fps_hz)
        self._seq += 1
        size = self.config.expected_size or (64, 48)
        image = np.full((size[1], size[0], 3), self._seq % 256, np.uint8)
        self._latest = Frame(self._seq, time.time(), image)
        return self._latest

    def latest(self) -> Frame | None:
        return self._latest

    def stats(self) -> CameraStats:
        return CameraStats(frames_received=self._seq + 1, frames_delivered=self._seq + 1)

    async def close(self) -> None:
        self._open = False

    async def __aenter__(self) -> PatternSource:
        await self.open()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()


PLUGIN = CameraPlugin(name="pattern", config_type=PatternConfig, factory=PatternSource,
                      capture_time=CaptureTimeSource.SENDER, summary="test pattern")
