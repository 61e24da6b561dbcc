"""Evidence per equal-angle cell: a target drives the population the same wherever it sits."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.controller import ControllerConfig, NeuralController
from companion.errors import InputError
from companion.geometry import SolidAngleResampler, camera_vfov_deg


def _pixel_rays(model: str, h: int, w: int, hfov: float) -> np.ndarray:
    """(H, W, 3) unit camera rays (x right, y down, z forward) through the pixel centres."""
    v = camera_vfov_deg(model, w, h, hfov, None)
    fx = (np.arange(w) + 0.5) / w - 0.5
    fy = (np.arange(h) + 0.5) / h - 0.5
    X, Y = np.meshgrid(fx, fy)
    if model == "pinhole":
        x = X * 2.0 * math.tan(math.radians(hfov) / 2.0)
        y = Y * 2.0 * math.tan(math.radians(v) / 2.0)
        d = np.stack([x, y, np.ones_like(x)], axis=-1)
    else:
        az, el = np.radians(X * hfov), np.radians(Y * v)
        d = np.stack([np.cos(el) * np.sin(az), np.sin(el), np.cos(el) * np.cos(az)], axis=-1)
    return d / np.linalg.norm(d, axis=-1, keepdims=True)


def _disk(model: str, h: int, w: int, hfov: float, az_deg: float, radius_deg: float) -> np.ndarray:
    """Binary evidence of a round target of angular radius ``radius_deg`` at azimuth ``az_deg``
    (on the horizon), 4 x 4 supersampled so the mask is a coverage fraction."""
    big = _pixel_rays(model, 4 * h, 4 * w, hfov)
    a = math.radians(az_deg)
    t = np.array([math.sin(a), 0.0, math.cos(a)])
    inside = (big @ t >= math.cos(math.radians(radius_deg))).astype(np.float64)
    return inside.reshape(h, 4, w, 4).mean(axis=(1, 3))


def _drive(cfg: ControllerConfig, e: np.ndarray) -> float:
    return float(NeuralController.from_config(cfg)._downsample(e).sum())


@pytest.mark.parametrize("model", ["pinhole", "equiangular"])
@pytest.mark.parametrize("hfov", [60.0, 90.0, 120.0])
def test_a_target_gives_the_same_drive_at_the_centre_and_40_deg_off_axis(
    model: str, hfov: float
) -> None:
    """Default camera grid (144 x 256 -> 36 x 64): a round target (radius 4 deg) at the image
    centre and 40 deg off axis (20 deg at 60 deg FOV, whose half-width is 30) gives the same
    summed evidence within 5 %. With area-averaged pixels the pinhole's off-axis target would
    count up to 2.3x more (cos^-3)."""
    off = 40.0 if hfov > 80.0 else 20.0
    cfg = ControllerConfig(camera_model=model, hfov_deg=hfov, kappa=1.0, kappa_vertical=1.0)
    centre = _drive(cfg, _disk(model, 144, 256, hfov, 0.0, 4.0))
    side = _drive(cfg, _disk(model, 144, 256, hfov, off, 4.0))
    assert centre > 0.0
    assert side == pytest.approx(centre, rel=0.05)
    if model == "pinhole":
        pixels = cfg.model_copy(update={"evidence_cells": "pixels"})
        ratio = _drive(pixels, _disk(model, 144, 256, hfov, off, 4.0)) / _drive(
            pixels, _disk(model, 144, 256, hfov, 0.0, 4.0)
        )
        assert ratio > 1.1  # what the equal-angle cells remove


@pytest.mark.parametrize("hfov", [90.0, 110.0, 120.0])
@pytest.mark.parametrize("width", [64, 256])
def test_the_2d_world_row_counts_a_target_by_its_angle(hfov: float, width: int) -> None:
    """A 1 x W pinhole row (the 2-D world): a disk 6 deg wide covers the same total evidence at
    the centre and 40 deg off axis, within 5 %."""
    from companion.research.sim.vision2d import disk_coverage, pinhole_column_edges_rad

    cfg = ControllerConfig(
        evidence_height=1, evidence_width=width, rows=1, cols=64, hfov_deg=hfov, vertical=False
    )
    edges = pinhole_column_edges_rad(width, hfov)
    drives = []
    for az in (0.0, 40.0):
        a = math.radians(az)
        r = 10.0 * math.sin(math.radians(3.0))
        disk = np.array([[10.0 * math.cos(a), 10.0 * math.sin(a), r]])
        u = disk_coverage(np.zeros(2), 0.0, disk, edges).sum(axis=0)
        drives.append(_drive(cfg, u[None, :]))
    assert drives[1] == pytest.approx(drives[0], rel=0.05)


def test_cells_tile_the_view_and_keep_uniform_evidence() -> None:
    r = SolidAngleResampler("pinhole", (144, 256), 36, 64, 90.0)
    u = r(np.ones((144, 256)))
    reached = r.cell_solid_angle_sr > 0.0
    np.testing.assert_allclose(u[reached.reshape(36, 64)], 1.0, atol=1e-12)
    # the image's solid angle is all accounted for: 4 asin(sin(h/2) sin(v/2)) for a pinhole
    h, v = math.radians(90.0), math.radians(camera_vfov_deg("pinhole", 256, 144, 90.0, None))
    expected = 4.0 * math.asin(math.sin(h / 2) * math.sin(v / 2))
    assert float(r.cell_solid_angle_sr.sum()) == pytest.approx(expected, rel=2e-3)
    with pytest.raises(InputError, match="shape"):
        r(np.ones((10, 10)))
    with pytest.raises(InputError, match="camera model"):
        SolidAngleResampler("fisheye", (10, 10), 5, 5, 90.0)
