"""The pipeline sections the service composes, and how the service builds them from config.

The camera, evidence and controller sections are owned by their modules
(``companion.camera``, ``companion.evidence``, ``companion.controller``). This module is the one
place the service names them, so the service, its config and its tests stay decoupled from their
internals. ``build_*`` import lazily (heavy modules, OpenCV).
"""

from __future__ import annotations

from typing import Any, Protocol

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from companion.types import ControllerOutput, Frame

_FROZEN = ConfigDict(frozen=True, extra="forbid")


# --- stand-in section types (replaced by the owning modules' types when they are merged) -------


class CameraConfig(BaseModel):
    """Stand-in camera section: an MJPEG-over-HTTP stream."""

    model_config = _FROZEN

    kind: str = "mjpeg"
    url: str = "http://127.0.0.1:5600/stream.mjpg"
    width: int = Field(256, ge=16, le=4096)
    height: int = Field(144, ge=16, le=4096)
    hfov_deg: float = Field(90.0, gt=1.0, lt=179.0)


class EvidenceConfig(BaseModel):
    """Stand-in evidence section: an HSV colour mask."""

    model_config = _FROZEN

    kind: str = "hsv"
    hue_ranges_deg: tuple[tuple[float, float], ...] = ((90.0, 150.0),)
    saturation_min: float = Field(0.4, ge=0.0, le=1.0)
    value_min: float = Field(0.3, ge=0.0, le=1.0)


class ControllerConfig(BaseModel):
    """Stand-in controller section."""

    model_config = _FROZEN

    population_shape: tuple[int, int] = (36, 64)
    forward_speed_m_s: float = Field(2.0, ge=0.0, le=20.0)


# --- the interfaces the service consumes -------------------------------------------------------


class CameraSource(Protocol):
    async def open(self) -> None: ...

    async def recv(self) -> Frame: ...

    def latest(self) -> Frame | None: ...

    async def close(self) -> None: ...


class EvidenceStage(Protocol):
    def process(self, frame: Frame) -> np.ndarray: ...

    def reset(self) -> None: ...


class Controller(Protocol):
    def update(self, evidence_hw: np.ndarray, dt_s: float) -> ControllerOutput: ...

    def reset(self) -> None: ...


def build_camera(cfg: Any) -> CameraSource:
    from companion.camera import open_camera  # type: ignore[import-not-found]

    return open_camera(cfg)


def build_evidence(cfg: Any) -> EvidenceStage:
    from companion.evidence import create_stage  # type: ignore[import-not-found]

    return create_stage(cfg)


def build_controller(cfg: Any) -> Controller:
    from companion.controller import NeuralController  # type: ignore[import-not-found]

    return NeuralController.from_config(cfg)


def camera_hfov_deg(cfg: Any, default: float) -> float:
    """The camera's horizontal field of view from its config section, if it states one."""
    value = getattr(cfg, "hfov_deg", None)
    return float(value) if value is not None else default
