"""Procedural, seamlessly tiling textures for the ground plane and the sky.

Pure functions of a ``BackgroundSpec`` and a ``numpy.random.Generator``. Images are BGR uint8.
The ground colours are desaturated browns and greys and the sky is blue and white, so that an
HSV mask for green targets finds nothing in the background.
"""

from __future__ import annotations

import cv2
import numpy as np

from sitl.scenario import BackgroundSpec

__all__ = [
    "GROUND_TEXELS_PER_TILE",
    "GROUND_TILES",
    "SKY_SIZE_PX",
    "ground_texture",
    "sky_texture",
    "tiling_noise",
]

GROUND_TEXELS_PER_TILE = 16
GROUND_TILES = 32
SKY_SIZE_PX = 512  # the sky dome, stereographic, horizon = inscribed circle


def tiling_noise(
    shape_px: tuple[int, int], cells: tuple[int, int], rng: np.random.Generator
) -> np.ndarray:
    """Smooth value noise that tiles seamlessly, shape ``shape_px`` (rows, cols), values ~N(0, 1).

    ``cells``: (rows, cols) of the random lattice (must divide ``shape_px``).
    """
    h, w = shape_px
    ch, cw = cells
    if h % ch or w % cw:
        raise ValueError(f"cells {cells} must divide shape {shape_px}")
    lattice = rng.standard_normal((ch, cw)).astype(np.float32)
    pad = 2
    tiled = np.pad(lattice, pad, mode="wrap")
    sy, sx = h // ch, w // cw
    big = cv2.resize(
        tiled, ((cw + 2 * pad) * sx, (ch + 2 * pad) * sy), interpolation=cv2.INTER_CUBIC
    )
    out = big[pad * sy : pad * sy + h, pad * sx : pad * sx + w]
    return out / max(float(out.std()), 1e-6)


def _bgr(rgb: tuple[int, int, int]) -> np.ndarray:
    return np.array(rgb[::-1], dtype=np.float32)


def ground_texture(spec: BackgroundSpec, rng: np.random.Generator) -> np.ndarray:
    """The ground texture, (N, N, 3) uint8 BGR with N = GROUND_TILES * GROUND_TEXELS_PER_TILE;
    one texel is ``spec.ground_tile_m / GROUND_TEXELS_PER_TILE`` metres. Tiles seamlessly."""
    n_t, k = GROUND_TILES, GROUND_TEXELS_PER_TILE
    n = n_t * k
    a, b = _bgr(spec.ground_rgb), _bgr(spec.ground_alt_rgb)
    fine = tiling_noise((n, n), (n // 4, n // 4), rng)
    medium = tiling_noise((n, n), (n // 32, n // 32), rng)
    mix: np.ndarray
    if spec.ground_texture == "noise":
        mix = np.clip(0.5 + 0.25 * medium + 0.12 * fine, 0, 1)
    else:
        if spec.ground_texture == "checker":
            ii, jj = np.indices((n_t, n_t))
            per_tile = ((ii + jj) % 2).astype(np.float32)
        else:  # tiles: every tile its own shade
            per_tile = rng.uniform(0.0, 1.0, (n_t, n_t)).astype(np.float32)
        mix = np.kron(per_tile, np.ones((k, k), np.float32))  # float32
        mix = np.clip(mix + 0.10 * fine + 0.08 * medium, 0, 1)
    img = a[None, None, :] * (1 - mix[..., None]) + b[None, None, :] * mix[..., None]
    if spec.ground_texture != "noise":
        # darker joints between tiles: strong edges that optical flow can lock on to
        joint = np.zeros(n, bool)
        joint[::k] = True
        img[joint, :, :] *= 0.6
        img[:, joint, :] *= 0.6
    return np.clip(img, 0, 255).astype(np.uint8)


def sky_texture(spec: BackgroundSpec, rng: np.random.Generator) -> np.ndarray:
    """The sky dome, (SKY_SIZE_PX, SKY_SIZE_PX, 3) uint8 BGR, in stereographic coordinates: a
    unit NED direction (n, e, d) with d <= 0 maps to (X, Y) = (e, n) / (1 - d), column
    ``(X + 1) / 2 * (SKY_SIZE_PX - 1)`` and row ``(1 - Y) / 2 * (SKY_SIZE_PX - 1)`` (north up);
    the zenith is the centre and the horizon the inscribed circle. No trigonometry per pixel."""
    n = SKY_SIZE_PX
    c = (np.arange(n, dtype=np.float32) / (n - 1)) * 2.0 - 1.0
    xx, yy = np.meshgrid(c, -c)
    r2 = np.minimum(xx * xx + yy * yy, 1.0)
    up = (1.0 - r2) / (1.0 + r2)  # sine of the elevation
    grad = np.sqrt(up)[..., None]
    top, hor = _bgr(spec.sky_rgb), _bgr(spec.horizon_rgb)
    img = hor[None, None, :] * (1 - grad) + top[None, None, :] * grad
    if spec.sky_texture == "clouds":
        cl = 0.7 * tiling_noise((n, n), (16, 16), rng) + 0.3 * tiling_noise((n, n), (64, 64), rng)
        cover = np.clip((cl - 0.3) / 0.8, 0, 1)[..., None] * 0.85
        white = np.array([245, 245, 245], np.float32)
        img = img * (1 - cover) + white * cover
    return np.clip(img, 0, 255).astype(np.uint8)
