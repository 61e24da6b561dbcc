"""Image helpers shared by the camera sources and the flight-log replay (OpenCV, BGR images)."""

from __future__ import annotations

import cv2
import numpy as np

__all__ = ["fit_size"]


def fit_size(image: np.ndarray, size: tuple[int, int] | None) -> np.ndarray:
    """``image`` resized to ``size`` = (width, height) with INTER_AREA (or INTER_LINEAR when
    enlarging); unchanged when ``size`` is None or already matches."""
    if size is None or (image.shape[1], image.shape[0]) == size:
        return image
    shrink = image.shape[1] > size[0] or image.shape[0] > size[1]
    return cv2.resize(image, size, interpolation=cv2.INTER_AREA if shrink else cv2.INTER_LINEAR)
