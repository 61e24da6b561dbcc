"""Deterministic synthetic scenes for the io tests: a textured background drifting slowly, a
green disk, and a textured square moving across it."""

from __future__ import annotations

import cv2
import numpy as np

from companion.types import Frame

W_PX, H_PX = 128, 72


def make_scene(seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    # grey-ish, low-saturation texture so the HSV mask sees only the green disk
    noise = rng.random((H_PX * 2, W_PX * 2)).astype(np.float32)
    grey = cv2.GaussianBlur((60 + 120 * noise).astype(np.uint8), (5, 5), 0)
    background = cv2.cvtColor(grey, cv2.COLOR_GRAY2BGR)
    obj = cv2.GaussianBlur((rng.random((16, 16)) * 255).astype(np.uint8), (3, 3), 0)
    return background, cv2.cvtColor(obj, cv2.COLOR_GRAY2BGR)


def scene_frame(i: int, seed: int = 0, t0_s: float = 1000.0) -> Frame:
    """Frame i: background shifted by (i, i//2) px, green disk fixed, square moving +3 px/frame."""
    background, obj = make_scene(seed)
    ox, oy = 10 + i, 10 + i // 2
    image = background[oy : oy + H_PX, ox : ox + W_PX].copy()
    cv2.circle(image, (100, 50), 8, (30, 200, 30), -1)
    x = 20 + 3 * i
    image[20:36, x : x + 16] = obj
    return Frame(i, t0_s + i / 30.0, image)


def object_box(i: int) -> tuple[slice, slice]:
    """Rows and columns of the moving square in frame i (inner part, 2 px margin)."""
    x = 20 + 3 * i
    return slice(22, 34), slice(x + 2, x + 14)
