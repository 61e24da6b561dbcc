"""Optical-flow residual evidence (the paper's Methods, multi-target tracking).

Per frame pair: dense flow ``I`` on a reduced grey image; background flow ``I_bg`` from a robust
affine fit; residual ``r = I - I_bg``; its magnitude normalised by a robust global scale; 5 x 5
local mean and standard deviation; motion where the ratio of residual to local spread exceeds a
threshold. Beyond the paper (``docs/tracking-flow.md``): the flow against a frame ``baseline_s``
old, a background fit per band of rows, a texture gate, a pixel trace (``persistence_s``) and
moving objects (``object_hold_s``: a texture blob a detection touched is evidence as a whole,
held while it stays a blob, longer the longer it was tracked). See
:class:`~companion.evidence.config.FlowConfig` for every parameter.
"""

from __future__ import annotations

from collections import deque

import cv2
import numpy as np

from companion.errors import EvidenceError
from companion.evidence.base import StagePlugin, check_frame
from companion.evidence.config import FlowConfig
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


BAND_BASIS = 5  # per band and flow component: 1, x, x^2, y, x y


def _band_basis(xs: np.ndarray, ys: np.ndarray, w: int, h: int) -> np.ndarray:
    """Basis [1, x, x^2, y, x y] (..., 5) in normalised coordinates (x, y in about -1..1)."""
    x = (xs - 0.5 * (w - 1)) / (0.5 * w)
    y = (ys - 0.5 * (h - 1)) / (0.5 * w)
    return np.stack([np.ones_like(x), x, x * x, y, x * y], axis=-1)


def fit_bands_irls(points_px: np.ndarray, flow_px: np.ndarray, band_of_point: np.ndarray,
                   n_bands: int, w: int, h: int, iterations: int,
                   min_scale_px: float) -> np.ndarray:
    """Robust background flow per horizontal band of rows: coefficients (n_bands, 5, 2).

    ``points_px``: N x 2 (x, y) pixel coordinates in a w x h image; ``flow_px``: N x 2
    (px/frame); ``band_of_point``: N band indices 0..n_bands-1. In each band,
    flow ~= B(x, y) @ coef with B = [1, x, x^2, y, x y] (normalised image coordinates). That is
    exact, to first order in the band's height, for the flow of a camera rotation (yaw gives
    ``u ~ f + x^2 / f``, which no affine model has) and for a translating camera over a ground
    plane (``u ~ x y'``, ``v ~ y'^2`` in the distance below the horizon ``y'``), and it is only
    the rotation in bands of sky: one affine model over the whole image has to compromise
    between a near ground plane and a sky at infinity. Fitting: L1 rounds then Tukey-biweight
    IRLS, as :func:`fit_affine_irls`, all bands at once. A band with fewer than 15 samples gets
    the median flow of all samples. Deterministic.
    """
    points_px = np.asarray(points_px, dtype=np.float64)
    flow_px = np.asarray(flow_px, dtype=np.float64)
    p = BAND_BASIS
    order = np.argsort(band_of_point, kind="stable")
    counts = np.bincount(band_of_point, minlength=n_bands)[:n_bands]
    m = max(int(counts.max()), 1)
    slot = np.arange(len(order)) - np.repeat(np.cumsum(counts) - counts, counts)
    bands = band_of_point[order]
    X = np.zeros((n_bands, m, p))
    F = np.zeros((n_bands, m, 2))
    valid = np.zeros((n_bands, m))
    X[bands, slot] = _band_basis(points_px[order, 0], points_px[order, 1], w, h)
    F[bands, slot] = flow_px[order]
    valid[bands, slot] = 1.0
    usable = counts >= 3 * p
    fallback = np.median(flow_px, axis=0)
    coef = np.zeros((n_bands, p, 2))
    coef[:, 0, :] = fallback
    ridge = 1e-6 * np.eye(p)[None]
    half = np.maximum(counts // 2, 0)
    rows = np.arange(n_bands)

    def residual_norm(c: np.ndarray) -> np.ndarray:
        d = F - X @ c
        return np.sqrt(d[..., 0] * d[..., 0] + d[..., 1] * d[..., 1])

    def solve(wt: np.ndarray, c: np.ndarray) -> np.ndarray:
        wt = wt * valid
        Xw = X * wt[..., None]
        A = np.swapaxes(Xw, 1, 2) @ X + ridge * np.maximum(wt.sum(axis=1), 1.0)[:, None, None]
        B = np.swapaxes(Xw, 1, 2) @ F
        ok = usable & (np.count_nonzero(wt, axis=1) >= 2 * p)
        out = c.copy()
        if ok.any():
            out[ok] = np.linalg.solve(A[ok], B[ok])
        return out

    for _ in range(L1_ITERATIONS):
        coef = solve(1.0 / np.maximum(residual_norm(coef), min_scale_px), coef)
    for _ in range(iterations):
        resid = residual_norm(coef)
        ranked = np.sort(np.where(valid > 0, resid, np.inf), axis=1)
        sigma = np.maximum(MAD_TO_SIGMA * ranked[rows, np.minimum(half, m - 1)], min_scale_px)
        u = resid / (TUKEY_C * sigma[:, None])
        wt = np.where(u < 1.0, (1.0 - u * u) ** 2, 0.0)
        coef = solve(wt, coef)
    coef[~usable] = 0.0
    coef[~usable, 0, :] = fallback
    return coef


def local_mean_std(x: np.ndarray, window_px: int) -> tuple[np.ndarray, np.ndarray]:
    """Mean and standard deviation of ``x`` (H x W float32) over window_px x window_px
    neighbourhoods (borders reflected). Returns two H x W float32 arrays."""
    k = (window_px, window_px)
    mean = cv2.boxFilter(x, cv2.CV_32F, k, borderType=cv2.BORDER_REFLECT)
    mean_sq = cv2.boxFilter(x * x, cv2.CV_32F, k, borderType=cv2.BORDER_REFLECT)
    std = np.sqrt(np.maximum(mean_sq - mean * mean, 0.0))
    return mean, std


def affine_field(affine: np.ndarray, h: int, w: int) -> np.ndarray:
    """The flow field (h x w x 2, float32) of a 2 x 3 affine model ``A @ [x, y, 1]``."""
    ys, xs = np.mgrid[0:h, 0:w].astype(np.float32)
    bg_x = affine[0, 0] * xs + affine[0, 1] * ys + affine[0, 2]
    bg_y = affine[1, 0] * xs + affine[1, 1] * ys + affine[1, 2]
    return np.stack([bg_x, bg_y], axis=-1).astype(np.float32)


def residual_ratio(flow_px: np.ndarray, background_px: np.ndarray, config: FlowConfig,
                   out_size: tuple[int, int] | None = None,
                   scale_mask: np.ndarray | None = None) -> np.ndarray:
    """The motion ratio per pixel of a flow field (h x w x 2) against its background: a 2 x 3
    affine model or an h x w x 2 background field. The residual's robust scale is taken over
    ``scale_mask`` (h x w bool, e.g. the textured pixels) when it holds at least 64 pixels, else
    over the whole image. With ``out_size`` (W, H) the normalised residual is resized to that
    size before the local statistics (``stats_full_res``)."""
    h, w = flow_px.shape[:2]
    bg = affine_field(background_px, h, w) if background_px.shape == (2, 3) else background_px
    d = flow_px - bg
    magnitude = np.sqrt(d[..., 0] * d[..., 0] + d[..., 1] * d[..., 1]).astype(np.float32)
    sample = magnitude
    if scale_mask is not None and np.count_nonzero(scale_mask) >= 64:
        sample = magnitude[scale_mask]
    scale = max(MAD_TO_SIGMA * float(np.median(sample)), config.min_noise_px)
    normalised = magnitude / np.float32(scale)
    if out_size is not None and out_size != (w, h):
        normalised = cv2.resize(normalised, out_size, interpolation=cv2.INTER_LINEAR)
    mean, std = local_mean_std(normalised, config.window_px)
    numerator = normalised - mean if config.ratio_mode == "deviation" else normalised
    return np.maximum(numerator, 0.0) / (std + np.float32(config.std_floor))


class FlowStage:
    """Optical-flow residual stage (see FlowConfig). Keeps recent reduced grey frames (one, or
    enough to span ``baseline_s``)."""

    name = "flow"

    def __init__(self, config: FlowConfig) -> None:
        self.config = config
        self._history: deque[tuple[float, np.ndarray]] = deque(maxlen=config.history_frames)
        self._size: tuple[int, int] | None = None
        self._grid: tuple[np.ndarray, np.ndarray] | None = None
        self._band_rows: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        self._trace: np.ndarray | None = None
        self._trace_t_s: float | None = None
        self._window: np.ndarray | None = None
        self._obj_age_s: np.ndarray | None = None
        self._obj_since_s: np.ndarray | None = None
        self._dis = None
        if config.method == "dis":
            self._dis = cv2.DISOpticalFlow.create(cv2.DISOPTICAL_FLOW_PRESET_ULTRAFAST)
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
            return self._dis.calc(prev, cur, None)  # type: ignore[call-overload]  # stubs: no None
        return cv2.calcOpticalFlowFarneback(prev, cur, None, 0.5, 3, 9, 3, 5, 1.1, 0)

    def _grid_points(self, h: int, w: int) -> tuple[np.ndarray, np.ndarray]:
        if self._grid is None:
            step = self.config.grid_step_px
            ys, xs = np.mgrid[step // 2 : h : step, step // 2 : w : step]
            self._grid = (ys.ravel(), xs.ravel())
        return self._grid

    def _reference(self, t_s: float) -> np.ndarray | None:
        """The kept frame to compute the flow from: the newest one at least ``baseline_s``
        older than ``t_s`` (else the oldest kept), None if nothing is kept."""
        if not self._history:
            return None
        baseline = self.config.baseline_s
        for t_old, grey in reversed(self._history):
            if t_s - t_old >= baseline:
                return grey
        return self._history[0][1]

    def _band_background(self, flow: np.ndarray, gy: np.ndarray, gx: np.ndarray) -> np.ndarray:
        """Dense background field (h x w x 2) from per-band fits, coefficients interpolated
        linearly between band centres so the field has no steps at band edges."""
        cfg = self.config
        h, w = flow.shape[:2]
        n = min(cfg.bands, max(1, h // max(cfg.grid_step_px, 1)))
        if self._band_rows is None:
            edges = np.linspace(0, h, n + 1)
            band_of_point = np.clip(np.searchsorted(edges, gy, side="right") - 1, 0, n - 1)
            centres = 0.5 * (edges[:-1] + edges[1:])
            rows = np.arange(h, dtype=np.float64)
            interp = np.zeros((h, n))
            if n == 1:
                interp[:, 0] = 1.0
            else:
                pos = np.clip(np.interp(rows, centres, np.arange(n)), 0, n - 1)
                lo = np.minimum(np.floor(pos).astype(int), n - 2)
                frac = pos - lo
                interp[rows.astype(int), lo] = 1.0 - frac
                interp[rows.astype(int), lo + 1] = frac
            ys, xs = np.mgrid[0:h, 0:w].astype(np.float32)
            basis = np.ascontiguousarray(_band_basis(xs, ys, w, h), dtype=np.float32)
            self._band_rows = (band_of_point, interp, basis)
        band_of_point, interp, basis = self._band_rows
        points = np.column_stack([gx, gy]).astype(np.float64)
        samples = flow[gy, gx].astype(np.float64)
        coef = fit_bands_irls(points, samples, band_of_point, n, w, h, cfg.irls_iterations,
                              cfg.min_noise_px)
        coef_rows = (interp @ coef.reshape(n, -1)).reshape(h, BAND_BASIS, 2).astype(np.float32)
        field = np.empty((h, w, 2), np.float32)
        for k in range(2):  # 5 multiply-adds of h x w planes: much cheaper than an einsum
            acc = basis[..., 0] * coef_rows[:, 0, k, None]
            for j in range(1, BAND_BASIS):
                acc += basis[..., j] * coef_rows[:, j, k, None]
            field[..., k] = acc
        return field

    def _texture_gate(self, grey: np.ndarray) -> np.ndarray:
        """1 near pixels with two-dimensional image structure (where flow is measured, not
        extrapolated: corners and edges of a target against the sky), else 0; float32 of the
        reduced image's shape. Inside texture-less regions (a smooth cloud, blue sky) dense
        flow is only the smoothness prior's guess, and its residual is no evidence of motion."""
        cfg = self.config
        eig = cv2.cornerMinEigenVal(grey, 3, ksize=3)
        gate: np.ndarray = (eig >= cfg.min_texture).astype(np.uint8)
        if cfg.texture_dilate_px > 0:
            k = 2 * cfg.texture_dilate_px + 1
            gate = cv2.dilate(gate, np.ones((k, k), np.uint8))
        return gate.astype(np.float32)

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
        t_s = float(frame.t_capture_s)
        if self._history and not t_s >= self._history[-1][0]:
            self._history.clear()  # time went backwards (a restamped or restarted source)
            self._trace = None
            self._trace_t_s = None
            self._obj_age_s = self._obj_since_s = None
        prev = self._reference(t_s)
        last = self._history[-1][1] if self._history else None
        self._history.append((t_s, cur))
        self._size = (w, h)
        if prev is None or last is None:
            return np.zeros((h, w), dtype=np.float32)
        # backward flow (current -> reference): the residual is in the current frame's pixels,
        # not where things were baseline_s ago
        flow = self._flow(cur, prev)
        rh, rw = cur.shape
        gy, gx = self._grid_points(rh, rw)
        cfg = self.config
        if cfg.fit == "bands":
            background: np.ndarray = self._band_background(flow, gy, gx)
        else:
            points = np.column_stack([gx, gy]).astype(np.float64)
            samples = flow[gy, gx].astype(np.float64)
            if cfg.fit == "ransac":
                background = fit_affine_ransac(points, samples, cfg.ransac_threshold_px)
            else:
                background = fit_affine_irls(points, samples, cfg.irls_iterations,
                                             cfg.min_noise_px)
        gate = self._texture_gate(cur) if cfg.min_texture > 0.0 else None
        ratio = residual_ratio(flow, background, cfg, (w, h) if cfg.stats_full_res else None)
        if gate is not None:
            gate_r = gate
            if gate.shape != ratio.shape:
                gate = cv2.resize(gate, (ratio.shape[1], ratio.shape[0]),
                                  interpolation=cv2.INTER_NEAREST)
            ratio = ratio * gate
        if ratio.shape != (h, w):
            ratio = cv2.resize(ratio, (w, h), interpolation=cv2.INTER_LINEAR)
        if cfg.output == "soft":
            evidence = np.clip(ratio / np.float32(cfg.ratio_threshold) - 1.0, 0.0, 1.0)
        else:
            evidence = (ratio > cfg.ratio_threshold).astype(np.float32)
        evidence = np.nan_to_num(evidence, nan=0.0).astype(np.float32, copy=False)
        dt_s = 0.0 if self._trace_t_s is None else max(t_s - self._trace_t_s, 0.0)
        shift_px = None
        if cfg.persistence_s > 0.0 or cfg.object_hold_s > 0.0:
            shift_px = self._global_shift(last, cur)
        objects = None
        if cfg.object_hold_s > 0.0 and gate is not None:
            objects, unexplained = self._track_objects(gate_r, evidence, dt_s, shift_px)
            evidence = evidence * unexplained
        evidence = self._persist(evidence, t_s, dt_s, shift_px)
        if objects is not None:
            evidence = np.maximum(evidence, objects)
        return np.ascontiguousarray(evidence, dtype=np.float32)

    def _global_shift(self, last: np.ndarray, cur: np.ndarray) -> tuple[float, float]:
        """The image's global shift (dx, dy) from the last reduced frame to this one, in
        reduced pixels (phase correlation)."""
        if self._window is None or self._window.shape != cur.shape:
            self._window = cv2.createHanningWindow((cur.shape[1], cur.shape[0]), cv2.CV_32F)
        (dx, dy), _ = cv2.phaseCorrelate(last.astype(np.float32), cur.astype(np.float32),
                                         self._window)
        return float(dx), float(dy)

    def _track_objects(self, gate_r: np.ndarray, evidence: np.ndarray, dt_s: float,
                       shift_px: tuple[float, float] | None) -> tuple[np.ndarray, np.ndarray]:
        """Moving objects (``object_hold_s``): the texture gate's connected blobs (reduced
        image) are the candidate objects. Each blob inherits, from last frame's objects under
        it (moved with the global shift ``shift_px``), the oldest track age and the most recent
        detection; a blob that a detection touches is detected now (a new object starts at age
        0). A blob is an object while the time since its last detection is at most the time
        it was tracked (first to last detection), clipped to ``object_min_hold_s`` ..
        ``object_hold_s``: an object tracked for long is held for long, a one-off detection
        only briefly. Returns the full-size 0/1 object map
        and the full-size 0/1 map of pixels whose detections no object explains (outside the
        small blobs: those keep the pixel-wise trace)."""
        cfg = self.config
        h, w = evidence.shape
        rh, rw = gate_r.shape
        n, labels_cv, stats, _ = cv2.connectedComponentsWithStats(
            gate_r.astype(np.uint8), connectivity=8, ltype=cv2.CV_32S)
        labels = np.asarray(labels_cv, dtype=np.int32)  # CV_32S already: no copy
        small = stats[:, cv2.CC_STAT_AREA] <= cfg.object_max_share * rh * rw
        small[0] = False  # label 0: no texture
        if evidence.shape != (rh, rw):
            hits_r = cv2.resize(evidence, (rw, rh), interpolation=cv2.INTER_AREA) > 0.0
        else:
            hits_r = evidence > 0.0
        age_s = np.zeros(n)
        since_s = np.full(n, np.inf)
        if (self._obj_age_s is not None and self._obj_age_s.shape == (rh, rw)
                and self._obj_since_s is not None and shift_px is not None):
            m = np.array([[1, 0, shift_px[0]], [0, 1, shift_px[1]]], dtype=np.float32)
            moved_age = cv2.warpAffine(self._obj_age_s, m, (rw, rh), flags=cv2.INTER_NEAREST,
                                       borderMode=cv2.BORDER_CONSTANT, borderValue=0)
            moved_since = cv2.warpAffine(self._obj_since_s, m, (rw, rh),
                                         flags=cv2.INTER_NEAREST,
                                         borderMode=cv2.BORDER_CONSTANT, borderValue=np.inf)
            inside = (labels > 0) & np.isfinite(moved_since)
            np.maximum.at(age_s, labels[inside], moved_age[inside] + dt_s)
            np.minimum.at(since_s, labels[inside], moved_since[inside] + dt_s)
        since_s[np.unique(labels[hits_r])] = 0.0
        # tracked from first to last detection (age - since); -inf without a track
        with np.errstate(invalid="ignore"):
            tracked_s = np.where(np.isfinite(since_s), age_s - since_s, -np.inf)
        hold_s = np.clip(tracked_s, cfg.object_min_hold_s, cfg.object_hold_s)
        keep = small & (since_s <= hold_s)
        age_s[~keep] = 0.0
        since_s[~keep] = np.inf
        self._obj_age_s = age_s.astype(np.float32)[labels]
        self._obj_since_s = since_s.astype(np.float32)[labels]
        objects_r = keep[labels].astype(np.uint8)
        # a detection within a pixel of a small blob is that blob's (the upsampled ratio
        # reaches a little beyond the gate)
        unexplained_r = 1 - cv2.dilate(small[labels].astype(np.uint8), np.ones((3, 3), np.uint8))
        if (rh, rw) != (h, w):
            objects_r = cv2.resize(objects_r, (w, h), interpolation=cv2.INTER_NEAREST)
            unexplained_r = cv2.resize(unexplained_r, (w, h), interpolation=cv2.INTER_NEAREST)
        return objects_r.astype(np.float32), unexplained_r.astype(np.float32)

    def _persist(self, evidence: np.ndarray, t_s: float, dt_s: float,
                 shift_px: tuple[float, float] | None) -> np.ndarray:
        """The evidence trace: a detection fades over ``persistence_s`` instead of vanishing
        in the next frame (small, steadily moving targets are detected only intermittently).
        The trace is moved with the image's global shift since the last frame (``shift_px``,
        reduced pixels), so a turning camera does not smear it."""
        tau = self.config.persistence_s
        if tau <= 0.0:
            self._trace_t_s = t_s
            return evidence
        if self._trace is not None and shift_px is not None:
            decay = np.float32(np.exp(-dt_s / tau))
            d = self.config.downscale
            shift = np.array([[1, 0, shift_px[0] * d], [0, 1, shift_px[1] * d]], dtype=np.float32)
            h, w = evidence.shape
            moved = cv2.warpAffine(self._trace, shift, (w, h), flags=cv2.INTER_LINEAR,
                                   borderMode=cv2.BORDER_CONSTANT, borderValue=0)
            evidence = np.maximum(evidence, moved * decay)
        self._trace, self._trace_t_s = evidence, t_s
        if self.config.output == "binary":
            # a binary detection is held at full weight for persistence_s, then dropped: a
            # target seen now and then weighs as much as one seen in every frame
            return (evidence >= np.float32(np.exp(-1.0))).astype(np.float32)
        return evidence

    def reset(self) -> None:
        """Forget the kept frames and the trace (the next frame gives zero evidence)."""
        self._trace = None
        self._trace_t_s = None
        self._obj_age_s = self._obj_since_s = None
        self._history.clear()
        self._size = None
        self._grid = None
        self._band_rows = None


PLUGIN = StagePlugin(
    name="flow", config_type=FlowConfig, factory=FlowStage, summary="optical-flow residual"
)
