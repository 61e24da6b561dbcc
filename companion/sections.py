"""The pipeline sections the service composes, and how the service builds them from config.

The camera, evidence, controller and recorder sections are owned by their modules
(``companion.camera``, ``companion.evidence``, ``companion.controller``, ``companion.recorder``);
this module is the one place the service names them. ``build_*`` import lazily (OpenCV, MCAP).

Each seam's Protocol is defined once, next to its implementations, and only named here:
:class:`~companion.camera.base.CameraSource` and :class:`~companion.evidence.base.EvidenceStage`.
"""

from __future__ import annotations

from typing import Any, Protocol

import numpy as np

from companion.camera.base import CameraSource
from companion.camera.config import MjpegCameraConfig
from companion.camera.registry import CameraConfig
from companion.controller import ControllerConfig
from companion.evidence.base import EvidenceStage
from companion.evidence.config import HsvConfig
from companion.evidence.registry import EvidenceConfig
from companion.recorder.config import RecorderConfig
from companion.types import ControllerOutput

__all__ = [
    "CameraConfig",
    "CameraSource",
    "Controller",
    "ControllerConfig",
    "EvidenceConfig",
    "EvidenceStage",
    "RecorderConfig",
    "build_camera",
    "build_controller",
    "build_evidence",
    "default_camera",
    "default_evidence",
]


def default_camera() -> Any:
    """The SITL camera: MJPEG over HTTP on 127.0.0.1:5600, 256 x 144."""
    return MjpegCameraConfig(width_px=256, height_px=144)


def default_evidence() -> Any:
    """HSV green (the SITL targets)."""
    return HsvConfig()


class Controller(Protocol):
    def update(
        self, evidence_hw: np.ndarray, dt_s: float, *, checked: bool = False
    ) -> ControllerOutput:
        """``checked``: the map was validated already (finite, >= 0, real, 2-D) by the caller."""
        ...

    def reset(self) -> None: ...


def build_camera(cfg: Any) -> CameraSource:
    from companion.camera import open_camera

    return open_camera(cfg)


def build_evidence(cfg: Any) -> EvidenceStage:
    from companion.evidence import create_stage

    return create_stage(cfg)


def build_controller(cfg: Any) -> Controller:
    from companion.controller import NeuralController

    return NeuralController.from_config(cfg)
