"""Optical-flow residual evidence (the paper's Methods, multi-target tracking).

Per frame pair: dense flow ``I`` on a reduced grey image; background flow ``I_bg`` from a robust
affine fit; residual ``r = I - I_bg``; its magnitude normalised by a robust global scale; 5 x 5
local mean and standard deviation; motion where the ratio of residual to local spread exceeds a
threshold. See :class:`~companion.evidence.config.FlowConfig` for every parameter.
"""

from __future__ import annotations

import cv2
import numpy as np

from companion.errors import EvidenceError
from companion.evidence.base import check_frame
from companion.evidence.config import FlowConfig
from companion.evidence.registry import StagePlugin
from companion.types import Frame

TUKEY_C = 4.685  # Tukey biweight constant (95 % efficiency under Gaussian noise)
MAD_TO_SIGMA = 1.4826
MIN_FLOW_SIDE_PX = 16
L1_ITERATIONS = 6


def _design(points_px: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    centre = points_px.mean(axis=0)
    scale = float(np.abs(points_px - centre).max()) or 1.0
    xy = (points_px - centre) / scale
    return np.column_stack([xy, np.ones(len(xy))]), centre, scale


def _to_pixel_affine(coef: np.ndarray, centre: np.ndarray, scale: float) -> np.ndarray:
    """Convert flow = coef^T [(p - c)/s, 1] into flow = A [x, y, 1] (A is 2 x 3)."""
    linear = coef[:2].T / scale  # 2 x 2
    offset = coef[2] - linear @ centre
    return np.column_stack([linear, offset])


def _solve3(M: np.ndarray, B: np.ndarray) -> np.ndarray | None:
    """Solve the 3 x 3 system ``M X = B`` (B: 3 x 2) by cofactors; None if singular.

    For such tiny systems this is several times faster than ``np.linalg.solve``.
    """
    (a, b, c), (d, e, f), (g, h, i) = M.tolist()
    c00, c01, c02 = e * i - f * h, f * g - d * i, d * h - e * g
    det = a * c00 + b * c01 + c * c02
    if not abs(det) > 1e-12 * max(1.0, abs(a * e * i)):
        return None
    inv = np.array(
        [
            [c00, c * h - b * i, b * f - c * e],
            [c01, a * i - c * g, c * d - a * f],
            [c02, b * g - a * h, a * e - b * d],
        ]
    ) / det
    return inv @ B


def fit_affine_irls(points_px: np.ndarray, flow_px: np.ndarray, iterations: int,
                    min_scale_px: float) -> np.ndarray:
    """Robust affine model of a flow field: ``flow ~= A @ [x, y, 1]``.

    ``points_px``: N x 2 pixel coordinates (x, y); ``flow_px``: N x 2 flow (px/frame).
    Starts with a few rounds of L1 regression (IRLS, weights 1/|r|, from the median
    translation), then ``iterations`` rounds of iteratively reweighted least squares with Tukey
    biweights on the residual norm (scale: MAD, floored at ``min_scale_px``), which give
    independently moving points (up to about a third of them) zero weight.
    Returns A, 2 x 3 float64. Deterministic.
    """
    points_px = np.asarray(points_px, dtype=np.float64)
    flow_px = np.asarray(flow_px, dtype=np.float64)
    if points_px.ndim != 2 or points_px.shape[1] != 2 or flow_px.shape != points_px.shape:
        raise ValueError(f"points {points_px.shape} and flow {flow_px.shape} must both be N x 2")
    X, centre, scale = _design(points_px)
    coef = np.zeros((3, 2))
    coef[2] = np.median(flow_px, axis=0)

    def solve(w: np.ndarray, coef: np.ndarray) -> np.ndarray:
        Xw = X * w[:, None]
        solved = _solve3(X.T @ Xw, Xw.T @ flow_px)
        return coef if solved is None else solved

    def residual_norm(coef: np.ndarray) -> np.ndarray:
        d = flow_px - X @ coef
        return np.sqrt(d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1])

    # L1 regression (IRLS with 1/|r| weights): convex, so the start does not matter
    for _ in range(L1_ITERATIONS):
        coef = solve(1.0 / np.maximum(residual_norm(coef), min_scale_px), coef)
    # Tukey biweights: outliers get exactly zero weight
    half = len(flow_px) // 2
    for _ in range(iterations):
        resid = residual_norm(coef)
        sigma = max(MAD_TO_SIGMA * float(np.partition(resid, half)[half]), min_scale_px)
        u = resid / (TUKEY_C * sigma)
        w = np.where(u < 1.0, (1.0 - u * u) ** 2, 0.0)
        if np.count_nonzero(w) < 6:
            break
        coef = solve(w, coef)
    return _to_pixel_affine(coef, centre, scale)


def fit_affine_ransac(points_px: np.ndarray, flow_px: np.ndarray,
                      threshold_px: float) -> np.ndarray:
    """Affine background fit with OpenCV RANSAC (``cv2.estimateAffine2D``); 2 x 3 float64.
    Falls back to the median translation when RANSAC finds no model."""
    src = np.asarray(points_px, dtype=np.float32)
    dst = src + np.asarray(flow_px, dtype=np.float32)
    model, _ = cv2.estimateAffine2D(
        src, dst, method=cv2.RANSAC, ransacReprojThreshold=threshold_px, maxIters=500,
        confidence=0.99, refineIters=10,
    )
    if model is None:
        A = np.zeros((2, 3))
        A[:, 2] = np.median(flow_px, axis=0)
        return A
    model = model.astype(np.float64)
    model[0, 0] -= 1.0  # estimateAffine2D maps points; the flow is the displacement
    model[1, 1] -= 1.0
    return model


def local_mean_std(x: np.ndarray, window_px: int) -> tuple[np.ndarray, np.ndarray]:
    """Mean and standard deviation of ``x`` (H x W float32) over window_px x window_px
    neighbourhoods (borders reflected). Returns two H x W float32 arrays."""
    k = (window_px, window_px)
    mean = cv2.boxFilter(x, cv2.CV_32F, k, borderType=cv2.BORDER_REFLECT)
    mean_sq = cv2.boxFilter(x * x, cv2.CV_32F, k, borderType=cv2.BORDER_REFLECT)
    std = np.sqrt(np.maximum(mean_sq - mean * mean, 0.0))
    return mean, std


def residual_ratio(flow_px: np.ndarray, affine: np.ndarray, config: FlowConfig) -> np.ndarray:
    """The motion ratio per pixel of a flow field (h x w x 2) against its affine background."""
    h, w = flow_px.shape[:2]
    ys, xs = np.mgrid[0:h, 0:w].astype(np.float32)
    bg_x = affine[0, 0] * xs + affine[0, 1] * ys + affine[0, 2]
    bg_y = affine[1, 0] * xs + affine[1, 1] * ys + affine[1, 2]
    magnitude = np.hypot(flow_px[..., 0] - bg_x, flow_px[..., 1] - bg_y).astype(np.float32)
    scale = max(MAD_TO_SIGMA * float(np.median(magnitude)), config.min_noise_px)
    normalised = magnitude / np.float32(scale)
    mean, std = local_mean_std(normalised, config.window_px)
    numerator = normalised - mean if config.ratio_mode == "deviation" else normalised
    return np.maximum(numerator, 0.0) / (std + np.float32(config.std_floor))


class FlowStage:
    """Optical-flow residual stage (see FlowConfig). Keeps the previous reduced grey frame."""

    name = "flow"

    def __init__(self, config: FlowConfig) -> None:
        self.config = config
        self._prev: np.ndarray | None = None
        self._size: tuple[int, int] | None = None
        self._grid: tuple[np.ndarray, np.ndarray] | None = None
        self._dis = None
        if config.method == "dis":
            self._dis = cv2.DISOpticalFlow_create(cv2.DISOPTICAL_FLOW_PRESET_ULTRAFAST)
            self._dis.setFinestScale(0)  # the preset stops at 1/4 size: too coarse here

    def _reduce(self, image: np.ndarray, seq: object) -> np.ndarray:
        h, w = image.shape[:2]
        d = self.config.downscale
        rw, rh = w // d, h // d
        if rw < MIN_FLOW_SIDE_PX or rh < MIN_FLOW_SIDE_PX:
            raise EvidenceError(
                f"flow: frame {seq}: {w} x {h} px reduced by downscale {d} is {rw} x {rh} px; "
                f"each side must be >= {MIN_FLOW_SIDE_PX} px (use a smaller downscale)"
            )
        grey = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
        if d == 1:
            return grey
        return cv2.resize(grey, (rw, rh), interpolation=cv2.INTER_AREA)

    def _flow(self, prev: np.ndarray, cur: np.ndarray) -> np.ndarray:
        if self._dis is not None:
            return self._dis.calc(prev, cur, None)
        return cv2.calcOpticalFlowFarneback(prev, cur, None, 0.5, 3, 9, 3, 5, 1.1, 0)

    def _grid_points(self, h: int, w: int) -> tuple[np.ndarray, np.ndarray]:
        if self._grid is None:
            step = self.config.grid_step_px
            ys, xs = np.mgrid[step // 2 : h : step, step // 2 : w : step]
            self._grid = (ys.ravel(), xs.ravel())
        return self._grid

    def process(self, frame: Frame) -> np.ndarray:
        """H x W float32 evidence (0/1 or 0..1); zeros for the first frame."""
        image = check_frame(frame, self.name)
        h, w = image.shape[:2]
        if self._size is not None and self._size != (w, h):
            raise EvidenceError(
                f"flow: frame {frame.seq}: size {w} x {h} px differs from the stream's "
                f"{self._size[0]} x {self._size[1]} px; call reset() when the camera changes"
            )
        cur = self._reduce(image, frame.seq)
        prev, self._prev, self._size = self._prev, cur, (w, h)
        if prev is None:
            return np.zeros((h, w), dtype=np.float32)
        flow = self._flow(prev, cur)
        rh, rw = cur.shape
        gy, gx = self._grid_points(rh, rw)
        points = np.column_stack([gx, gy]).astype(np.float64)
        samples = flow[gy, gx].astype(np.float64)
        cfg = self.config
        if cfg.fit == "ransac":
            affine = fit_affine_ransac(points, samples, cfg.ransac_threshold_px)
        else:
            affine = fit_affine_irls(points, samples, cfg.irls_iterations, cfg.min_noise_px)
        ratio = residual_ratio(flow, affine, cfg)
        if (rw, rh) != (w, h):
            ratio = cv2.resize(ratio, (w, h), interpolation=cv2.INTER_LINEAR)
        if cfg.output == "soft":
            evidence = np.clip(ratio / np.float32(cfg.ratio_threshold) - 1.0, 0.0, 1.0)
        else:
            evidence = (ratio > cfg.ratio_threshold).astype(np.float32)
        return np.ascontiguousarray(np.nan_to_num(evidence, nan=0.0), dtype=np.float32)

    def reset(self) -> None:
        """Forget the previous frame (the next frame gives zero evidence)."""
        self._prev = None
        self._size = None
        self._grid = None


PLUGIN = StagePlugin(
    name="flow", config_type=FlowConfig, factory=FlowStage, summary="optical-flow residual"
)
