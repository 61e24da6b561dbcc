"""The full model: simplex invariance, symmetry, consistency of step and vector field, errors."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from companion.dynamics import (
    NeuralPopulation,
    dominant_tangent_eigenvalue,
    paper_sigmoid_derivative,
    sigmoid,
    sigmoid_derivative,
    step,
    vector_field,
)
from companion.errors import InputError
from companion.geometry import equiangular_rays, pinhole_rays


def _unit_columns(rng: np.random.Generator, d: int, k: int) -> np.ndarray:
    P = rng.standard_normal((d, k))
    return P / np.linalg.norm(P, axis=0)


evidence_values = st.floats(min_value=0.0, max_value=1e3, allow_nan=False, allow_infinity=False)


@settings(max_examples=60, deadline=None)
@given(
    k=st.integers(1, 40),
    seed=st.integers(0, 2**32 - 1),
    a=st.floats(1e-3, 10.0),
    alpha=st.floats(0.1, 50.0),
    dt=st.floats(1e-3, 1.0),
    data=st.data(),
)
def test_state_stays_on_simplex_for_any_nonnegative_evidence(k, seed, a, alpha, dt, data) -> None:
    u = data.draw(arrays(np.float64, k, elements=evidence_values))
    rng = np.random.default_rng(seed)
    P = _unit_columns(rng, 3, k)
    n = rng.dirichlet(np.ones(k))
    for _ in range(20):
        n = step(n, u, P, a, alpha, dt)
        assert np.all(np.isfinite(n)) and n.min() >= 0.0
        assert n.sum() == pytest.approx(1.0, abs=1e-12)
    pop = NeuralPopulation(P, a, alpha, dt, substeps=7)
    m = pop.advance(u)
    assert np.all(np.isfinite(m)) and m.min() >= 0.0 and m.sum() == pytest.approx(1.0, abs=1e-12)


@settings(max_examples=40, deadline=None)
@given(
    cols=st.integers(1, 12),
    rows=st.integers(1, 5),
    hfov=st.floats(20.0, 170.0),
    alpha=st.floats(0.5, 20.0),
    equiangular=st.booleans(),
    data=st.data(),
)
def test_mirror_symmetric_evidence_gives_mirror_symmetric_state(
    cols, rows, hfov, alpha, equiangular, data
) -> None:
    half = data.draw(arrays(np.float64, (rows, (cols + 1) // 2), elements=st.floats(0.0, 5.0)))
    grid = np.concatenate(
        [half, half[:, : cols // 2][:, ::-1]], axis=1
    )  # grid[:, c] == grid[:, -1-c]
    assert grid.shape == (rows, cols)
    P = (equiangular_rays if equiangular else pinhole_rays)(cols, rows, hfov, vfov_deg=60.0)
    a = 2.0 / (rows * cols)
    pop = NeuralPopulation(P, a, alpha, 0.2)
    # One step maps a mirror-symmetric state to a mirror-symmetric state (to rounding) ...
    n1 = pop.advance(grid, substeps=1).reshape(rows, cols)
    np.testing.assert_allclose(n1, n1[:, ::-1], rtol=1e-12, atol=1e-15)
    # ... and many steps keep it symmetric as long as the symmetric state they pass through is
    # stable (once it is not, rounding-level asymmetry grows like exp(lambda t): that is the
    # decision, and the decided state it ends in is stable again, so the check stops there).
    for _ in range(49):
        n = pop.advance(grid, substeps=1)
        if dominant_tangent_eigenvalue(n, grid.ravel(), P, a, alpha).real >= 0.0:
            break
        n = n.reshape(rows, cols)
        np.testing.assert_allclose(n, n[:, ::-1], rtol=1e-9, atol=1e-15)


@settings(max_examples=30, deadline=None)
@given(k=st.integers(2, 30), seed=st.integers(0, 2**32 - 1), alpha=st.floats(0.5, 10.0))
def test_step_converges_to_vector_field_as_dt_goes_to_zero(k, seed, alpha) -> None:
    rng = np.random.default_rng(seed)
    P = _unit_columns(rng, 3, k)
    u = rng.exponential(1.0, k)
    n = rng.dirichlet(np.ones(k))
    a = 3.0 / k
    F = vector_field(n, u, P, a, alpha)
    errs = [np.abs((step(n, u, P, a, alpha, dt) - n) / dt - F).max() for dt in (1e-2, 1e-3, 1e-4)]
    scale = max(np.abs(F).max(), a)
    assert errs[2] < 1e-3 * scale + 1e-12
    assert errs[2] < 0.2 * errs[0] + 1e-12  # first order: error shrinks with dt


def test_vector_field_is_tangent_and_scales_with_a_so_fixed_points_do_not_depend_on_a() -> None:
    rng = np.random.default_rng(7)
    k = 25
    P = _unit_columns(rng, 3, k)
    u = rng.exponential(1.0, k)
    n = rng.dirichlet(np.ones(k))
    F1 = vector_field(n, u, P, 1.0, 4.0)
    assert F1.sum() == pytest.approx(0.0, abs=1e-12)
    for a in (0.01, 0.3, 7.0):
        np.testing.assert_allclose(vector_field(n, u, P, a, 4.0), a * F1, rtol=1e-10, atol=1e-14)


def test_sigmoid_is_safe_and_its_derivative_matches_finite_differences() -> None:
    x = np.array([-1e6, -800.0, -3.0, -0.2, 0.0, 0.4, 2.5, 800.0, 1e6])
    with np.errstate(over="raise", invalid="raise", divide="raise"):
        s = sigmoid(x, 2.0, 6.0)
        ds = sigmoid_derivative(x, 2.0, 6.0)
    assert s[0] == pytest.approx(0.0, abs=1e-300) and s[-1] == 2.0 and s[4] == 1.0
    h = 1e-6
    xm = x[2:7]
    fd = (sigmoid(xm + h, 2.0, 6.0) - sigmoid(xm - h, 2.0, 6.0)) / (2 * h)
    np.testing.assert_allclose(ds[2:7], fd, rtol=1e-6, atol=1e-9)
    sm = sigmoid(xm, 2.0, 6.0)
    np.testing.assert_allclose(ds[2:7], 6.0 * sm * (1 - sm / 2.0), rtol=1e-8)
    # the paper's printed derivative is not the derivative of S (4x too large at 0)
    assert paper_sigmoid_derivative(0.0, 2.0, 6.0) == pytest.approx(
        4 * sigmoid_derivative(0.0, 2.0, 6.0)
    )
    assert not np.allclose(paper_sigmoid_derivative(xm, 2.0, 6.0), fd, rtol=0.1)


def test_population_advance_equals_repeated_step() -> None:
    rng = np.random.default_rng(11)
    P = pinhole_rays(16, 9, 100.0)
    k = P.shape[1]
    for dt in (0.05, 1.0):
        pop = NeuralPopulation(P, 5.0 / k, 3.0, dt, substeps=4)
        n = np.full(k, 1.0 / k)
        for _ in range(5):
            u = rng.exponential(2.0, k) * (rng.random(k) < 0.3)
            for _ in range(4):
                n = step(n, u, P, 5.0 / k, 3.0, dt)
            np.testing.assert_allclose(pop.advance(u), n, rtol=1e-10, atol=1e-15)


def test_population_state_is_read_only_and_reset_works() -> None:
    P = pinhole_rays(4, 2, 90.0)
    pop = NeuralPopulation(P, 0.5, 2.0, 0.1)
    np.testing.assert_allclose(pop.state, 1 / 8)
    with pytest.raises(ValueError):
        pop.state[0] = 1.0
    pop.advance(np.arange(8.0), substeps=30)
    assert not np.allclose(pop.state, 1 / 8)
    pop.reset()
    np.testing.assert_allclose(pop.state, 1 / 8)
    n0 = np.eye(8)[3]
    pop.reset(n0)
    np.testing.assert_allclose(pop.state, n0)
    with pytest.raises(InputError, match="simplex"):
        pop.reset(np.ones(8))


def test_noise_is_seeded_and_keeps_the_state_on_the_simplex() -> None:
    P = pinhole_rays(8, 1, 110.0)
    runs = []
    for _ in range(2):
        pop = NeuralPopulation(
            P, 1.0, 4.0, 0.1, substeps=5, noise_sigma=0.05, rng=np.random.default_rng(5)
        )
        for _ in range(50):
            n = pop.advance(np.ones(8))
            assert n.min() >= 0.0 and n.sum() == pytest.approx(1.0, abs=1e-12)
        runs.append(pop.state.copy())
    np.testing.assert_array_equal(runs[0], runs[1])
    assert not np.allclose(runs[0], 1 / 8)  # noise moved it
    with pytest.raises(InputError, match="Generator"):
        NeuralPopulation(P, 1.0, 4.0, 0.1, noise_sigma=0.1)


def test_zero_evidence_relaxes_to_uniform_and_k1_works() -> None:
    P = pinhole_rays(6, 4, 90.0)
    pop = NeuralPopulation(P, 0.2, 5.0, 0.5)
    pop.reset(np.eye(24)[0])
    n = pop.advance(np.zeros(24), substeps=200)
    np.testing.assert_allclose(n, 1 / 24, rtol=1e-9)
    one = np.array([[1.0], [0.0], [0.0]])
    assert step(np.array([1.0]), np.array([3.0]), one, 1.0, 6.0, 0.1).tolist() == [1.0]
    assert NeuralPopulation(one, 1.0, 6.0, 0.1).advance(np.zeros(1)).tolist() == [1.0]


def test_huge_evidence_does_not_overflow() -> None:
    P = pinhole_rays(8, 1, 170.0)
    u = np.full(8, 255.0)
    with np.errstate(over="raise", invalid="raise", divide="raise"):
        n = step(np.full(8, 1 / 8), u, P, 1.0, 50.0, 0.1)
        m = NeuralPopulation(P, 1.0, 50.0, 0.1).advance(u, 5)
    assert np.all(np.isfinite(n)) and np.all(np.isfinite(m))


@pytest.mark.parametrize(
    ("u", "match"),
    [
        (np.array([1.0, np.nan, 0.0]), "NaN"),
        (np.array([1.0, np.inf, 0.0]), "inf"),
        (np.array([1.0, -0.5, 0.0]), "negative"),
        (np.ones(4), "shape"),
    ],
)
def test_bad_evidence_is_a_clear_error(u, match) -> None:
    P = pinhole_rays(3, 1, 90.0)
    n = np.full(3, 1 / 3)
    for call in (
        lambda: step(n, u, P, 1.0, 2.0, 0.1),
        lambda: vector_field(n, u, P, 1.0, 2.0),
        lambda: NeuralPopulation(P, 1.0, 2.0, 0.1).advance(u),
    ):
        with pytest.raises(InputError, match=match) as info:
            call()
        assert ">= 0" in str(info.value) or "shape" in str(info.value)


def test_bad_parameters_are_clear_errors() -> None:
    P = pinhole_rays(3, 1, 90.0)
    n, u = np.full(3, 1 / 3), np.ones(3)
    with pytest.raises(InputError, match="dt"):
        step(n, u, P, 1.0, 2.0, 1.5)
    with pytest.raises(InputError, match="alpha"):
        step(n, u, P, 1.0, -2.0, 0.1)
    with pytest.raises(InputError, match=">= 0"):
        step(np.array([1.5, -0.5, 0.0]), u, P, 1.0, 2.0, 0.1)
    with pytest.raises(InputError, match="substeps"):
        NeuralPopulation(P, 1.0, 2.0, 0.1, substeps=0)
    with pytest.raises(InputError, match=r"\(d, k\)"):
        step(n, u, P.ravel(), 1.0, 2.0, 0.1)


@pytest.mark.parametrize("dt", [0.05, 0.5, 1.0])
@pytest.mark.parametrize("share", [0.0, 0.1, 0.45, 0.9, 1.0])
def test_population_equals_repeated_step_for_any_evidence_share(dt, share) -> None:
    rng = np.random.default_rng(int(share * 100) + int(dt * 10))
    P = pinhole_rays(20, 6, 110.0)
    k = P.shape[1]
    pop = NeuralPopulation(P, 6.0 / k, 5.0, dt, substeps=6)
    n = np.full(k, 1.0 / k)
    for _ in range(4):
        u = rng.exponential(2.0, k) * (rng.random(k) < share)
        for _ in range(6):
            n = step(n, u, P, 6.0 / k, 5.0, dt)
        np.testing.assert_allclose(pop.advance(u), n, rtol=1e-10, atol=1e-15)


@settings(max_examples=60, deadline=None)
@given(
    K=st.integers(1, 5),
    alpha=st.floats(0.5, 20.0),
    dt=st.floats(0.01, 1.0),
    noisy=st.booleans(),
    data=st.data(),
)
def test_coarse_step_is_the_papers_update(K, alpha, dt, noisy, data) -> None:
    from companion.dynamics import CoarseModel, coarse_step

    rng = np.random.default_rng(data.draw(st.integers(0, 2**32 - 1)))
    angles = rng.uniform(-np.pi, np.pi, K)
    P_bar = np.stack([np.cos(angles), np.sin(angles)])
    C = rng.uniform(0.5, 2.0, K)
    n = rng.dirichlet(np.ones(K))
    noise = 0.01 * rng.standard_normal(K) if noisy else None
    # the Methods' update written out: (1 - dt) n + dt C S(P^T P n) [+ noise, clipped], normalised
    expected = (1.0 - dt) * n + dt * C * sigmoid(P_bar.T @ P_bar @ n, 2.0, alpha)
    if noise is not None:
        expected = np.maximum(expected + noise, 0.0)
    expected = expected / expected.sum()
    for got in (coarse_step(n, P_bar, C, 2.0, alpha, dt, noise),
                CoarseModel(C, 2.0, alpha, dt).step(n, P_bar, noise)):
        np.testing.assert_allclose(got, expected, rtol=1e-12, atol=1e-15)


def test_coarse_model_checks_its_constants_once_and_shapes_every_step() -> None:
    from companion.dynamics import CoarseModel

    with pytest.raises(InputError, match="cluster weights"):
        CoarseModel(np.array([1.0, -1.0]), 2.0, 6.0, 0.1)
    with pytest.raises(InputError, match="dt"):
        CoarseModel(np.ones(2), 2.0, 6.0, 1.5)
    model = CoarseModel(np.ones(2), 2.0, 6.0, 0.1)
    with pytest.raises(InputError, match="shape"):
        model.step(np.full(3, 1 / 3), np.eye(2))
