"""The layouts are what the docs say they are."""

from __future__ import annotations

import numpy as np
import pytest

from companion.errors import ConfigError
from companion.research.arena.layouts import LAYOUT_NAMES, get_layout


def _same_set(a: np.ndarray, b: np.ndarray) -> bool:
    return bool(np.allclose(np.sort_complex(a @ [1, 1j]), np.sort_complex(b @ [1, 1j])))


def test_sym2_is_mirror_symmetric_about_the_start_heading() -> None:
    g = get_layout("sym2").goals_m
    assert _same_set(g, g * [1.0, -1.0])


def test_sym3_is_invariant_under_120_degree_rotation_about_the_start() -> None:
    g = get_layout("sym3").goals_m
    c, s = np.cos(2 * np.pi / 3), np.sin(2 * np.pi / 3)
    rot = np.array([[c, -s], [s, c]])
    assert _same_set(g, g @ rot.T)
    np.testing.assert_allclose(np.linalg.norm(g, axis=1), 5.0)


def test_asym3_order_upper_lower_third_near_lower() -> None:
    g = get_layout("asym3").goals_m
    upper, lower, third = g
    assert upper[1] > 0 > lower[1]
    np.testing.assert_allclose(upper * [1, -1], lower)
    assert np.linalg.norm(third - lower) < np.linalg.norm(third - upper)
    assert np.linalg.norm(third) > np.linalg.norm(lower)  # farther from the start
    assert get_layout("asym3").lower_group == (1, 2)


def test_unknown_layout_lists_the_allowed_ones() -> None:
    with pytest.raises(ConfigError, match="allowed: " + ", ".join(LAYOUT_NAMES)):
        get_layout("sym4")
