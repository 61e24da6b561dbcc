"""A third-party evidence stage, as a plugin package would ship it (used by test_registry)."""

from __future__ import annotations

from typing import Literal

import cv2
import numpy as np
from pydantic import Field

from companion.evidence import EvidenceStageConfig, StagePlugin, check_frame
from companion.types import Frame


class BrightConfig(EvidenceStageConfig):
    kind: Literal["bright"] = "bright"
    threshold: int = Field(200, ge=0, le=255)


class BrightStage:
    name = "bright"

    def __init__(self, config: BrightConfig) -> None:
        self.config = config

    def process(self, frame: Frame) -> np.ndarray:
        grey = cv2.cvtColor(check_frame(frame, self.name), cv2.COLOR_BGR2GRAY)
        return (grey > self.config.threshold).astype(np.float32)

    def reset(self) -> None:
        pass


PLUGIN = StagePlugin(name="bright", config_type=BrightConfig, factory=BrightStage)
NOT_A_PLUGIN = object()
