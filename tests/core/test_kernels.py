"""The compiled kernels' own exp: accurate to 2 ulp where it is used, NaN-transparent, clamped."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion import kernels
from companion.dynamics import NeuralPopulation, step
from companion.errors import InputError
from companion.geometry import pinhole_rays


@pytest.mark.parametrize(("lo", "hi"), [(-708.0, 709.0), (-40.0, 40.0), (-1.0, 1.0), (-1e-8, 1e-8)])
def test_exp_is_within_two_ulp_of_the_correctly_rounded_value(lo, hi) -> None:
    x = np.random.default_rng(int(hi)).uniform(lo, hi, 20_000)
    x = np.concatenate([x, [lo, hi, 0.0, -0.0, math.log(2.0), -math.log(2.0) / 2]])
    ours = np.array([kernels.exp(v) for v in x])
    ref = np.exp(x)
    ulp = np.spacing(ref)
    assert np.max(np.abs(ours - ref) / ulp) <= 2.0
    assert kernels.exp(0.0) == 1.0


def test_exp_clamps_outside_the_normal_range_and_passes_nan() -> None:
    assert kernels.exp(1000.0) == pytest.approx(math.exp(709.0), rel=1e-15)
    assert 0.0 < kernels.exp(-1000.0) == pytest.approx(math.exp(-708.0), rel=1e-15)
    assert math.isnan(kernels.exp(math.nan))


def test_kernels_report_bad_values_without_touching_the_state() -> None:
    P = pinhole_rays(8, 4, 90.0)
    k = P.shape[1]
    pop = NeuralPopulation(P, 2.0 / k, 3.0, 0.1, substeps=3)
    pop.advance(np.linspace(0.0, 1.0, k))
    before = pop.state.copy()
    for bad, what in ((math.nan, "NaN"), (math.inf, "inf"), (-1.0, "negative")):
        u = np.ones(k)
        u[5] = bad
        with pytest.raises(InputError, match=what):
            pop.advance(u)
        np.testing.assert_array_equal(pop.state, before)
        with pytest.raises(InputError, match=what):
            step(np.full(k, 1.0 / k), u, P, 2.0 / k, 3.0, 0.1)
    np.testing.assert_allclose(pop.evidence, np.linspace(0.0, 1.0, k))  # the last good evidence
