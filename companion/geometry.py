"""Population geometry: one unit ray per neuron, and area downsampling of evidence maps.

Conventions (all functions here):

- **Camera frame** (OpenCV): x right, y down, z forward (along the optical axis).
- **Body frame** FRD: x forward, y right, z down.
- **Population grid**: ``rows x cols`` cells over the image. Neuron index ``i = r * cols + c``
  (row-major), row 0 at the top of the image, column 0 at the left. Every array of per-neuron
  values (evidence ``u``, state ``n``) uses this order, so ``evidence_rc.ravel()`` is ``u``.
- A ray matrix ``P`` has shape ``(3, k)`` (float64), column ``i`` the unit FRD direction of the
  centre of cell ``i``.
- ``R_body_cam`` (3, 3) maps camera-frame vectors to body-frame vectors: ``v_body = R @ v_cam``.
  The default mount looks forward (camera z = body x, camera x = body y, camera y = body z).

Pure numpy; shape and value checks at the boundary raise :class:`companion.errors.InputError`.
"""

from __future__ import annotations

import math

import numpy as np

from companion.errors import InputError

__all__ = [
    "R_BODY_CAM_FORWARD",
    "AreaDownsampler",
    "SolidAngleResampler",
    "camera_mount_rotation",
    "camera_vfov_deg",
    "downsample_area",
    "equiangular_rays",
    "pinhole_rays",
    "ray_angles_deg",
]

#: Camera (x right, y down, z forward) to body FRD for a camera looking straight forward.
R_BODY_CAM_FORWARD = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]], dtype=np.float64)
R_BODY_CAM_FORWARD.setflags(write=False)


def _check_grid(cols: int, rows: int) -> tuple[int, int]:
    if isinstance(cols, bool) or isinstance(rows, bool):
        raise InputError(f"grid size must be integers, got cols={cols!r}, rows={rows!r}")
    try:
        c, r = int(cols), int(rows)
    except (TypeError, ValueError) as exc:
        raise InputError(f"grid size must be integers, got cols={cols!r}, rows={rows!r}") from exc
    if c != cols or r != rows or c < 1 or r < 1:
        raise InputError(f"grid size must be positive integers, got cols={cols!r}, rows={rows!r}")
    return c, r


def _check_fov(name: str, value_deg: float, max_deg: float) -> float:
    v = float(value_deg)
    if not math.isfinite(v) or v <= 0.0 or v >= max_deg:
        raise InputError(f"{name} must be in (0, {max_deg:g}) degrees, got {value_deg!r}")
    return v


def _check_rotation(R_body_cam: np.ndarray | None) -> np.ndarray:
    if R_body_cam is None:
        return R_BODY_CAM_FORWARD
    R = np.asarray(R_body_cam, dtype=np.float64)
    if R.shape != (3, 3) or not np.all(np.isfinite(R)):
        raise InputError(f"R_body_cam must be a finite 3 x 3 rotation matrix, got shape {R.shape}")
    if not np.allclose(R @ R.T, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0.0:
        raise InputError("R_body_cam must be a proper rotation (orthonormal, det +1)")
    return R


def camera_mount_rotation(
    pitch_deg: float = 0.0, yaw_deg: float = 0.0, roll_deg: float = 0.0
) -> np.ndarray:
    """Rotation ``R_body_cam`` (3, 3) for a camera mounted with the given angles.

    ``pitch_deg``: optical axis tilted up (positive) or down (negative) from body forward.
    ``yaw_deg``: optical axis turned to the right (positive) of body forward.
    ``roll_deg``: image rotated clockwise (positive) about the optical axis, as seen from behind.
    Applied in the order roll, then pitch, then yaw (intrinsic z-y-x of the mount in FRD):
    ``R = Rz(yaw) @ Ry(pitch) @ Rx(roll) @ R_BODY_CAM_FORWARD``. With FRD (z down), a positive
    rotation about body y turns forward towards up, so ``Ry(+pitch)`` is "pitch up".
    """
    vals = (float(pitch_deg), float(yaw_deg), float(roll_deg))
    if not all(math.isfinite(v) for v in vals):
        raise InputError(f"mount angles must be finite degrees, got {vals}")
    p, y, r = (math.radians(v) for v in vals)
    cp, sp, cy, sy, cr, sr = (
        math.cos(p),
        math.sin(p),
        math.cos(y),
        math.sin(y),
        math.cos(r),
        math.sin(r),
    )
    Rz = np.array([[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]])
    Ry = np.array([[cp, 0.0, sp], [0.0, 1.0, 0.0], [-sp, 0.0, cp]])
    Rx = np.array([[1.0, 0.0, 0.0], [0.0, cr, -sr], [0.0, sr, cr]])
    return Rz @ Ry @ Rx @ R_BODY_CAM_FORWARD


def _cell_centres(cols: int, rows: int) -> tuple[np.ndarray, np.ndarray]:
    """Fractions ``(c + 0.5) / cols`` and ``(r + 0.5) / rows`` of every cell centre across the
    image, in (0, 1): two (rows * cols,) arrays in row-major order (index ``r * cols + c``)."""
    xx, yy = np.meshgrid((np.arange(cols) + 0.5) / cols, (np.arange(rows) + 0.5) / rows)
    return xx.ravel(), yy.ravel()


def _to_body(d_cam: np.ndarray, R: np.ndarray) -> np.ndarray:
    d = R @ d_cam
    d /= np.linalg.norm(d, axis=0, keepdims=True)
    return np.ascontiguousarray(d, dtype=np.float64)


def pinhole_rays(
    cols: int,
    rows: int,
    hfov_deg: float,
    vfov_deg: float | None = None,
    R_body_cam: np.ndarray | None = None,
) -> np.ndarray:
    """Unit FRD body-frame rays through the centres of a ``rows x cols`` grid on a pinhole image.

    The image plane spans exactly ``hfov_deg`` horizontally (its left and right *edges* are at
    -+hfov/2; cell centres are half a cell inside) and ``vfov_deg`` vertically. ``vfov_deg``
    defaults to the value for square pixels: ``2 atan(tan(hfov/2) * rows / cols)``.

    Returns ``P``, shape ``(3, rows * cols)``, float64, column ``r * cols + c`` for row ``r``
    (0 = top) and column ``c`` (0 = left).
    """
    c, r = _check_grid(cols, rows)
    h = _check_fov("hfov_deg", hfov_deg, 180.0)
    R = _check_rotation(R_body_cam)
    half_w = math.tan(math.radians(h) / 2.0)  # image half-width at unit focal length
    if vfov_deg is None:
        half_h = half_w * r / c
    else:
        half_h = math.tan(math.radians(_check_fov("vfov_deg", vfov_deg, 180.0)) / 2.0)
    tx, ty = _cell_centres(c, r)
    d_cam = np.stack([(tx * 2.0 - 1.0) * half_w, (ty * 2.0 - 1.0) * half_h, np.ones(r * c)])
    return _to_body(d_cam, R)


def equiangular_rays(
    cols: int,
    rows: int,
    hfov_deg: float,
    vfov_deg: float | None = None,
    R_body_cam: np.ndarray | None = None,
) -> np.ndarray:
    """Unit FRD rays for a grid uniform in azimuth and elevation (an equiangular camera model).

    Cell centres are at azimuth ``((c + 0.5)/cols - 0.5) * hfov`` (positive right) and elevation
    ``((r + 0.5)/rows - 0.5) * vfov`` (positive down, row 0 at the top). ``vfov_deg`` defaults to
    the same angular pitch as the columns: ``hfov * rows / cols``. hfov up to 360 deg (a full
    ring), vfov below 180 deg. Direction in camera coordinates:
    ``(cos(el) sin(az), sin(el), cos(el) cos(az))``.

    Returns ``P`` (3, rows * cols), float64, same index order as :func:`pinhole_rays`.
    """
    c, r = _check_grid(cols, rows)
    h = _check_fov("hfov_deg", hfov_deg, 360.0 + 1e-9)
    v = h * r / c if vfov_deg is None else float(vfov_deg)
    v = _check_fov("vfov_deg", v, 180.0)
    R = _check_rotation(R_body_cam)
    tx, ty = _cell_centres(c, r)
    aa = np.radians((tx - 0.5) * h)
    ee = np.radians((ty - 0.5) * v)
    d_cam = np.stack([np.cos(ee) * np.sin(aa), np.sin(ee), np.cos(ee) * np.cos(aa)])
    return _to_body(d_cam, R)


def ray_angles_deg(P: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Azimuth (right of body forward, positive right) and elevation (positive up), degrees.

    ``P``: (3, k) FRD unit rays. Returns two (k,) arrays.
    """
    P = np.asarray(P, dtype=np.float64)
    if P.ndim != 2 or P.shape[0] != 3:
        raise InputError(f"P must have shape (3, k), got {P.shape}")
    az = np.degrees(np.arctan2(P[1], P[0]))
    el = np.degrees(np.arctan2(-P[2], np.hypot(P[0], P[1])))
    return az, el


def _area_matrix(n_in: int, n_out: int) -> np.ndarray:
    """(n_out, n_in) averaging weights: output cell j covers input span [j, j+1) * n_in/n_out."""
    scale = n_in / n_out
    lo = np.arange(n_out)[:, None] * scale
    hi = lo + scale
    edges = np.arange(n_in)[None, :]
    overlap = np.clip(np.minimum(hi, edges + 1) - np.maximum(lo, edges), 0.0, None)
    return overlap / scale


class AreaDownsampler:
    """Area-averaging resize of an ``(H, W)`` evidence map to the ``(rows, cols)`` grid.

    Each output cell is the mean of the input over the cell's footprint, with fractional pixel
    weights where cell borders cut pixels (any integer or non-integer ratio; upsampling gives a
    piecewise-constant image). So the mean is preserved and a one-pixel blob survives with
    value ``blob / (cell area in pixels)``.

    Reductions use OpenCV's ``INTER_AREA``, which computes exactly these weights (verified
    against the explicit weight matrices to 1e-7 for integer and non-integer ratios, see
    tests) and is fast (tens of microseconds at 144 x 256) without BLAS threads. Upsampling in
    either axis uses the explicit separable weight matrices (``rows x H`` and ``W x cols``).
    Output float64. Non-finite input is reported from the (small) output: NaN and inf survive
    averaging with positive weights.
    """

    def __init__(self, in_hw: tuple[int, int], rows: int, cols: int) -> None:
        c, r = _check_grid(cols, rows)
        if len(in_hw) != 2:
            raise InputError(f"in_hw must be (H, W), got {in_hw!r}")
        w_in, h_in = _check_grid(in_hw[1], in_hw[0])
        self.in_hw = (h_in, w_in)
        self.out_rc = (r, c)
        self._A_rows = _area_matrix(h_in, r)  # (rows, H)
        self._A_cols_T = np.ascontiguousarray(_area_matrix(w_in, c).T)  # (W, cols)
        self._use_cv2 = r <= h_in and c <= w_in

    def reference(self, evidence_hw: np.ndarray) -> np.ndarray:
        """The same result from the explicit weight matrices (slow; tests and diagnostics)."""
        e = np.asarray(evidence_hw, dtype=np.float64)
        if e.shape != self.in_hw:
            raise InputError(f"evidence map must have shape {self.in_hw}, got {e.shape}")
        return self._A_rows @ e @ self._A_cols_T

    def __call__(self, evidence_hw: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """``evidence_hw`` (H, W) finite -> (rows, cols) float64 cell means."""
        e = np.asarray(evidence_hw)
        if e.shape != self.in_hw:
            raise InputError(f"evidence map must have shape {self.in_hw}, got {e.shape}")
        if self._use_cv2:
            import cv2

            if e.dtype != np.float32:
                e = e.astype(np.float64, copy=False)
            res = cv2.resize(e, (self.out_rc[1], self.out_rc[0]), interpolation=cv2.INTER_AREA)
            res = res.reshape(self.out_rc)
        else:
            res = self._A_rows @ e.astype(np.float64, copy=False) @ self._A_cols_T
        if not np.all(np.isfinite(res)):
            raise InputError("evidence map contains NaN or inf; only finite values are allowed")
        if out is None:
            return res.astype(np.float64, copy=False)
        out[...] = res
        return out


def downsample_area(evidence_hw: np.ndarray, rows: int, cols: int) -> np.ndarray:
    """Area-average an ``(H, W)`` map to ``(rows, cols)`` (see :class:`AreaDownsampler`)."""
    e = np.asarray(evidence_hw)
    if e.ndim != 2:
        raise InputError(f"evidence map must be 2-D (H, W), got shape {e.shape}")
    return AreaDownsampler(e.shape, rows, cols)(e)


# --------------------------------------------------------------------------------------------
# evidence per equal-angle cell (a target's drive must not depend on where it sits in the image)


def camera_vfov_deg(
    model: str, width_px: int, height_px: int, hfov_deg: float, vfov_deg: float | None
) -> float:
    """The camera's vertical field of view (deg) through the image centre: ``vfov_deg`` if
    given, else square pixels (pinhole ``2 atan(tan(hfov/2) H/W)``, equiangular ``hfov H/W``)."""
    if vfov_deg is not None:
        return _check_fov("vfov_deg", vfov_deg, 180.0)
    h = _check_fov("hfov_deg", hfov_deg, 180.0)
    if model == "pinhole":
        return math.degrees(2.0 * math.atan(math.tan(math.radians(h) / 2.0) * height_px / width_px))
    if model == "equiangular":
        return h * height_px / width_px
    raise InputError(f"camera model must be 'pinhole' or 'equiangular', got {model!r}")


class SolidAngleResampler:
    """Evidence of an ``(H, W)`` camera image integrated over ``rows x cols`` equal-angle cells.

    The cells tile the view uniformly in azimuth and elevation (the grid of
    :func:`equiangular_rays` over ``hfov_deg`` x the camera's vertical FOV), whatever the lens;
    each cell's value is the solid-angle-weighted mean of the image pixels inside it:
    ``u_j = sum_p w_pj e_p / sum_p w_pj`` with ``w_pj`` the solid angle of the part of pixel
    ``p`` that falls in cell ``j`` (pinhole: ``dx dy / (1 + x^2 + y^2)^(3/2)`` at unit focal
    length; equiangular: ``cos(el) d(az) d(el)``). So a target covers the same number of cells
    (and gives the same summed evidence) at the image centre and near its edge, where pinhole
    pixels are narrower in angle. Pixels are split into ``supersample`` parts per axis (16
    along a 1-pixel-high image's row) to place cell borders inside pixels; the weights are a
    sparse ``(k, H W)`` matrix built once. Cells that no pixel reaches (the corners of the
    angular grid outside a pinhole image) get evidence 0. :attr:`rays_cam`: the cells' centre
    rays in camera coordinates (x right, y down, z forward).
    """

    def __init__(
        self,
        model: str,
        in_hw: tuple[int, int],
        rows: int,
        cols: int,
        hfov_deg: float,
        vfov_deg: float | None = None,
        supersample: int = 4,
    ) -> None:
        from scipy import sparse

        c, r = _check_grid(cols, rows)
        w_in, h_in = _check_grid(in_hw[1], in_hw[0])
        h = _check_fov("hfov_deg", hfov_deg, 180.0)
        v = camera_vfov_deg(model, w_in, h_in, h, vfov_deg)
        if int(supersample) < 1:
            raise InputError(f"supersample must be >= 1, got {supersample!r}")
        self.in_hw, self.out_rc = (h_in, w_in), (r, c)
        self.hfov_deg, self.vfov_deg = h, v
        sx = max(int(supersample), 16 if h_in == 1 else 1)
        sy = 1 if h_in == 1 else int(supersample)
        # sub-pixel centres as fractions across the image, and their solid angles
        fx = (np.arange(w_in * sx) + 0.5) / (w_in * sx)
        fy = (np.arange(h_in * sy) + 0.5) / (h_in * sy)
        if model == "pinhole":
            half_w = math.tan(math.radians(h) / 2.0)
            half_h = math.tan(math.radians(v) / 2.0)
            x = (fx * 2.0 - 1.0) * half_w
            y = (fy * 2.0 - 1.0) * half_h
            X, Y = np.meshgrid(x, y)
            q = 1.0 + X * X + Y * Y
            omega = (2.0 * half_w / x.size) * (2.0 * half_h / y.size) / q**1.5
            az = np.arctan2(X, 1.0)
            el = np.arctan2(Y, np.sqrt(1.0 + X * X))
        elif model == "equiangular":
            A, E = np.meshgrid(np.radians((fx - 0.5) * h), np.radians((fy - 0.5) * v))
            omega = np.cos(E) * (math.radians(h) / fx.size) * (math.radians(v) / fy.size)
            az, el = A, E
        else:
            raise InputError(f"camera model must be 'pinhole' or 'equiangular', got {model!r}")
        cx = np.clip(np.floor((az / math.radians(h) + 0.5) * c), 0, c - 1).astype(np.int64)
        cy = np.clip(np.floor((el / math.radians(v) + 0.5) * r), 0, r - 1).astype(np.int64)
        cell = (cy * c + cx).ravel()
        py = np.repeat(np.arange(h_in), sy)[:, None]
        px = np.repeat(np.arange(w_in), sx)[None, :]
        pix = (py * w_in + px).ravel()
        M = sparse.coo_matrix((omega.ravel(), (cell, pix)), shape=(r * c, h_in * w_in)).tocsr()
        M.sum_duplicates()
        cell_omega = np.asarray(M.sum(axis=1)).ravel()
        #: (k,) solid angle (sr) of the image inside each cell (0: no pixel reaches it)
        self.cell_solid_angle_sr = cell_omega
        inv = np.where(cell_omega > 0.0, 1.0 / np.where(cell_omega > 0.0, cell_omega, 1.0), 0.0)
        self._M = sparse.diags(inv) @ M
        self._M = self._M.tocsr()
        tx, ty = _cell_centres(c, r)
        aa = np.radians((tx - 0.5) * h)
        ee = np.radians((ty - 0.5) * v)
        self.rays_cam = np.stack([np.cos(ee) * np.sin(aa), np.sin(ee), np.cos(ee) * np.cos(aa)])

    def __call__(self, evidence_hw: np.ndarray) -> np.ndarray:
        """``evidence_hw`` (H, W) -> (rows, cols) float64 solid-angle-weighted cell means."""
        e = np.asarray(evidence_hw)
        if e.shape != self.in_hw:
            raise InputError(f"evidence map must have shape {self.in_hw}, got {e.shape}")
        out = self._M @ e.reshape(-1).astype(np.float64, copy=False)
        return np.asarray(out).reshape(self.out_rc)
