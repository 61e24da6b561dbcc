"""The FOV mechanism: virtual geometry, the two-cluster reduction and the predictor."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.controller import ControllerConfig
from companion.dynamics import NeuralPopulation, dominant_tangent_eigenvalue, sigmoid
from companion.errors import InputError
from companion.fov import (
    _critical_mu,
    decision_separation_deg,
    fixed_gain_decision_separation_deg,
    kappa_for_separation,
    two_cluster_eigenvalue,
    virtual_rays,
)
from companion.geometry import pinhole_rays, ray_angles_deg
from companion.research.sim.sweep3d import sweep_decision_separation


def test_critical_mu_solves_the_bifurcation_condition() -> None:
    for alpha in (2.5, 4.2, 5.8696, 6.0, 10.0, 40.0):
        mu = _critical_mu(alpha)
        at = alpha / 4.0
        assert at * mu * math.tanh(at * (2.0 - mu)) - at * mu + 1.0 == pytest.approx(0.0, abs=1e-12)
    assert _critical_mu(6.0) == pytest.approx(1.5645, abs=1e-4)
    with pytest.raises(InputError):
        _critical_mu(2.0)


def test_predictor_numbers_and_inverse() -> None:
    assert decision_separation_deg(6.0, 1.0) == pytest.approx(124.4, abs=0.05)
    assert decision_separation_deg(6.0, 2.0) == pytest.approx(62.2, abs=0.05)
    assert kappa_for_separation(decision_separation_deg(7.0, 2.7), 7.0) == pytest.approx(2.7)
    with pytest.raises(InputError):
        kappa_for_separation(150.0, 6.0)  # beyond the unwidened pitchfork
    with pytest.raises(InputError):
        decision_separation_deg(6.0, 0.5)


def test_two_cluster_eigenvalue_changes_sign_at_mu_star() -> None:
    mu = _critical_mu(6.0)
    assert two_cluster_eigenvalue(mu, 6.0) == pytest.approx(0.0, abs=1e-12)
    assert two_cluster_eigenvalue(mu - 0.05, 6.0) < 0.0 < two_cluster_eigenvalue(mu + 0.05, 6.0)


@pytest.mark.parametrize("sep_deg", [110.0, 124.4])
def test_reduction_equals_full_model_at_the_undecided_state(sep_deg: float) -> None:
    """Two binary clusters + background: the full tangent eigenvalue at the symmetric fixed
    point equals T (alpha g^2 s mu (1 - sigma0)/2 - 1), the derivation of the predictor."""
    k, m, alpha, g = 64, 5, 6.0, 2.0
    a = 8.0 / k
    phi = math.radians(sep_deg / 2.0)
    ang = np.linspace(-1.5, 1.5, k)
    ang[:m], ang[m : 2 * m] = -phi, phi
    P = np.vstack([np.cos(ang), np.sin(ang)])
    u = np.zeros(k)
    u[: 2 * m] = g
    pop = NeuralPopulation(P, a, alpha, 0.5)
    for _ in range(3000):
        n = pop.advance(u)
    lam = dominant_tangent_eigenvalue(n, u, P, a, alpha).real
    s = float((u > 0) @ n)
    T = float(sigmoid(u * ((P @ (u * n)) @ P), a, alpha).sum())
    mu = 1.0 - math.cos(2.0 * phi)
    assert lam == pytest.approx(two_cluster_eigenvalue(mu, alpha * g * g * s, T), abs=1e-9)


def test_virtual_rays_scale_planar_azimuth_by_kappa() -> None:
    P = pinhole_rays(64, 1, 110.0)
    az, _ = ray_angles_deg(P)
    for kappa in (1.0, 2.0, 3.0):
        V = virtual_rays(P, kappa)
        vaz, vel = ray_angles_deg(V)
        np.testing.assert_allclose(vaz, kappa * az, atol=1e-9)
        np.testing.assert_allclose(np.linalg.norm(V, axis=0), 1.0, atol=1e-12)
        assert np.linalg.matrix_rank(V.T @ V, tol=1e-9) <= 3


def test_virtual_rays_vertical_factor_and_limits() -> None:
    P = pinhole_rays(64, 36, 90.0)
    V = virtual_rays(P, 2.0, kappa_vertical=3.0)
    az, el = ray_angles_deg(P)
    vaz, vel = ray_angles_deg(V)
    centre_col = np.abs(az) < 1.0  # rays near the vertical midline: elevation scaled by 3
    np.testing.assert_allclose(vel[centre_col], 3.0 * el[centre_col], atol=2.0)
    mid_row = np.abs(el) < 1.0
    np.testing.assert_allclose(vaz[mid_row], 2.0 * az[mid_row], atol=2.0)
    with pytest.raises(InputError):
        virtual_rays(pinhole_rays(64, 1, 110.0), 3.5)  # 55 deg * 3.5 > 180 deg
    with pytest.raises(ValueError):
        ControllerConfig(hfov_deg=120.0, kappa=3.5)


def test_fixed_gain_predictor_depends_on_target_size() -> None:
    small = fixed_gain_decision_separation_deg(6.0, 2.0, 2.0, 2, 2304)
    large = fixed_gain_decision_separation_deg(6.0, 2.0, 2.0, 200, 2304)
    assert math.isnan(small)  # alpha g^2 s too small: no pitchfork at any separation
    assert 40.0 < large < 90.0


@pytest.mark.parametrize("half_angle_deg", [2.0, 4.0, 10.0])
def test_3d_decision_on_the_default_camera_matches_the_predictor(half_angle_deg: float) -> None:
    """36 x 64 population, 90 deg pinhole: horizontal pairs decide near theta*/kappa for target
    sizes spanning a 25x range of pixel area (the adaptive gain)."""
    r = sweep_decision_separation(ControllerConfig(), half_angle_deg, "horizontal", 40.0, 80.0, 1.0)
    assert abs(r.separation_deg - decision_separation_deg(6.0, 2.0)) < 5.0


def test_3d_vertical_pairs_decide_inside_the_vertical_fov() -> None:
    cfg = ControllerConfig()
    r = sweep_decision_separation(cfg, 4.0, "vertical", 25.0, 58.0, 1.0)
    assert abs(r.separation_deg - decision_separation_deg(6.0, 3.0)) < 3.0
    iso = sweep_decision_separation(
        cfg.model_copy(update={"kappa_vertical": None}), 4.0, "vertical", 25.0, 58.0, 1.0
    )
    assert math.isnan(iso.separation_deg)  # isotropic kappa 2: 62 deg, outside the 58.7 deg FOV


def test_3d_fixed_gain_misses_small_targets() -> None:
    cfg = ControllerConfig(gain_mode="fixed", evidence_gain=2.0)
    r = sweep_decision_separation(cfg, 3.0, "horizontal", 40.0, 88.0, 2.0)
    assert math.isnan(r.separation_deg)
