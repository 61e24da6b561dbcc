"""HSV stage behaviour: wrap-around hue bands, S/V floors, soft output, morphology."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from pydantic import ValidationError

from companion.evidence import HsvConfig, create_stage
from companion.evidence.hsv import hue_membership
from companion.types import Frame


def _hsv_image(hue_deg: float, s: float = 1.0, v: float = 1.0, size=(8, 8)) -> np.ndarray:
    hsv = np.zeros((*size, 3), np.uint8)
    hsv[..., 0] = int(round(hue_deg * 256 / 360)) % 256
    hsv[..., 1] = int(round(s * 255))
    hsv[..., 2] = int(round(v * 255))
    return cv2.cvtColor(hsv, cv2.COLOR_HSV2BGR_FULL)


def _evidence(cfg: dict, image: np.ndarray) -> np.ndarray:
    return create_stage({"kind": "hsv", **cfg}).process(Frame(0, 0.0, image))


@pytest.mark.parametrize(
    ("hue_deg", "inside"), [(345, True), (359, True), (0, True), (15, True), (30, False),
                            (180, False), (320, False)]
)
def test_red_band_wraps_through_zero(hue_deg, inside):
    out = _evidence({"hue_ranges_deg": [[340, 20]]}, _hsv_image(hue_deg))
    assert out.min() == out.max() == (1.0 if inside else 0.0)


def test_several_bands_are_ored():
    cfg = {"hue_ranges_deg": [[0, 10], [200, 220]]}
    assert _evidence(cfg, _hsv_image(5)).max() == 1.0
    assert _evidence(cfg, _hsv_image(210)).max() == 1.0
    assert _evidence(cfg, _hsv_image(100)).max() == 0.0


def test_saturation_and_value_floors():
    cfg = {"hue_ranges_deg": [[90, 150]], "saturation_min": 0.5, "value_min": 0.3}
    assert _evidence(cfg, _hsv_image(120, s=0.9, v=0.9)).max() == 1.0
    assert _evidence(cfg, _hsv_image(120, s=0.3, v=0.9)).max() == 0.0  # washed out
    assert _evidence(cfg, _hsv_image(120, s=0.9, v=0.1)).max() == 0.0  # too dark
    assert _evidence(cfg, np.full((8, 8, 3), 128, np.uint8)).max() == 0.0  # grey


def test_soft_output_ramps_outside_the_band_edge():
    cfg = {"hue_ranges_deg": [[90, 150]], "output": "soft", "soft_hue_deg": 20}
    inside = _evidence(cfg, _hsv_image(120)).mean()
    edge = _evidence(cfg, _hsv_image(160)).mean()  # 10 deg past the edge: about half
    outside = _evidence(cfg, _hsv_image(200)).mean()
    assert inside == pytest.approx(1.0)
    assert 0.3 < edge < 0.7
    assert outside == 0.0


def test_hue_membership_is_symmetric_around_a_wrapped_band():
    h = np.array([330.0, 350.0, 10.0, 30.0])
    m = hue_membership(h, ((340.0, 20.0),), soft_deg=20.0)
    np.testing.assert_allclose(m, [0.5, 1.0, 1.0, 0.5])


def test_opening_removes_specks_and_closing_fills_holes():
    image = np.full((40, 40, 3), 128, np.uint8)
    green = _hsv_image(120, size=(1, 1))[0, 0]
    image[5, 5] = green  # a single-pixel speck
    image[15:35, 15:35] = green
    image[25, 25] = (128, 128, 128)  # a one-pixel hole in the blob
    plain = _evidence({}, image)
    assert plain[5, 5] == 1.0 and plain[25, 25] == 0.0
    opened = _evidence({"open_px": 3}, image)
    assert opened[5, 5] == 0.0 and opened[20, 20] == 1.0
    closed = _evidence({"close_px": 3}, image)
    assert closed[25, 25] == 1.0


def test_bad_config_is_rejected_with_the_rule():
    with pytest.raises(ValidationError, match=r"\[0, 360\]"):
        HsvConfig(hue_ranges_deg=((400.0, 20.0),))
    with pytest.raises(ValidationError):
        HsvConfig(hue_ranges_deg=())


@settings(max_examples=25, deadline=None)
@given(
    image=arrays(np.uint8, (6, 9, 3)),
    lo=st.floats(0, 360), hi=st.floats(0, 360), soft=st.booleans(),
)
def test_output_always_in_unit_interval(image, lo, hi, soft):
    out = _evidence(
        {"hue_ranges_deg": [[lo, hi]], "output": "soft" if soft else "binary"}, image
    )
    assert out.shape == (6, 9) and out.dtype == np.float32
    assert np.isfinite(out).all() and out.min() >= 0.0 and out.max() <= 1.0
