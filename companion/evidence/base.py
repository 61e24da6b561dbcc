"""The evidence-stage seam: a frame in, a per-pixel target-evidence map out.

A stage is a small stateful object (optical flow keeps the previous frame)::

    evidence = stage.process(frame)   # H x W float32, finite, >= 0, nominally 0..1
    stage.reset()                     # forget history (e.g. after a camera reconnect)

``process`` rejects a corrupt frame (not a H x W x 3 uint8 array, empty, or a size change where
the stage cannot accept one) with ``EvidenceError``; the stage's state is unchanged by a
rejected frame. Stages are deterministic: after ``reset()`` the same frames give the same maps.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import numpy as np
from pydantic import BaseModel, ConfigDict

from companion.errors import EvidenceError
from companion.types import Frame


@runtime_checkable
class EvidenceStage(Protocol):
    """Turns camera frames into evidence maps."""

    @property
    def name(self) -> str:
        """The stage's registered kind (``hsv``, ``flow``, or a plugin's name)."""
        ...

    def process(self, frame: Frame) -> np.ndarray:
        """Evidence for ``frame``: H x W float32 (the frame's size), finite, >= 0."""
        ...

    def reset(self) -> None:
        """Forget all history."""
        ...


class EvidenceStageConfig(BaseModel):
    """Base of every stage's configuration; ``kind`` selects the stage in the registry.

    A plugin's config subclasses this with ``kind: Literal["<name>"] = "<name>"``, frozen and
    ``extra="forbid"``, and gives every field a default (contract tests build it from
    ``{"kind": name}``).
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    kind: str


@dataclass(frozen=True, slots=True)
class StagePlugin:
    """A registered evidence stage: its kind, its config model and its constructor.

    Lives with the seam (not in :mod:`companion.evidence.registry`) so that a stage module
    declares its ``PLUGIN`` without importing the registry that discovers it.
    """

    name: str
    config_type: type[EvidenceStageConfig]
    factory: Callable[[Any], EvidenceStage]
    summary: str = ""


MIN_FRAME_SIDE_PX = 2
MAX_FRAME_SIDE_PX = 8192


def check_frame(frame: Frame, stage: str) -> np.ndarray:
    """Return ``frame.image_bgr`` if it is a H x W x 3 uint8 image, else raise EvidenceError.

    Sides must be within [MIN_FRAME_SIDE_PX, MAX_FRAME_SIDE_PX].
    """
    image = getattr(frame, "image_bgr", None)
    seq = getattr(frame, "seq", "?")
    if not isinstance(image, np.ndarray):
        raise EvidenceError(
            f"{stage}: frame {seq}: image_bgr is {type(image).__name__}, expected a numpy array"
        )
    if image.ndim != 3 or image.shape[2] != 3:
        raise EvidenceError(
            f"{stage}: frame {seq}: image shape {image.shape}, expected H x W x 3 (BGR)"
        )
    if image.dtype != np.uint8:
        raise EvidenceError(f"{stage}: frame {seq}: image dtype {image.dtype}, expected uint8")
    h, w = image.shape[:2]
    lo, hi = MIN_FRAME_SIDE_PX, MAX_FRAME_SIDE_PX
    if not (lo <= h <= hi and lo <= w <= hi):
        raise EvidenceError(
            f"{stage}: frame {seq}: image size {w} x {h} px, each side must be in "
            f"[{MIN_FRAME_SIDE_PX}, {MAX_FRAME_SIDE_PX}]"
        )
    return image
