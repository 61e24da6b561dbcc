"""Decision modes: the O(k) tangent eigenvalue against dense solves; the coarse model."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.dynamics import (
    coarse_dominant_tangent_eigenvalue,
    coarse_step,
    coarse_tangent_jacobian,
    coarse_vector_field,
    dominant_tangent_eigenvalue,
    full_jacobian_dense,
    paper_lambda1,
    paper_sigmoid_derivative,
    sigmoid,
    step,
    tangent_eigenvalues_dense,
    tangent_jacobian_dense,
    vector_field,
)
from companion.errors import InputError
from companion.geometry import pinhole_rays


def _case(seed: int, k: int, d: int):
    rng = np.random.default_rng(seed)
    P = rng.standard_normal((d, k))
    P /= np.linalg.norm(P, axis=0)
    u = rng.exponential(1.5, k) * (rng.random(k) < 0.7)
    n = rng.dirichlet(np.full(k, 0.5))
    a = float(rng.uniform(0.05, 3.0))
    alpha = float(rng.uniform(0.5, 12.0))
    return n, u, P, a, alpha


def _dominant(eigs: np.ndarray) -> complex:
    return complex(eigs[np.argmax(eigs.real)])


@settings(max_examples=80, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), k=st.integers(1, 14), d=st.integers(1, 3))
def test_low_rank_eigenvalue_matches_dense_finite_difference_solve(seed, k, d) -> None:
    n, u, P, a, alpha = _case(seed, k, d)
    lam = dominant_tangent_eigenvalue(n, u, P, a, alpha)
    if k == 1:
        assert lam.real == -math.inf
        return
    dense = tangent_eigenvalues_dense(n, u, P, a, alpha, method="fd")
    ref = _dominant(dense)
    scale = 1.0 + float(np.abs(dense).max())
    assert lam.real == pytest.approx(ref.real, abs=1e-5 * scale)
    assert abs(lam.imag) == pytest.approx(abs(ref.imag), abs=1e-4 * scale)


def test_analytic_jacobian_matches_finite_differences() -> None:
    n, u, P, a, alpha = _case(2, 9, 3)
    Je = full_jacobian_dense(n, u, P, a, alpha)
    Jf = full_jacobian_dense(n, u, P, a, alpha, method="fd")
    np.testing.assert_allclose(Je, Jf, atol=1e-7)
    # 1^T is a left eigenvector (transverse mode) with eigenvalue -(1^T f)
    f = -n + sigmoid(Jf @ np.zeros(9) + _wn(n, u, P), a, alpha)
    np.testing.assert_allclose(np.ones(9) @ Je, -f.sum() * np.ones(9), atol=1e-12)


def _wn(n, u, P):
    return u * (P.T @ (P @ (u * n)))


def test_complex_tangent_pairs_occur_and_are_found_exactly() -> None:
    found = 0
    for seed in range(400):
        n, u, P, a, alpha = _case(seed, 8, 3)
        dense = tangent_eigenvalues_dense(n, u, P, a, alpha)
        ref = _dominant(dense)
        if abs(ref.imag) < 1e-6:
            continue
        found += 1
        lam = dominant_tangent_eigenvalue(n, u, P, a, alpha)
        assert lam == pytest.approx(ref if ref.imag > 0 else ref.conjugate(), abs=1e-9)
        assert lam.imag > 0  # convention: the member of the pair with positive imaginary part
    assert found > 0


def test_paper_lambda1_is_the_untrimmed_eigenvalue_with_the_printed_derivative() -> None:
    for seed in range(30):
        n, u, P, a, alpha = _case(seed, 10, 3)
        z = _wn(n, u, P)
        s = sigmoid(z, a, alpha)
        k = n.size
        W = (P * u).T @ (P * u)
        Df = -np.eye(k) + paper_sigmoid_derivative(z, a, alpha)[:, None] * W
        f = -n + s
        J = (np.eye(k) - np.outer(n, np.ones(k))) @ Df - f.sum() * np.eye(k)
        ref = _dominant(np.linalg.eigvals(J))
        assert paper_lambda1(n, u, P, a, alpha).real == pytest.approx(ref.real, abs=1e-9)


def test_transverse_mode_dominates_the_untrimmed_spectrum_at_a_symmetric_state() -> None:
    """Two symmetric blobs: the transverse eigenvalue is exactly 1 above the bulk of the tangent
    spectrum, so it hides the decision mode; for small a (sum S < 1) it is even positive while
    every decision mode is stable."""
    P = pinhole_rays(64, 1, 110.0)
    u = np.zeros(64)
    u[8:14] = u[50:56] = 1.0
    k = 64
    alpha = 4.2
    for a in (8.0 / k, 1.0 / k):
        n = np.full(k, 1 / k)
        for _ in range(2000):
            n = step(n, u, P, a, alpha, 0.5)
        assert np.abs(vector_field(n, u, P, a, alpha)).max() < 1e-9 * a  # at equilibrium
        lam_t = dominant_tangent_eigenvalue(n, u, P, a, alpha)
        transverse = 1.0 - sigmoid(_wn(n, u, P), a, alpha).sum()
        assert lam_t.real < 0.0
        assert lam_t.real < transverse <= paper_lambda1(n, u, P, a, alpha).real + 1e-12
    assert transverse > 0.0  # a = 1/k: the paper's lambda_1 says "unstable", wrongly


def test_eigenvalue_rejects_states_off_the_simplex() -> None:
    n, u, P, a, alpha = _case(0, 6, 3)
    with pytest.raises(InputError, match="simplex"):
        dominant_tangent_eigenvalue(2 * n, u, P, a, alpha)
    with pytest.raises(InputError, match="simplex"):
        tangent_jacobian_dense(2 * n, u, P, a, alpha)


def test_eigenvalues_scale_with_a() -> None:
    n, u, P, _, alpha = _case(5, 12, 3)
    l1 = dominant_tangent_eigenvalue(n, u, P, 1.0, alpha)
    for a in (0.1, 4.0):
        assert dominant_tangent_eigenvalue(n, u, P, a, alpha) == pytest.approx(a * l1, rel=1e-9)


# ------------------------------------------------------------------------------ coarse model


def _two_targets(theta_deg: float) -> np.ndarray:
    h = math.radians(theta_deg) / 2
    return np.array([[math.cos(h), math.cos(h)], [math.sin(h), -math.sin(h)]])


@pytest.mark.parametrize("n1", [0.1, 0.5, 0.83])
def test_coarse_two_option_model_matches_the_papers_scalar_ode(n1) -> None:
    a, alpha, theta = 0.8, 6.0, 100.0
    C = np.array([1.0, 1.3])
    c12 = math.cos(math.radians(theta))
    F = coarse_vector_field(np.array([n1, 1 - n1]), _two_targets(theta), C, a, alpha)
    S = lambda x: a / (1 + math.exp(-alpha * x))  # noqa: E731
    rhs = C[0] * (1 - n1) * S((1 - c12) * n1 + c12) - C[1] * n1 * S((c12 - 1) * n1 + 1)
    assert F[0] == pytest.approx(rhs, rel=1e-12)
    assert F.sum() == pytest.approx(0.0, abs=1e-14)


def test_coarse_step_is_euler_of_the_vector_field_and_stays_on_simplex() -> None:
    rng = np.random.default_rng(1)
    P_bar = np.array([[1.0, 0.0, -0.6], [0.0, 1.0, 0.8]])
    C = np.ones(3)
    n = np.array([0.2, 0.5, 0.3])
    F = coarse_vector_field(n, P_bar, C, 2.0, 6.0)
    for dt in (1e-3, 1e-5):
        approx = (coarse_step(n, P_bar, C, 2.0, 6.0, dt) - n) / dt
        np.testing.assert_allclose(approx, F, atol=50 * dt)
    m = n
    for _ in range(200):
        m = coarse_step(m, P_bar, C, 2.0, 6.0, 0.1, noise=0.01 * rng.standard_normal(3))
        assert m.min() >= 0.0 and m.sum() == pytest.approx(1.0)
    with pytest.raises(InputError, match="noise"):
        coarse_step(n, P_bar, C, 2.0, 6.0, 0.1, noise=np.zeros(2))
    with pytest.raises(InputError, match="C must"):
        coarse_step(n, P_bar, np.ones(2), 2.0, 6.0, 0.1)


def test_coarse_eigenvalue_matches_finite_differences_and_changes_sign_across_the_pitchfork() -> (
    None
):
    C = np.ones(2)
    n = np.array([0.5, 0.5])
    a, alpha = 0.8, 6.0
    lam = [
        coarse_dominant_tangent_eigenvalue(n, _two_targets(t), C, a, alpha).real for t in (110, 140)
    ]
    assert lam[0] < 0.0 < lam[1]
    # finite differences of the scalar ODE in n1
    P_bar = _two_targets(130.0)
    h = 1e-6
    g = lambda x: coarse_vector_field(np.array([x, 1 - x]), P_bar, C, a, alpha)[0]  # noqa: E731
    fd = (g(0.5 + h) - g(0.5 - h)) / (2 * h)
    J = coarse_tangent_jacobian(n, P_bar, C, a, alpha)
    assert J.shape == (1, 1) and J[0, 0] == pytest.approx(fd, rel=1e-6)


def test_closed_form_small_eigenvalues_match_numpy() -> None:
    from companion.dynamics import _small_eigvals

    rng = np.random.default_rng(9)
    cases = [
        rng.standard_normal((d, d)) * 10.0 ** rng.uniform(-3, 3)
        for d in (1, 2, 3)
        for _ in range(300)
    ]
    cases += [
        np.diag([1.0, 1.0, 2.0]),
        np.eye(3) * 4.0,
        np.zeros((3, 3)),
        np.array([[0.0, -1, 0], [1, 0, 0], [0, 0, 0.5]]),
    ]
    cases += [rng.standard_normal((4, 4))]
    for M in cases:
        ours = np.sort_complex(_small_eigvals(M))
        ref = np.sort_complex(np.linalg.eigvals(M).astype(complex))
        scale = 1.0 + np.abs(ref).max()
        np.testing.assert_allclose(ours, ref, atol=1e-7 * scale)
