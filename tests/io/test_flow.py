"""Optical-flow residual stage: background motion is explained away, independent motion is not."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from companion.errors import EvidenceError
from companion.evidence import create_stage
from companion.evidence.flow import (
    BAND_BASIS,
    _band_basis,
    fit_affine_irls,
    fit_bands_irls,
    local_mean_std,
)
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


@pytest.mark.parametrize(
    "cfg", [{}, {"fit": "irls"}, {"fit": "ransac"}, {"method": "dis"}, {"output": "soft"}]
)
def test_moving_object_stands_out_from_the_drifting_background(cfg):
    # 3 px/frame at 30 Hz: fast enough frame to frame, so no baseline
    stage = create_stage({"kind": "flow", "baseline_s": 0.0, **cfg})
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


def _rotation_and_ground_flow(w: int, h: int, f_px: float) -> tuple[np.ndarray, np.ndarray]:
    """Grid points and the flow of a camera yawing 1 deg and moving 0.5 m forward at 2.5 m
    over a ground plane (lower half) below a sky at infinity (upper half)."""
    ys, xs = np.mgrid[2:h:4, 2:w:4]
    x = (xs - w / 2) / f_px
    y = (ys - h / 2) / f_px
    omega = np.radians(1.0)
    u = f_px * omega * (1 + x * x)
    v = f_px * omega * x * y
    ground = y > 0
    inv_depth = np.where(ground, y / 2.5, 0.0)  # 1 / distance along the axis
    u = u + f_px * x * 0.5 * inv_depth
    v = v + f_px * y * 0.5 * inv_depth
    pts = np.column_stack([xs.ravel(), ys.ravel()]).astype(float)
    return pts, np.column_stack([u.ravel(), v.ravel()])


def test_band_fit_explains_sky_and_ground_where_one_affine_cannot():
    w, h, f_px = 128, 72, 64.0
    pts, flow = _rotation_and_ground_flow(w, h, f_px)
    n = 6
    band = np.clip((pts[:, 1] * n / h).astype(int), 0, n - 1)
    coef = fit_bands_irls(pts, flow, band, n, w, h, 5, 0.01)
    assert coef.shape == (n, BAND_BASIS, 2)
    model = np.einsum("np,npk->nk", _band_basis(pts[:, 0], pts[:, 1], w, h), coef[band])
    band_err = np.linalg.norm(model - flow, axis=1)
    A = fit_affine_irls(pts, flow, 5, 0.01)
    affine_err = np.linalg.norm(pts @ A[:, :2].T + A[:, 2] - flow, axis=1)
    # the band model is nearly exact away from the horizon band; one affine is not
    assert np.median(band_err) < 0.02
    assert np.percentile(band_err, 90) < 0.1 * np.percentile(affine_err, 90)


def _sky_with_box(x_px: float, shift_px: float, sharp_box: bool = True) -> np.ndarray:
    """256 x 144 smooth bright 'sky' (shifted by shift_px, sub-pixel) with a small dark box
    (13 x 5 px) at column x_px (sub-pixel), or a soft blob of the same size if not sharp."""
    rng = np.random.default_rng(11)
    clouds = cv2.GaussianBlur(rng.random((160, 280)).astype(np.float32), (0, 0), 8)
    clouds = (clouds - clouds.min()) / np.ptp(clouds)
    sky = (150 + 80 * clouds).astype(np.float32)
    m = np.float32([[1, 0, 8 + shift_px], [0, 1, 8]])
    img = cv2.warpAffine(sky, m, (256, 144), flags=cv2.INTER_LINEAR)
    box = np.zeros((144, 256), np.float32)
    box[60:65, 100:113] = 1.0
    if not sharp_box:
        box = cv2.GaussianBlur(box, (0, 0), 6) * 4.0
    box = cv2.warpAffine(box, np.float32([[1, 0, x_px - 100], [0, 1, 0]]), (256, 144))
    img = img * (1 - np.clip(box, 0, 1)) + 35.0 * np.clip(box, 0, 1)
    return cv2.cvtColor(np.clip(img, 0, 255).astype(np.uint8), cv2.COLOR_GRAY2BGR)


def _run_slow(cfg: dict, sharp_box: bool = True, frames: int = 31) -> np.ndarray:
    """A box drifting 0.1 px/frame at 15 Hz while the sky jitters by +-0.3 px."""
    stage = create_stage({"kind": "flow", **cfg})
    rng = np.random.default_rng(2)
    out = None
    for i in range(frames):
        image = _sky_with_box(100 + 0.1 * i, float(rng.uniform(-0.3, 0.3)), sharp_box)
        out = stage.process(Frame(i, 100.0 + i / 15.0, image))
    return out


def test_a_slow_target_needs_the_time_baseline():
    on = slice(56, 69), slice(100, 117)
    with_baseline = _run_slow({"persistence_s": 0.0, "object_hold_s": 0.0})
    frame_to_frame = _run_slow({"baseline_s": 0.0, "persistence_s": 0.0, "object_hold_s": 0.0})
    assert with_baseline[on].mean() > 0.5
    assert frame_to_frame[on].max() == 0.0
    background = with_baseline.copy()
    background[40:85, 85:135] = 0.0
    assert float(background.mean()) < 0.01


def test_a_soft_blob_is_not_trackable_texture():
    # the same drift as a blurred blob (a cloud): no 2-D structure, so no evidence at all
    soft = _run_slow({}, sharp_box=False)
    without_gate = _run_slow({"min_texture": 0.0}, sharp_box=False)
    assert float(without_gate.mean()) > 0.02  # the blob's flow residual alone is "motion"
    assert float(soft.mean()) < 0.002


def test_the_baseline_uses_frames_at_least_that_old():
    stage = create_stage({"kind": "flow", "baseline_s": 0.2, "history_frames": 8})
    for i in range(6):
        stage.process(scene_frame(i, t0_s=0.0))  # 30 Hz
    ref = stage._reference(5 / 30.0 + 1 / 30.0)  # the next frame at t = 0.2 s
    assert ref is stage._history[0][1]  # frame 0, exactly 0.2 s older
    stage.process(Frame(6, -1.0, scene_frame(6).image_bgr))  # time went backwards
    assert len(stage._history) == 1


def test_binary_detections_are_held_then_dropped():
    stage = create_stage({"kind": "flow", "persistence_s": 0.5})
    hit = np.zeros((144, 256), np.float32)
    hit[60:65, 100:113] = 1.0
    frame = _sky_with_box(100.0, 0.0)
    stage._trace, stage._trace_t_s = hit, 0.0
    del frame
    held = stage._persist(np.zeros_like(hit), 0.4, 0.4, (0.0, 0.0))
    assert held[60:65, 100:113].min() == 1.0  # still full weight after 0.4 s
    dropped = stage._persist(np.zeros_like(hit), 0.9, 0.5, (0.0, 0.0))
    assert not dropped.any()


def _box_run(cfg: dict, xs: list[float]) -> list[np.ndarray]:
    """The evidence of every frame (15 Hz) of the sharp box at columns ``xs`` on a still sky."""
    stage = create_stage({"kind": "flow", **cfg})
    images: dict[float, np.ndarray] = {}  # a still box repeats its frame
    out = []
    for i, x in enumerate(xs):
        if x not in images:
            images[x] = _sky_with_box(x, 0.0)
        out.append(stage.process(Frame(i, 100.0 + i / 15.0, images[x])))
    return out


BOX_ROWS = slice(58, 67)


def test_an_object_is_held_as_long_as_it_was_tracked():
    # moving at 7.5 px/s, then still: its flow residual ends about a baseline (1 s) after it
    # stopped, so it was tracked for (moving time + about 1 s)
    long_xs = [100.0 + 0.5 * i for i in range(60)] + [129.5] * 150  # 4 s moving, 10 s still
    short_xs = [100.0 + 0.5 * i for i in range(8)] + [103.5] * 60  # 0.5 s moving, 4 s still
    long_box = BOX_ROWS, slice(128, 144)
    short_box = BOX_ROWS, slice(102, 118)
    held = _box_run({"object_hold_s": 10.0}, long_xs)
    pixels = _box_run({"object_hold_s": 0.0}, long_xs[:121])
    brief = _box_run({"object_hold_s": 10.0}, short_xs)
    at_4_s = 60 + 60  # 4 s after the long run stopped
    assert held[59][long_box].mean() > 0.5  # moving: seen
    assert pixels[at_4_s][long_box].max() == 0.0  # the pixel trace has faded (1.5 s)
    assert held[at_4_s][long_box].mean() > 0.5  # tracked about 5 s: still held, whole
    outside = held[at_4_s].copy()
    outside[50:77, 118:154] = 0.0  # the box and its blob (the gate reaches a few px beyond)
    assert not outside.any()
    assert held[-1][long_box].max() == 0.0  # 10 s after it stopped: dropped
    assert brief[7][short_box].mean() > 0.5
    assert brief[-1][short_box].max() == 0.0  # tracked about 1.5 s: dropped 4 s after


def test_a_moving_target_is_its_blob():
    # 2 s at 15 px/s: the evidence is the box's blob where the box is now, nothing elsewhere
    xs = [100.0 + 1.0 * i for i in range(30)]
    left = int(xs[-1])  # the box spans columns left .. left + 13
    objects = _box_run({"object_hold_s": 10.0}, xs)[-1]
    assert objects[60:65, left:left + 13].min() == 1.0
    outside = objects.copy()
    outside[52:73, left - 8:left + 21] = 0.0
    assert not outside.any()


def test_a_blob_too_large_to_be_an_object_keeps_its_pixel_detections():
    xs = [100.0 + 1.0 * i for i in range(30)]
    as_pixels = _box_run({"object_hold_s": 10.0, "object_max_share": 0.001}, xs)[-1]
    np.testing.assert_array_equal(as_pixels, _box_run({"object_hold_s": 0.0}, xs)[-1])
