"""Configurations of the built-in evidence stages (``hsv``, ``flow``).

YAML examples::

    evidence: {kind: hsv, hue_ranges_deg: [[90, 150]], saturation_min: 0.35, value_min: 0.2}
    evidence: {kind: hsv, hue_ranges_deg: [[340, 20]]}          # red: the range wraps at 360
    evidence: {kind: flow, method: farneback, downscale: 2, ratio_threshold: 3.0}

Hue is in degrees 0..360 (not OpenCV's 0..180 units); saturation and value are fractions 0..1.
"""

from __future__ import annotations

from typing import Literal

from pydantic import Field, field_validator

from companion.evidence.base import EvidenceStageConfig


class HsvConfig(EvidenceStageConfig):
    """HSV colour mask.

    A pixel is target when its hue lies in any of ``hue_ranges_deg`` (each ``[lo, hi]`` in
    degrees; ``lo > hi`` wraps through 0, e.g. ``[340, 20]`` for red) and its saturation and value
    are at least ``saturation_min`` / ``value_min`` (and at most the ``_max`` bounds).
    ``output``: ``binary`` gives 0/1; ``soft`` ramps linearly from 0 to 1 over ``soft_hue_deg``
    outside each hue edge and over ``soft_sv`` below the saturation/value floors.
    ``open_px`` / ``close_px``: sizes of an elliptical morphological opening (removes specks) and
    closing (fills holes), applied in that order; 0 disables.
    """

    kind: Literal["hsv"] = "hsv"
    hue_ranges_deg: tuple[tuple[float, float], ...] = Field(
        ((90.0, 150.0),), min_length=1, max_length=8, description="[lo, hi] hue bands, degrees"
    )
    saturation_min: float = Field(0.35, ge=0.0, le=1.0)
    saturation_max: float = Field(1.0, ge=0.0, le=1.0)
    value_min: float = Field(0.2, ge=0.0, le=1.0)
    value_max: float = Field(1.0, ge=0.0, le=1.0)
    output: Literal["binary", "soft"] = "binary"
    soft_hue_deg: float = Field(10.0, ge=0.0, le=90.0, description="soft ramp width, degrees")
    soft_sv: float = Field(0.1, ge=0.0, le=1.0, description="soft ramp width of S and V")
    open_px: int = Field(0, ge=0, le=31, description="opening kernel size, 0 = off")
    close_px: int = Field(0, ge=0, le=31, description="closing kernel size, 0 = off")

    @field_validator("hue_ranges_deg")
    @classmethod
    def _hues(cls, v: tuple[tuple[float, float], ...]) -> tuple[tuple[float, float], ...]:
        for lo, hi in v:
            if not (0.0 <= lo <= 360.0 and 0.0 <= hi <= 360.0):
                raise ValueError(f"hue range [{lo}, {hi}]: both ends must be in [0, 360] degrees")
        return v


class FlowConfig(EvidenceStageConfig):
    """Optical-flow residual (the paper's Methods, tracking scenario).

    Dense flow (``method``: DIS or Farneback) between consecutive frames on a grey image reduced
    by ``downscale``; a robust affine fit of the background flow (``fit``: IRLS with Tukey
    weights, or OpenCV RANSAC) on a grid sampled every ``grid_step_px``; residual magnitude
    normalised by its robust global scale (floored at ``min_noise_px`` px/frame); 5 x 5
    (``window_px``) local mean and standard deviation; a pixel is motion when
    ``ratio = residual / (local_std + std_floor)`` (``ratio_mode: magnitude``, the paper's
    wording) or ``(residual - local_mean) / (local_std + std_floor)`` (``deviation``) exceeds
    ``ratio_threshold``. ``output``: binary 0/1, or soft ``clip(ratio / threshold - 1, 0, 1)``.
    The first frame (and the first after ``reset``) gives zero evidence.
    """

    kind: Literal["flow"] = "flow"
    method: Literal["farneback", "dis"] = "farneback"
    downscale: int = Field(2, ge=1, le=8, description="flow computed at 1/downscale size")
    baseline_s: float = Field(
        1.0, ge=0.0, le=2.0,
        description="flow against the newest kept frame at least this old (0 = previous frame)",
    )
    history_frames: int = Field(32, ge=1, le=64, description="frames kept for the baseline")
    fit: Literal["irls", "ransac", "bands"] = "bands"
    bands: int = Field(6, ge=1, le=32, description="fit: bands: horizontal bands of rows")
    min_texture: float = Field(
        0.01, ge=0.0, le=10.0,
        description="evidence only near pixels whose structure-tensor minimum eigenvalue "
        "(cv2.cornerMinEigenVal(grey, 3, 3) of the reduced image) reaches this; 0 = off",
    )
    texture_dilate_px: int = Field(2, ge=0, le=15, description="reach of the texture gate")
    stats_full_res: bool = Field(
        False, description="local statistics on the camera-size residual (window in camera px)"
    )
    grid_step_px: int = Field(4, ge=1, le=64, description="fit sample spacing (reduced image)")
    irls_iterations: int = Field(5, ge=1, le=50)
    ransac_threshold_px: float = Field(0.5, gt=0.0, le=20.0)
    min_noise_px: float = Field(0.05, gt=0.0, le=10.0, description="floor of the residual scale")
    window_px: int = Field(5, ge=3, le=31, description="local statistics window (odd)")
    std_floor: float = Field(1.0, gt=0.0, le=100.0, description="added to local std (normalised)")
    ratio_mode: Literal["magnitude", "deviation"] = "magnitude"
    ratio_threshold: float = Field(2.0, gt=0.0, le=1000.0)
    output: Literal["binary", "soft"] = "binary"
    persistence_s: float = Field(
        1.5, ge=0.0, le=10.0,
        description="evidence trace: max(new, old * exp(-dt / persistence_s)), moved with the "
        "image; binary output holds a detection this long; 0 = off",
    )
    object_hold_s: float = Field(
        10.0, ge=0.0, le=60.0,
        description="moving objects: a connected blob of the texture gate that a detection "
        "touched is evidence as a whole, followed from frame to frame by overlap; it stays "
        "evidence while the time since its last detection is at most the time it was tracked "
        "(first to last detection), clipped to object_min_hold_s .. object_hold_s; 0 = off",
    )
    object_min_hold_s: float = Field(
        1.5, ge=0.0, le=60.0, description="hold of a newly detected object (s)"
    )
    object_max_share: float = Field(
        0.1, gt=0.0, le=1.0,
        description="a texture blob larger than this share of the image is not an object (its "
        "detections are used pixel by pixel)",
    )

    @field_validator("window_px")
    @classmethod
    def _odd(cls, v: int) -> int:
        if v % 2 == 0:
            raise ValueError(f"window_px must be odd, got {v}")
        return v
