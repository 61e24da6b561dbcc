"""Two-option bifurcation: analytic numbers, criticality, continuation, Fig. 7, CLI."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from scipy.optimize import minimize_scalar
from typer.testing import CliRunner

from companion.cli import app
from companion.dynamics import coarse_dominant_tangent_eigenvalue
from companion.errors import InputError
from companion.research.bifurcation import (
    continue_two_option,
    critical_angle_deg,
    critical_mu,
    criticality_change_alpha,
    min_critical_angle,
    pitchfork_kind,
    two_option_rhs,
    write_fig7,
)


def test_paper_values_at_alpha_6() -> None:
    assert critical_mu(6.0) == pytest.approx(1.5645, abs=5e-5)
    assert critical_angle_deg(6.0) == pytest.approx(124.4, abs=0.05)
    at, mu = 1.5, critical_mu(6.0)
    assert at * mu * math.tanh(at * (2 - mu)) - at * mu + 1 == pytest.approx(0.0, abs=1e-13)


def test_minimum_critical_angle_over_alpha() -> None:
    best = min_critical_angle()
    assert best.theta_deg == pytest.approx(124.36, abs=0.005)
    assert best.alpha == pytest.approx(5.8696, abs=1e-4)
    assert best.mu == pytest.approx(1.56438, abs=1e-5)
    # independent check: direct numerical minimisation of theta*(alpha)
    res = minimize_scalar(
        critical_angle_deg, bounds=(3.0, 12.0), method="bounded", options={"xatol": 1e-7}
    )
    assert res.x == pytest.approx(best.alpha, abs=1e-3)
    assert res.fun == pytest.approx(best.theta_deg, abs=1e-8)
    assert critical_mu(best.alpha) == pytest.approx(best.mu, abs=1e-9)


@pytest.mark.parametrize("alpha", [2.0, 1.0, 0.0, -3.0, float("nan")])
def test_no_pitchfork_for_alpha_at_most_2(alpha) -> None:
    with pytest.raises(InputError, match="alpha must be > 2"):
        critical_mu(alpha)


def test_coarse_eigenvalue_at_the_undecided_state_crosses_zero_at_mu_star() -> None:
    for alpha in (2.5, 4.0, 6.0, 15.0):
        mu = critical_mu(alpha)
        for a in (0.8, 2.0):  # mu* does not depend on a
            lam = []
            for dm in (-1e-4, 1e-4):
                h = math.acos(1 - (mu + dm)) / 2
                P_bar = np.array([[math.cos(h)] * 2, [math.sin(h), -math.sin(h)]])
                lam.append(
                    coarse_dominant_tangent_eigenvalue(
                        np.array([0.5, 0.5]), P_bar, np.ones(2), a, alpha
                    ).real
                )
            assert lam[0] < 0.0 < lam[1]


def _cubic_sign_numeric(alpha: float) -> float:
    """Sign of the third x-derivative at the pitchfork, by finite differences of the ODE."""
    mu = critical_mu(alpha)
    f = lambda x: 2 * two_option_rhs((1 + x) / 2, mu, 1.0, 1.0, 1.0, alpha)  # noqa: E731
    h = 1e-2
    return (f(2 * h) - 2 * f(h) + 2 * f(-h) - f(-2 * h)) / (2 * h**3)


def test_pitchfork_kind_matches_the_numerical_cubic_coefficient() -> None:
    assert pitchfork_kind(3.0) == "supercritical"
    assert pitchfork_kind(6.0) == "subcritical"  # Fig. 7's alpha: branches fold back
    a_c = criticality_change_alpha()
    assert 3.0 < a_c < 4.0
    for alpha in (2.3, 3.0, 3.5, 3.9, 6.0, 10.0):
        expected = "supercritical" if _cubic_sign_numeric(alpha) < 0 else "subcritical"
        assert pitchfork_kind(alpha) == expected
        assert (alpha < a_c) == (expected == "supercritical")


def test_continuation_branch_point_matches_analytic_mu_star_and_is_subcritical_at_alpha_6() -> None:
    cont = continue_two_option(1.0, 1.0, 0.8, 6.0)
    branch = [s for s in cont.special_points if s.kind == "branch"]
    folds = [s for s in cont.special_points if s.kind == "fold"]
    assert len(branch) == 1
    assert branch[0].mu == pytest.approx(critical_mu(6.0), abs=1e-10)
    assert branch[0].n1 == pytest.approx(0.5, abs=1e-10)
    # subcritical: two mirror-image folds before mu*
    assert len(folds) == 2
    assert folds[0].mu == pytest.approx(folds[1].mu, abs=1e-9) and folds[0].mu < critical_mu(6.0)
    assert folds[0].n1 + folds[1].n1 == pytest.approx(1.0, abs=1e-9)
    # primary branch is n1 = 1/2 throughout, stable exactly below mu*
    prim = cont.primary()
    np.testing.assert_allclose(prim.n1, 0.5, atol=1e-9)
    np.testing.assert_array_equal(prim.stable, prim.mu < branch[0].mu)
    # equilibria counts: 1 before the fold, 5 between fold and mu*, 3 after mu*
    assert len(cont.equilibria_at(1.3)) == 1
    assert len(cont.equilibria_at(0.5 * (folds[0].mu + branch[0].mu))) == 5
    assert len(cont.equilibria_at(1.8)) == 3
    for b in cont.branches:  # every point is an equilibrium
        res = [two_option_rhs(n, m, 1.0, 1.0, 0.8, 6.0) for m, n in zip(b.mu, b.n1, strict=True)]
        assert np.abs(res).max() < 1e-10


def test_equilibria_do_not_depend_on_a() -> None:
    ref = continue_two_option(1.0, 1.0, 0.8, 6.0).special_points
    other = continue_two_option(1.0, 1.0, 3.0, 6.0).special_points
    assert [s.kind for s in other] == [s.kind for s in ref]
    for s, r in zip(other, ref, strict=True):
        assert s.mu == pytest.approx(r.mu, abs=1e-9) and s.n1 == pytest.approx(r.n1, abs=1e-9)


def test_supercritical_continuation_at_alpha_3_has_no_fold() -> None:
    cont = continue_two_option(1.0, 1.0, 0.8, 3.0)
    assert [s.kind for s in cont.special_points] == ["branch"]
    assert cont.special_points[0].mu == pytest.approx(critical_mu(3.0), abs=1e-8)
    assert len(cont.equilibria_at(critical_mu(3.0) - 0.01)) == 1
    assert len(cont.equilibria_at(critical_mu(3.0) + 0.01)) == 3


def test_asymmetric_clusters_unfold_the_pitchfork_toward_the_larger_cluster() -> None:
    cont = continue_two_option(1.0, 1.3, 0.8, 6.0)
    assert not [s for s in cont.special_points if s.kind == "branch"]
    prim = cont.primary()
    assert prim.stable.all()  # the continuous branch never loses stability
    assert prim.n1[-1] < 0.01  # ... and ends committed to the larger cluster 2
    # its eigenvalue spikes toward zero near the ghost of the pitchfork, then recovers
    i = int(np.argmax(prim.eigenvalue))
    assert 1.2 < prim.mu[i] < critical_mu(6.0)
    assert prim.eigenvalue[i] > 0.2 * prim.eigenvalue[0]
    assert prim.eigenvalue[-1] < 5 * prim.eigenvalue[i]


def test_write_fig7_and_cli(tmp_path) -> None:
    paths = write_fig7(tmp_path)
    assert [p.name for p in paths] == [
        "fig7_a_symmetric.png",
        "fig7_b_asymmetric.png",
        "fig7_c_eigenvalue.png",
    ]
    for p in paths:
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and p.stat().st_size > 10_000
    runner = CliRunner()
    res = runner.invoke(app, ["bifurcation", "--alpha", "6", "--json"])
    assert res.exit_code == 0, res.output
    data = json.loads(res.output)
    assert data["mu_star"] == pytest.approx(1.5645, abs=5e-5)
    assert data["theta_star_deg"] == pytest.approx(124.4, abs=0.05)
    assert data["kind"] == "subcritical"
    assert data["fold_theta_deg"] == pytest.approx(118.68, abs=0.01)
    sup = json.loads(runner.invoke(app, ["bifurcation", "--alpha", "3", "--json"]).output)
    assert sup["kind"] == "supercritical" and sup["fold_mu"] is None
    res = runner.invoke(app, ["bifurcation", "--alpha", "6"])
    assert res.exit_code == 0 and "124.366" in res.output
    res = runner.invoke(app, ["bifurcation", "--alpha", "1.5"])
    assert res.exit_code == 2
    assert "alpha must be > 2" in res.output
