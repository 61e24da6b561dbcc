"""The compiled internals give the reference numbers: the population eigenvalue, the dominant-root
cubic, the population loop and step() against the paper's update written out in numpy at extreme
gains and evidence."""

from __future__ import annotations

import numpy as np
import pytest

from companion.dynamics import (
    NeuralPopulation,
    dominant_tangent_eigenvalue,
    step,
    tangent_eigenvalues_dense,
)
from companion.geometry import pinhole_rays
from companion.kernels import dominant_cubic_root


@pytest.mark.parametrize("share", [0.0, 0.03, 0.3, 0.6, 1.0])
def test_population_eigenvalue_equals_the_pure_function_for_any_evidence_share(share) -> None:
    rng = np.random.default_rng(int(100 * share))
    P = pinhole_rays(24, 10, 115.0)
    k = P.shape[1]
    u = rng.exponential(2.0, k) * (rng.random(k) < share)
    pop = NeuralPopulation(P, 5.0 / k, 4.0, 0.1)
    for _ in range(3):
        pop.advance(u, substeps=15)
        ref = dominant_tangent_eigenvalue(pop.state, u, P, 5.0 / k, 4.0)
        assert pop.dominant_tangent_eigenvalue() == pytest.approx(ref, abs=1e-12)


def test_population_eigenvalue_matches_a_dense_solve_on_sparse_evidence() -> None:
    rng = np.random.default_rng(4)
    P = pinhole_rays(8, 3, 100.0)
    k = P.shape[1]
    u = np.zeros(k)
    u[[2, 3, 5, 18, 19]] = rng.uniform(1.0, 3.0, 5)
    pop = NeuralPopulation(P, 6.0 / k, 6.0, 0.2)
    pop.reset(rng.dirichlet(np.ones(k)))
    pop.advance(u, substeps=3)
    dense = tangent_eigenvalues_dense(pop.state, u, P, 6.0 / k, 6.0)
    ref = dense[np.argmax(dense.real)]
    lam = pop.dominant_tangent_eigenvalue()
    assert lam.real == pytest.approx(ref.real, abs=1e-10)
    assert abs(lam.imag) == pytest.approx(abs(ref.imag), abs=1e-10)


def test_dominant_cubic_root_is_the_largest_real_part_eigenvalue() -> None:
    rng = np.random.default_rng(12)
    cases = [rng.standard_normal((3, 3)) * 10.0 ** rng.uniform(-3, 3) for _ in range(400)]
    cases += [np.diag([1.0, 1.0, 2.0]), np.eye(3) * 4.0, np.zeros((3, 3))]
    cases += [np.array([[0.0, -1, 0], [1, 0, 0], [0, 0, -0.5]])]  # dominant = complex pair
    complex_seen = False
    for M in cases:
        m = M.tolist()
        tr = m[0][0] + m[1][1] + m[2][2]
        c2 = sum(m[i][i] * m[j][j] - m[i][j] * m[j][i] for i, j in ((0, 1), (0, 2), (1, 2)))
        det = (
            m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1])
            - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
            + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0])
        )
        lam = dominant_cubic_root(tr, c2, det)
        ref = np.linalg.eigvals(M)
        best = ref[np.argmax(ref.real)]
        scale = 1.0 + np.abs(ref).max()
        assert lam.real == pytest.approx(best.real, abs=1e-7 * scale)
        assert lam.imag == pytest.approx(abs(best.imag), abs=1e-6 * scale)
        complex_seen |= abs(best.imag) > 1e-3 * scale
    assert complex_seen


@pytest.mark.parametrize(
    ("a", "dt", "u_scale"),
    [
        (1e-3, 1e-3, 1.0),  # tiny gain: -ln(gain) is large in the exp argument
        (10.0, 1.0 - 1e-9, 1.0),  # huge gain: the unnormalised carry is renormalised
        (0.5, 0.1, 255.0),  # raw 0-255 evidence: exp overflows, S -> 0
    ],
)
@pytest.mark.parametrize("share", [0.1, 1.0])
def test_step_and_population_equal_the_papers_update_at_extreme_gains(
    a, dt, u_scale, share
) -> None:
    rng = np.random.default_rng(7)
    P = pinhole_rays(16, 6, 120.0)
    k = P.shape[1]
    u = u_scale * rng.random(k) * (rng.random(k) < share)
    pop = NeuralPopulation(P, a, 3.0, dt, substeps=40)
    n = np.full(k, 1.0 / k)
    ref = n.copy()
    W = (P * u).T @ (P * u)
    with np.errstate(over="raise", invalid="raise", divide="raise"):
        for _ in range(40):
            n = step(n, u, P, a, 3.0, dt)
        m = pop.advance(u)
    with np.errstate(over="ignore"):  # exp -> inf: S = 0, the correct limit
        for _ in range(40):
            ref = (1.0 - dt) * ref + dt * a / (1.0 + np.exp(-3.0 * (W @ ref)))
            ref /= ref.sum()
    np.testing.assert_allclose(n, ref, rtol=1e-9, atol=1e-14)
    np.testing.assert_allclose(m, ref, rtol=1e-9, atol=1e-14)
    assert m.sum() == pytest.approx(1.0, abs=1e-12)
