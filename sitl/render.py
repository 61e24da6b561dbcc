"""The synthetic camera: ray-cast images of the world from the vehicle's pose.

Camera model: pinhole, ``hfov_deg`` across ``width_px``, square pixels, principal point at the
image centre; the optical axis is body x (forward), image right is body y and image down is
body z (FRD), after tilting the camera by ``mount_pitch_deg`` (nose-up positive) about body y.
Pixel (row v, column u) has its centre at image coordinates (u + 0.5, v + 0.5), so a camera-frame
point (x, y, z) with x > 0 lands at column ``W/2 + f*y/x - 0.5`` and row ``H/2 + f*z/x - 0.5``
with ``f = (W/2) / tan(hfov/2)``.

Each pixel's ray is traced against the ground plane (``down = 0``, textured), the targets
(spheres and axis-aligned boxes, nearest hit wins per pixel, so occlusion and apparent size are
exact) and otherwise the sky (a panorama fixed to the world). The camera-frame ray grid is
computed once; a frame costs one 3 x 3 rotation of the grid, one texture lookup and a ray test
of the pixels inside each target's projected bounding box.
"""

from __future__ import annotations

import math
from typing import Protocol

import cv2
import numpy as np

from sitl.scenario import CameraSpec
from sitl.textures import GROUND_TEXELS_PER_TILE, ground_texture, sky_texture
from sitl.world import TargetState, World

__all__ = ["PoseLike", "Renderer", "body_to_ned", "camera_to_ned", "focal_length_px"]

_SUN_TO_NED = np.array([-0.35, 0.45, -0.82])
_SUN_TO_NED = _SUN_TO_NED / np.linalg.norm(_SUN_TO_NED)
_AMBIENT, _DIFFUSE = 0.6, 0.4
_MIN_CAMERA_HEIGHT_M = 0.05


class PoseLike(Protocol):
    """What the renderer needs of a pose (``sitl.pose.Pose`` is one)."""

    @property
    def position_ned_m(self) -> tuple[float, float, float]: ...
    @property
    def yaw_deg(self) -> float: ...
    @property
    def pitch_deg(self) -> float: ...
    @property
    def roll_deg(self) -> float: ...


def focal_length_px(width_px: int, hfov_deg: float) -> float:
    """Pinhole focal length in pixels for a horizontal FOV across ``width_px``."""
    return (width_px / 2.0) / math.tan(math.radians(hfov_deg) / 2.0)


def body_to_ned(yaw_deg: float, pitch_deg: float, roll_deg: float) -> np.ndarray:
    """Rotation R_nb (3 x 3) taking body FRD vectors to NED: Rz(yaw) Ry(pitch) Rx(roll)."""
    cy, sy = math.cos(math.radians(yaw_deg)), math.sin(math.radians(yaw_deg))
    cp, sp = math.cos(math.radians(pitch_deg)), math.sin(math.radians(pitch_deg))
    cr, sr = math.cos(math.radians(roll_deg)), math.sin(math.radians(roll_deg))
    rz = np.array([[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]])
    ry = np.array([[cp, 0.0, sp], [0.0, 1.0, 0.0], [-sp, 0.0, cp]])
    rx = np.array([[1.0, 0.0, 0.0], [0.0, cr, -sr], [0.0, sr, cr]])
    return rz @ ry @ rx


def camera_to_ned(pose: PoseLike, camera: CameraSpec) -> np.ndarray:
    """Rotation R_nc (3 x 3) taking camera-frame vectors (x optical axis, y right, z down) to
    NED, for a camera fixed to the body (or level, if ``camera.stabilised``)."""
    pitch = 0.0 if camera.stabilised else pose.pitch_deg
    roll = 0.0 if camera.stabilised else pose.roll_deg
    return body_to_ned(pose.yaw_deg, pitch, roll) @ body_to_ned(0.0, camera.mount_pitch_deg, 0.0)


def _wrap(x: np.ndarray, period: float) -> np.ndarray:
    """``x`` modulo ``period`` into [0, period) (np.mod is ~10x slower on float32)."""
    return x - np.floor(x * np.float32(1.0 / period)) * np.float32(period)


def _wrap_pad(img: np.ndarray, rows: bool, cols: bool) -> np.ndarray:
    if rows:
        img = np.concatenate([img, img[:1]], axis=0)
    if cols:
        img = np.concatenate([img, img[:, :1]], axis=1)
    return img


def _blur_tiling(img: np.ndarray, sigma_px: float) -> np.ndarray:
    h, w = img.shape[:2]
    big = np.tile(img, (3, 3, 1))
    big = cv2.GaussianBlur(big, (0, 0), sigma_px)
    return big[h : 2 * h, w : 2 * w]


class Renderer:
    """Renders (H, W, 3) uint8 BGR frames of ``world`` as seen by ``camera``."""

    def __init__(self, camera: CameraSpec, world: World) -> None:
        self.camera = camera
        self.world = world
        w, h = camera.width_px, camera.height_px
        self.focal_px = focal_length_px(w, camera.hfov_deg)
        u = (np.arange(w) + 0.5 - w / 2.0) / self.focal_px
        v = (np.arange(h) + 0.5 - h / 2.0) / self.focal_px
        uu, vv = np.meshgrid(u, v)
        rays = np.stack([np.ones_like(uu), uu, vv], axis=-1)
        rays /= np.linalg.norm(rays, axis=-1, keepdims=True)
        self._rays_cam_t = np.ascontiguousarray(rays.reshape(-1, 3).T, dtype=np.float32)  # (3, H*W)

        bg = world.background
        seed = bg.texture_seed if bg.texture_seed is not None else world.scenario.seed
        rng = np.random.default_rng(seed)
        ground = ground_texture(bg, rng)
        sky = sky_texture(bg, rng)
        self._texel_m = bg.ground_tile_m / GROUND_TEXELS_PER_TILE
        self._n_ground = ground.shape[0]
        self._sky_px = sky.shape[0]
        self._sky_row0 = self._n_ground + 1
        self._atlas_sharp = self._atlas(ground, sky)
        self._atlas_blur = self._atlas(_blur_tiling(ground, 2.5), sky)
        self._horizon_img = np.empty((h, w, 3), np.uint8)
        self._horizon_img[:] = np.array(bg.horizon_rgb[::-1], np.uint8)
        self._fog_m = bg.fog_m

    def _atlas(self, ground: np.ndarray, sky: np.ndarray) -> np.ndarray:
        """Ground (wrap-padded by one texel so bilinear lookups tile) above the sky dome."""
        g = _wrap_pad(ground, rows=True, cols=True)
        width = max(g.shape[1], sky.shape[1])
        atlas = np.zeros((g.shape[0] + sky.shape[0], width, 3), np.uint8)
        atlas[: g.shape[0], : g.shape[1]] = g
        atlas[g.shape[0] :, : sky.shape[1]] = sky
        return atlas

    def render(self, t_s: float, pose: PoseLike) -> np.ndarray:
        """The camera image at scenario time ``t_s`` from ``pose``: (H, W, 3) uint8 BGR."""
        cam = self.camera
        h, w = cam.height_px, cam.width_px
        r_nc = camera_to_ned(pose, cam)
        pn, pe, pd = (float(x) for x in pose.position_ned_m)
        rays = r_nc.astype(np.float32) @ self._rays_cam_t  # (3, H*W) NED unit rays
        dn, de, dd = rays[0], rays[1], rays[2]

        # ground plane down = 0, seen from above: distance along each ray. A camera on (or
        # below) the ground sees it from _MIN_CAMERA_HEIGHT_M, as from a landing gear.
        height_m = max(-pd, _MIN_CAMERA_HEIGHT_M)
        ground = dd > 1e-6
        t = np.where(ground, np.float32(height_m) / np.maximum(dd, 1e-6), 0.0)
        t = t.astype(np.float32, copy=False)
        scale = np.float32(1.0 / self._texel_m)
        gx = _wrap((t * de + pe) * scale, self._n_ground)
        gy = _wrap((t * dn + pn) * scale, self._n_ground)
        # sky: stereographic dome coordinates
        k = np.float32(0.5 * (self._sky_px - 1)) / np.maximum(1.0 - dd, 1e-3)
        sx = de * k + np.float32(0.5 * (self._sky_px - 1))
        sy = np.float32(self._sky_row0 + 0.5 * (self._sky_px - 1)) - dn * k
        map_x = np.where(ground, gx, sx).reshape(h, w)
        map_y = np.where(ground, gy, sy).reshape(h, w)
        m1, m2 = cv2.convertMaps(map_x, map_y, cv2.CV_16SC2)  # fixed point: faster lookups
        sharp = cv2.remap(self._atlas_sharp, m1, m2, cv2.INTER_LINEAR, cv2.BORDER_REPLICATE)
        blur = cv2.remap(self._atlas_blur, m1, m2, cv2.INTER_LINEAR, cv2.BORDER_REPLICATE)

        # texture level from a pixel's ground footprint (t^2 / (f h) metres), fog with distance
        fp = np.float32(1.0 / (self.focal_px * height_m * self._texel_m))
        w_blur = np.clip((t * t * fp - 1.0) * np.float32(1 / 3.0), 0.0, 1.0).reshape(h, w)
        fog = np.exp(t * np.float32(-1.0 / self._fog_m)).reshape(h, w)
        image = cv2.blendLinear(sharp, blur, 1.0 - w_blur, w_blur)
        image = cv2.blendLinear(image, self._horizon_img, fog, 1.0 - fog)

        depth = np.where(ground, t, np.inf).reshape(h, w)
        rays_img = rays.T.reshape(h, w, 3)
        r_cn = r_nc.T
        p = np.array([pn, pe, pd])
        for target in self.world.targets_at(t_s):
            self._draw_target(image, depth, rays_img, p, r_cn, target)
        return image

    def _roi(self, c_cam: np.ndarray, radius_m: float) -> tuple[int, int, int, int] | None:
        """Pixel box (row0, row1, col0, col1) holding a sphere of ``radius_m`` around the
        camera-frame point ``c_cam``; the whole image if the sphere reaches behind the camera;
        None if it is entirely behind."""
        h, w = self.camera.height_px, self.camera.width_px
        if c_cam[0] < -radius_m:
            return None
        if c_cam[0] - radius_m < 0.05:
            return 0, h, 0, w
        corners = c_cam[None, :] + radius_m * np.array(
            [[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], float
        )
        u = w / 2.0 + self.focal_px * corners[:, 1] / corners[:, 0]
        v = h / 2.0 + self.focal_px * corners[:, 2] / corners[:, 0]
        c0, c1 = max(int(math.floor(u.min())) - 1, 0), min(int(math.ceil(u.max())) + 1, w)
        r0, r1 = max(int(math.floor(v.min())) - 1, 0), min(int(math.ceil(v.max())) + 1, h)
        if c0 >= c1 or r0 >= r1:
            return None
        return r0, r1, c0, c1

    def _draw_target(
        self,
        image: np.ndarray,
        depth: np.ndarray,
        rays: np.ndarray,
        cam_pos_ned: np.ndarray,
        r_cn: np.ndarray,
        target: TargetState,
    ) -> None:
        rel = np.asarray(target.position_ned_m, float) - cam_pos_ned  # centre from camera, NED
        if target.shape == "sphere":
            if target.radius_m is None:
                raise RuntimeError("_draw_target: expected target.radius_m is not None")
            bound = float(target.radius_m)
        else:
            if target.size_m is None:
                raise RuntimeError("_draw_target: expected target.size_m is not None")
            bound = 0.5 * float(np.linalg.norm(target.size_m))
        roi = self._roi(r_cn @ rel, bound)
        if roi is None:
            return
        r0, r1, c0, c1 = roi
        d = rays[r0:r1, c0:c1].astype(np.float64)  # (h, w, 3)
        if target.shape == "sphere":
            hit, t, normal = _hit_sphere(d, rel, float(target.radius_m))  # type: ignore[arg-type]  # a sphere has one
        else:
            hit, t, normal = _hit_box(d, rel, np.asarray(target.size_m, float) / 2.0)
        zbuf = depth[r0:r1, c0:c1]
        hit &= t < zbuf
        if not hit.any():
            return
        shade = _AMBIENT + _DIFFUSE * np.clip(normal @ _SUN_TO_NED, 0.0, 1.0)
        bgr = np.array(target.color_rgb[::-1], float)
        colour = np.clip(shade[..., None] * bgr, 0, 255).astype(np.uint8)
        patch = image[r0:r1, c0:c1]
        patch[hit] = colour[hit]
        zbuf[hit] = t[hit]


def _hit_sphere(
    d: np.ndarray, centre: np.ndarray, radius_m: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Ray-sphere test for unit rays ``d`` (..., 3) from the origin against a sphere at
    ``centre`` (3,). Returns hit mask (...), distance (...) in m, outward unit normal (..., 3)."""
    b = d @ centre
    cc = float(centre @ centre) - radius_m * radius_m
    disc = b * b - cc
    root = np.sqrt(np.maximum(disc, 0.0))
    t = b - root if cc > 0 else b + root  # from inside: the far wall
    hit = (disc >= 0) & (t > 0)
    t = np.where(hit, t, np.inf)
    normal = (np.where(hit, t, 0.0)[..., None] * d - centre) / radius_m
    return hit, t, normal


def _hit_box(
    d: np.ndarray, centre: np.ndarray, half_m: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Slab test of unit rays ``d`` (..., 3) from the origin against the axis-aligned box
    ``centre`` +- ``half_m`` (NED). Returns hit mask, distance in m, outward unit face normal."""
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / np.where(np.abs(d) < 1e-12, 1e-12, d)
    t1 = (centre - half_m) * inv
    t2 = (centre + half_m) * inv
    t_near = np.minimum(t1, t2)
    t_far = np.maximum(t1, t2)
    t_enter = t_near.max(axis=-1)
    t_exit = t_far.min(axis=-1)
    inside = t_enter <= 0
    t = np.where(inside, t_exit, t_enter)
    hit = (t_exit >= np.maximum(t_enter, 0.0)) & (t > 0)
    t = np.where(hit, t, np.inf)
    # the face hit: the slab that set t_enter (or t_exit from inside); normal against the ray
    face = np.where(inside[..., None], t_far == t_exit[..., None], t_near == t_enter[..., None])
    normal = np.where(face, -np.sign(d), 0.0)
    normal = np.where(inside[..., None], -normal, normal)
    return hit, t, normal
