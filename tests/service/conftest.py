"""Fakes for the service tests: a controllable clock, frames, an evidence stage, a controller."""

from __future__ import annotations

import asyncio
from dataclasses import dataclass, field

import numpy as np
import pytest

from companion.config import ServiceConfig, parse_config
from companion.errors import CameraStalledError, EvidenceError
from companion.types import ControllerOutput, DecisionPhase, Frame, VelocityCommand

H, W = 36, 64


class FakeClock:
    """Wall-clock seconds that only move when the test says so."""

    def __init__(self, start_s: float = 1_000.0) -> None:
        self.t_s = start_s

    def __call__(self) -> float:
        return self.t_s

    def advance(self, dt_s: float) -> float:
        self.t_s += dt_s
        return self.t_s


def make_frame(seq: int, t_capture_s: float, *, target_cols: slice | None = slice(40, 50),
               corrupt: bool = False) -> Frame:
    """A small BGR frame; green marks target columns; ``corrupt`` marks it for the fake stage."""
    image = np.zeros((H, W, 3), dtype=np.uint8)
    if target_cols is not None:
        image[:, target_cols, 1] = 255
    if corrupt:
        image[0, 0, 2] = 255
    return Frame(seq=seq, t_capture_s=t_capture_s, image_bgr=image)


class FakeEvidence:
    """Green channel / 255; a frame with a red top-left pixel is corrupt (EvidenceError)."""

    def __init__(self) -> None:
        self.resets = 0

    def process(self, frame: Frame) -> np.ndarray:
        if frame.image_bgr[0, 0, 2] == 255:
            raise EvidenceError(f"frame {frame.seq}: corrupt JPEG")
        return frame.image_bgr[:, :, 1].astype(np.float32) / 255.0

    def reset(self) -> None:
        self.resets += 1


class FakeController:
    """Flies toward the evidence centroid column: forward 2 m/s, yaw 20 deg/s per unit offset."""

    def __init__(self) -> None:
        self.resets = 0
        self.updates: list[np.ndarray] = []

    def update(
        self, evidence_hw: np.ndarray, dt_s: float, *, checked: bool = False
    ) -> ControllerOutput:
        self.updates.append(evidence_hw)
        share = float((evidence_hw > 0.5).mean())
        if share == 0.0:
            zero = VelocityCommand.zero()
            return ControllerOutput(zero, DecisionPhase.NO_EVIDENCE, 0j, None, 0.0)
        cols = np.nonzero((evidence_hw > 0.5).any(axis=0))[0]
        offset = (cols.mean() + 0.5) / evidence_hw.shape[1] * 2.0 - 1.0
        direction = (float(np.cos(offset)), float(np.sin(offset)), 0.0)
        cmd = VelocityCommand(2.0, 0.0, 0.0, 20.0 * float(offset))
        return ControllerOutput(cmd, DecisionPhase.COMMITTED, -0.5 + 0j, direction, share)

    def reset(self) -> None:
        self.resets += 1


@dataclass
class FakeCamera:
    """Hands out frames pushed by the test (newest wins); ``stall()`` makes recv raise once."""

    frames: asyncio.Queue[Frame] = field(default_factory=asyncio.Queue)
    opened: bool = False
    closed: bool = False
    _latest: Frame | None = None
    _stall: bool = False

    async def open(self) -> None:
        self.opened = True

    def push(self, frame: Frame) -> None:
        self.frames.put_nowait(frame)

    async def recv(self) -> Frame:
        if self._stall:
            self._stall = False
            raise CameraStalledError("fake camera: no frame for 1.0 s")
        frame = await self.frames.get()
        self._latest = frame
        return frame

    def latest(self) -> Frame | None:
        return self._latest

    async def close(self) -> None:
        self.closed = True


class ListRecorder:
    """Records what the service logs, in memory."""

    def __init__(self) -> None:
        self.messages: list[tuple[str, float, dict]] = []
        self.arrays: list[tuple[str, float]] = []
        self.images: list[tuple[str, float]] = []
        self.closed = 0

    def log(self, channel: str, t_s: float, message: dict) -> None:
        self.messages.append((channel, t_s, dict(message)))

    def log_array(self, channel: str, t_s: float, array: np.ndarray, **_: object) -> None:
        self.arrays.append((channel, t_s))

    def log_image(self, channel: str, t_s: float, image_bgr: np.ndarray, **_: object) -> None:
        self.images.append((channel, t_s))

    def close(self) -> None:
        self.closed += 1

    def events(self) -> list[str]:
        return [m["event"] for _c, _t, m in self.messages if "event" in m]


def service_config(**sections: dict) -> ServiceConfig:
    """A config for tests: fast pre-stream, no recorder, no socket, the test's overrides."""
    data: dict = {
        "controller": {"evidence_width": W, "evidence_height": H},
        "camera": {"kind": "mjpeg", "width_px": W, "height_px": H},
        "link": {"offboard_prestream_s": 1.05, "mode_confirm_timeout_s": 1.0},
        "recorder": {"enabled": False},
        "control_socket": {"enabled": False},
    }
    for key, value in sections.items():
        data[key] = {**data.get(key, {}), **value}
    return parse_config(data, "<test>")


@pytest.fixture
def clock() -> FakeClock:
    return FakeClock()
