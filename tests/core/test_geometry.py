"""Population geometry: ray conventions, mount rotation, area downsampling."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from companion.errors import InputError
from companion.geometry import (
    AreaDownsampler,
    camera_mount_rotation,
    downsample_area,
    equiangular_rays,
    pinhole_rays,
    ray_angles_deg,
)


@pytest.mark.parametrize("make", [pinhole_rays, equiangular_rays])
def test_rays_are_unit_row_major_and_centre_looks_forward(make) -> None:
    P = make(5, 3, 90.0)
    assert P.shape == (3, 15) and P.dtype == np.float64
    np.testing.assert_allclose(np.linalg.norm(P, axis=0), 1.0, atol=1e-12)
    np.testing.assert_allclose(P[:, 1 * 5 + 2], [1.0, 0.0, 0.0], atol=1e-12)  # centre cell
    az, el = ray_angles_deg(P)
    # row-major: column index grows to the right, row index grows downward
    assert np.all(np.diff(az.reshape(3, 5), axis=1) > 0)
    assert np.all(np.diff(el.reshape(3, 5), axis=0) < 0)
    assert P[1, 0] < 0 and P[2, 0] < 0  # top-left cell: left (-y) and up (-z) in FRD


def test_pinhole_edges_span_hfov_and_cell_centres_sit_half_a_cell_inside() -> None:
    hfov = 110.0
    for cols in (4, 64, 1001):
        P = pinhole_rays(cols, 1, hfov)
        az, el = ray_angles_deg(P)
        np.testing.assert_allclose(el, 0.0, atol=1e-12)
        expected = math.degrees(math.atan(math.tan(math.radians(hfov / 2)) * (1 - 1 / cols)))
        np.testing.assert_allclose([az[0], az[-1]], [-expected, expected], atol=1e-9)
    # many columns: the outermost centres approach the edges at -+hfov/2
    assert abs(ray_angles_deg(pinhole_rays(100_001, 1, hfov))[0][-1] - hfov / 2) < 1e-3


def test_pinhole_default_vfov_is_square_pixels() -> None:
    cols, rows, hfov = 64, 36, 120.0
    P = pinhole_rays(cols, rows, hfov)
    # square pixels: image-plane coordinates x/z and y/z have the same pitch
    x, y = P[1] / P[0], P[2] / P[0]
    pitch_x = np.diff(x.reshape(rows, cols), axis=1)
    pitch_y = np.diff(y.reshape(rows, cols), axis=0)
    np.testing.assert_allclose(pitch_x, pitch_x[0, 0])
    np.testing.assert_allclose(pitch_y, pitch_x[0, 0])
    P2 = pinhole_rays(
        cols,
        rows,
        hfov,
        vfov_deg=2 * math.degrees(math.atan(math.tan(math.radians(60)) * rows / cols)),
    )
    np.testing.assert_allclose(P, P2, atol=1e-12)


def test_equiangular_uniform_azimuth() -> None:
    az, el = ray_angles_deg(equiangular_rays(8, 1, 160.0))
    np.testing.assert_allclose(np.diff(az), 20.0)
    np.testing.assert_allclose(az[0], -70.0)
    np.testing.assert_allclose(el, 0.0, atol=1e-12)
    ring = equiangular_rays(4, 1, 360.0)
    az_ring, _ = ray_angles_deg(ring)
    np.testing.assert_allclose(np.sort(az_ring), [-135.0, -45.0, 45.0, 135.0])


def test_mount_rotation_pitch_up_and_yaw_right() -> None:
    up = pinhole_rays(3, 3, 60.0, R_body_cam=camera_mount_rotation(pitch_deg=30.0))
    az, el = ray_angles_deg(up)
    np.testing.assert_allclose([az[4], el[4]], [0.0, 30.0], atol=1e-9)
    right = pinhole_rays(3, 3, 60.0, R_body_cam=camera_mount_rotation(yaw_deg=40.0))
    az, el = ray_angles_deg(right)
    np.testing.assert_allclose([az[4], el[4]], [40.0, 0.0], atol=1e-9)
    down = camera_mount_rotation(pitch_deg=-90.0)
    np.testing.assert_allclose(
        down @ [0.0, 0.0, 1.0], [0.0, 0.0, 1.0], atol=1e-12
    )  # optical axis down
    R = camera_mount_rotation(12.0, -33.0, 7.0)
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0)


def test_geometry_rejects_bad_input() -> None:
    with pytest.raises(InputError, match="hfov_deg"):
        pinhole_rays(4, 4, 180.0)
    with pytest.raises(InputError, match="positive integers"):
        pinhole_rays(0, 4, 90.0)
    with pytest.raises(InputError, match="rotation"):
        pinhole_rays(4, 4, 90.0, R_body_cam=np.diag([1.0, 1.0, -1.0]))
    with pytest.raises(InputError, match="2-D"):
        downsample_area(np.zeros((4, 4, 3)), 2, 2)
    with pytest.raises(InputError, match="NaN or inf"):
        downsample_area(np.full((4, 4), np.nan), 2, 2)


@pytest.mark.parametrize(
    ("hw", "rc"),
    [((144, 256), (36, 64)), ((100, 70), (36, 64)), ((97, 131), (13, 17)), ((5, 7), (5, 7))],
)
def test_downsample_preserves_mean_and_one_pixel_blobs(hw, rc) -> None:
    rng = np.random.default_rng(3)
    e = rng.random(hw)
    out = downsample_area(e, *rc)
    assert out.shape == rc
    assert out.mean() == pytest.approx(e.mean(), rel=1e-6)  # OpenCV uses float32 weights
    h, w = hw
    r, c = rc
    cell_area = (h / r) * (w / c)
    for _ in range(20):
        blob = np.zeros(hw)
        i, j = int(rng.integers(h)), int(rng.integers(w))
        blob[i, j] = 1.0
        d = downsample_area(blob, r, c)
        assert d.sum() == pytest.approx(blob.sum() * r * c / (h * w))
        assert d.max() >= 1.0 / cell_area / 4 - 1e-12  # survives (split over <= 4 cells)
        rr, cc = np.unravel_index(np.argmax(d), d.shape)
        assert abs(rr - i * r / h) <= 1.0 and abs(cc - j * c / w) <= 1.0


def test_downsample_matches_opencv_inter_area_for_integer_ratio() -> None:
    rng = np.random.default_rng(4)
    e = rng.random((144, 256)).astype(np.float32)
    ours = AreaDownsampler((144, 256), 36, 64)(e)
    ref = cv2.resize(e, (64, 36), interpolation=cv2.INTER_AREA)
    np.testing.assert_allclose(ours, ref, atol=1e-5)
    # the cheap alternative loses small blobs: INTER_LINEAR samples only block middles
    blob = np.zeros((144, 256), np.float32)
    blob[0, 0] = 1.0
    assert cv2.resize(blob, (64, 36), interpolation=cv2.INTER_LINEAR).max() == 0.0
    assert AreaDownsampler((144, 256), 36, 64)(blob).max() == pytest.approx(1 / 16)


@pytest.mark.parametrize(
    ("hw", "rc"),
    [((144, 256), (36, 64)), ((150, 250), (36, 64)), ((97, 131), (13, 17)), ((36, 64), (72, 100))],
)
def test_fast_path_equals_the_explicit_area_weights(hw, rc) -> None:
    rng = np.random.default_rng(8)
    e = rng.random(hw)
    ds = AreaDownsampler(hw, *rc)
    np.testing.assert_allclose(ds(e), ds.reference(e), atol=2e-7)
    np.testing.assert_allclose(ds(e.astype(np.float32)), ds.reference(e), atol=5e-7)
    assert ds(e).dtype == np.float64


def test_downsampler_out_argument_and_shape_check() -> None:
    ds = AreaDownsampler((8, 8), 2, 4)
    out = np.empty((2, 4))
    res = ds(np.ones((8, 8)), out=out)
    assert res is out
    np.testing.assert_allclose(out, 1.0)
    with pytest.raises(InputError, match="shape"):
        ds(np.ones((8, 9)))


def test_mount_roll_turns_image_right_towards_body_down() -> None:
    """roll_deg > 0: camera rolled clockwise as seen from behind, so image right (camera +x)
    points to body down and image top (camera -y) to body right; the optical axis stays."""
    R = camera_mount_rotation(roll_deg=90.0)
    np.testing.assert_allclose(R @ [1.0, 0.0, 0.0], [0.0, 0.0, 1.0], atol=1e-12)
    np.testing.assert_allclose(R @ [0.0, -1.0, 0.0], [0.0, 1.0, 0.0], atol=1e-12)
    P = pinhole_rays(3, 3, 60.0, R_body_cam=R)
    az, el = ray_angles_deg(P)
    off = math.degrees(math.atan(math.tan(math.radians(30.0)) * 2.0 / 3.0))
    np.testing.assert_allclose([az[4], el[4]], [0.0, 0.0], atol=1e-9)  # centre: forward
    np.testing.assert_allclose([az[5], el[5]], [0.0, -off], atol=1e-9)  # right cell: below
    np.testing.assert_allclose([az[1], el[1]], [off, 0.0], atol=1e-9)  # top cell: right
