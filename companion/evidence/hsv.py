"""HSV colour-mask evidence: hue bands (wrapping through red allowed), S/V floors, morphology.

Implementation: one BGR -> HSV conversion (OpenCV "FULL" hue, 256 steps per turn), then three
lookup tables (hue, saturation, value membership, each 0..1) multiplied per pixel, then optional
opening/closing. The tables are built once from the config.
"""

from __future__ import annotations

import cv2
import numpy as np

from companion.evidence.base import StagePlugin, check_frame
from companion.evidence.config import HsvConfig
from companion.types import Frame


def hue_membership(hue_deg: np.ndarray, ranges_deg: tuple[tuple[float, float], ...],
                   soft_deg: float) -> np.ndarray:
    """Membership (0..1) of hues in any of the bands.

    ``hue_deg``: array of hues in degrees [0, 360). ``ranges_deg``: ``(lo, hi)`` bands; ``lo > hi``
    wraps through 0. ``soft_deg``: width of the linear ramp outside each edge (0: binary).
    Returns float32 of ``hue_deg``'s shape.
    """
    hue = np.mod(np.asarray(hue_deg, dtype=np.float64), 360.0)
    best = np.zeros(hue.shape, dtype=np.float64)
    for lo, hi in ranges_deg:
        width = 360.0 if hi - lo >= 360.0 else (hi - lo) % 360.0
        offset = (hue - lo) % 360.0  # 0 at the lower edge, increasing across the band
        inside = offset <= width
        past_hi = offset - width  # degrees beyond the upper edge
        before_lo = 360.0 - offset  # degrees before the lower edge
        dist = np.where(inside, 0.0, np.minimum(past_hi, before_lo))
        if soft_deg > 0.0:
            member = np.clip(1.0 - dist / soft_deg, 0.0, 1.0)
        else:
            member = (dist <= 0.0).astype(np.float64)
        best = np.maximum(best, member)
    return best.astype(np.float32)


def band_membership(x: np.ndarray, lo: float, hi: float, soft: float) -> np.ndarray:
    """Membership (0..1) of values ``x`` (fractions 0..1) in ``[lo, hi]`` with linear ramps of
    width ``soft`` outside each end (0: binary). Returns float32."""
    x = np.asarray(x, dtype=np.float64)
    dist = np.maximum(lo - x, 0.0) + np.maximum(x - hi, 0.0)
    member = np.clip(1.0 - dist / soft, 0.0, 1.0) if soft > 0.0 else (dist <= 0.0) * 1.0
    return np.asarray(member, dtype=np.float32)


class HsvStage:
    """Evidence = hue membership x saturation membership x value membership (see HsvConfig)."""

    name = "hsv"

    def __init__(self, config: HsvConfig) -> None:
        self.config = config
        soft = config.output == "soft"
        steps = np.arange(256, dtype=np.float64)
        self._lut_h = hue_membership(
            steps * 360.0 / 256.0, config.hue_ranges_deg, config.soft_hue_deg if soft else 0.0
        )
        self._lut_s = band_membership(
            steps / 255.0, config.saturation_min, config.saturation_max,
            config.soft_sv if soft else 0.0,
        )
        self._lut_v = band_membership(
            steps / 255.0, config.value_min, config.value_max, config.soft_sv if soft else 0.0
        )
        self._open = self._kernel(config.open_px)
        self._close = self._kernel(config.close_px)

    @staticmethod
    def _kernel(size_px: int) -> np.ndarray | None:
        if size_px <= 1:
            return None
        return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (size_px, size_px))

    def process(self, frame: Frame) -> np.ndarray:
        """H x W float32 in [0, 1] for an H x W x 3 uint8 BGR frame."""
        image = check_frame(frame, self.name)
        hsv: np.ndarray = cv2.cvtColor(image, cv2.COLOR_BGR2HSV_FULL)
        evidence = self._lut_h.take(hsv[..., 0])
        evidence *= self._lut_s.take(hsv[..., 1])
        evidence *= self._lut_v.take(hsv[..., 2])
        if self._open is not None:
            evidence = cv2.morphologyEx(evidence, cv2.MORPH_OPEN, self._open)
        if self._close is not None:
            evidence = cv2.morphologyEx(evidence, cv2.MORPH_CLOSE, self._close)
        return np.ascontiguousarray(evidence, dtype=np.float32)

    def reset(self) -> None:
        """Stateless: nothing to forget."""


PLUGIN = StagePlugin(
    name="hsv", config_type=HsvConfig, factory=HsvStage, summary="HSV colour mask"
)
