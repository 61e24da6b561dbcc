"""Optical-flow residual stage: background motion is explained away, independent motion is not."""

from __future__ import annotations

import numpy as np
import pytest

from companion.errors import EvidenceError
from companion.evidence import create_stage
from companion.evidence.flow import fit_affine_irls, local_mean_std
from companion.types import Frame
from tests.io.scenes import H_PX, W_PX, make_scene, object_box, scene_frame


def test_irls_recovers_the_background_affine_despite_outliers():
    rng = np.random.default_rng(3)
    pts = rng.uniform(0, 100, size=(400, 2))
    A = np.array([[0.02, -0.01, 1.5], [0.015, 0.01, -0.7]])
    flow = pts @ A[:, :2].T + A[:, 2] + rng.normal(0, 0.02, size=(400, 2))
    outliers = rng.random(400) < 0.3
    flow[outliers] += rng.uniform(3, 6, size=(int(outliers.sum()), 2))
    fit = fit_affine_irls(pts, flow, iterations=8, min_scale_px=0.01)
    np.testing.assert_allclose(fit, A, atol=0.02)


def test_local_mean_std_of_a_constant_is_that_constant_and_zero():
    x = np.full((10, 12), 2.5, np.float32)
    mean, std = local_mean_std(x, 5)
    np.testing.assert_allclose(mean, 2.5, rtol=1e-6)
    np.testing.assert_allclose(std, 0.0, atol=1e-3)


@pytest.mark.parametrize("cfg", [{}, {"fit": "ransac"}, {"method": "dis"}, {"output": "soft"}])
def test_moving_object_stands_out_from_the_drifting_background(cfg):
    stage = create_stage({"kind": "flow", **cfg})
    first = stage.process(scene_frame(0))
    assert not first.any()  # the first frame has no flow
    for i in range(1, 6):
        out = stage.process(scene_frame(i))
    rows, cols = object_box(5)
    on_object = float(out[rows, cols].mean())
    background = out.copy()
    background[10:46, 10 + 3 * 4 : 50 + 3 * 5] = 0.0  # everything near the object's path
    assert on_object > 0.5
    assert float(background.mean()) < 0.02


def test_pure_camera_motion_gives_almost_no_evidence():
    background, _ = make_scene(1)
    stage = create_stage({"kind": "flow"})
    for i in range(5):
        image = background[10 + i : 10 + i + H_PX, 10 + 2 * i : 10 + 2 * i + W_PX].copy()
        out = stage.process(Frame(i, float(i), image))
    assert float(out.mean()) < 0.01


def test_a_size_change_is_rejected_until_reset():
    stage = create_stage({"kind": "flow"})
    stage.process(scene_frame(0))
    small = Frame(1, 0.0, np.zeros((H_PX // 2, W_PX // 2, 3), np.uint8))
    with pytest.raises(EvidenceError, match="differs from the stream"):
        stage.process(small)
    stage.reset()
    assert stage.process(small).shape == (H_PX // 2, W_PX // 2)


def test_too_small_for_the_downscale_is_a_clear_error():
    stage = create_stage({"kind": "flow", "downscale": 4})
    with pytest.raises(EvidenceError, match="smaller downscale"):
        stage.process(Frame(0, 0.0, np.zeros((40, 40, 3), np.uint8)))


def test_small_solver_matches_numpy_and_reports_singular_systems():
    from companion.evidence.flow import _solve3

    rng = np.random.default_rng(5)
    M = rng.normal(size=(3, 3))
    M = M @ M.T + np.eye(3)
    B = rng.normal(size=(3, 2))
    np.testing.assert_allclose(_solve3(M, B), np.linalg.solve(M, B), atol=1e-12)
    assert _solve3(np.ones((3, 3)), B) is None


def test_fit_rejects_mismatched_inputs():
    with pytest.raises(ValueError, match="N x 2"):
        fit_affine_irls(np.zeros((5, 2)), np.zeros((4, 2)), 3, 0.1)
