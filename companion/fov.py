"""Deciding inside the field of view: virtual widened geometry and a decision-angle predictor.

The problem
-----------
The paper's two-option reduction loses the indecision state in a pitchfork when the two targets
are ``theta*`` apart, with ``theta* >= 124.36 deg`` for every slope ``alpha`` (the minimum is at
alpha 5.87). Realistic cameras see 60-120 deg, so with the literal model the robot "decides" only
when one target leaves the view (a vision-driven decision), never through the neural bifurcation.

The mechanism
-------------
1. **Virtual widening.** The coupling ``W = U Pv^T Pv U`` uses *virtual* rays ``Pv``: every ray's
   angle from the optical axis is multiplied by ``kappa`` (same image-plane direction), so two
   targets ``theta`` apart about the axis are ``kappa * theta`` apart in the coupling. ``W`` keeps
   rank <= 3. Motion is still commanded along the *true* rays.
2. **Adaptive evidence gain** (this module's addition to the feasibility study). The reduction
   of the full population to two clusters plus background gives the paper's pitchfork with the
   *effective* slope ``alpha_e = alpha * g^2 * s * r^2`` (``g`` the evidence gain, ``s`` the
   evidence-weighted activity share ``sum_i u_i n_i``, ``r`` the cluster coherence, ~1). ``s``
   depends on target size and distance, so with a fixed gain the decision point moves with the
   scene. Setting ``g^2 = alpha_eff / (alpha * s)`` once per frame pins ``alpha_e = alpha_eff``.

The predictor
-------------
Then the undecided state loses stability at the virtual separation
``theta*(alpha_eff) = arccos(1 - mu*)``, ``mu*`` the root of
``at mu tanh(at (2 - mu)) - at mu + 1 = 0`` with ``at = alpha_eff / 4``, i.e. at the true
separation ``theta_dec = theta*(alpha_eff) / kappa`` (:func:`decision_separation_deg`), for any
target size, distance or population size. Derivation: ``docs/fov-mechanism.md``.

All angles in degrees unless a name says ``_rad``. Pure functions.
"""

from __future__ import annotations

import math

import numpy as np

from companion.errors import InputError

__all__ = [
    "decision_separation_deg",
    "fixed_gain_decision_separation_deg",
    "kappa_for_separation",
    "max_kappa",
    "two_cluster_eigenvalue",
    "virtual_rays",
]


# --- bifurcation of the two-option model (companion.pitchfork) ---


def _critical_mu(alpha: float) -> float:
    """``mu*`` of the symmetric two-option pitchfork for sigmoid slope ``alpha`` (> 2)."""
    from companion.pitchfork import critical_mu

    return float(critical_mu(alpha))


def _critical_angle_deg(alpha: float) -> float:
    return math.degrees(math.acos(1.0 - _critical_mu(alpha)))


def _check_kappa(kappa: float) -> float:
    k = float(kappa)
    if not (math.isfinite(k) and k >= 1.0):
        raise InputError(f"kappa (virtual widening) must be a finite number >= 1, got {kappa!r}")
    return k


# --- virtual geometry ---


def max_kappa(P_cam: np.ndarray, axis_body: np.ndarray | None = None) -> float:
    """Largest widening that keeps every virtual ray within 180 deg of the optical axis.

    ``P_cam``: (3, k) unit FRD rays; ``axis_body``: (3,) unit optical axis (default body forward).
    """
    P, a = _check_rays(P_cam, axis_body)
    psi_max = float(np.max(np.arccos(np.clip(a @ P, -1.0, 1.0))))
    return math.inf if psi_max <= 0.0 else math.pi / psi_max


def _check_rays(P_cam: np.ndarray, axis_body: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    P = np.asarray(P_cam, dtype=np.float64)
    if P.ndim != 2 or P.shape[0] != 3 or P.shape[1] < 1 or not np.all(np.isfinite(P)):
        raise InputError(f"rays must be a finite (3, k) array, got shape {P.shape}")
    a = np.array([1.0, 0.0, 0.0]) if axis_body is None else np.asarray(axis_body, np.float64)
    if a.shape != (3,) or not np.all(np.isfinite(a)) or np.linalg.norm(a) == 0.0:
        raise InputError(f"axis_body must be a finite non-zero 3-vector, got {axis_body!r}")
    return P, a / np.linalg.norm(a)


def virtual_rays(
    P_cam: np.ndarray,
    kappa: float,
    axis_body: np.ndarray | None = None,
    kappa_vertical: float | None = None,
    right_body: np.ndarray | None = None,
) -> np.ndarray:
    """Widened virtual rays: each ray's angle ``psi`` from the optical axis becomes
    ``kappa(beta) * psi``, keeping its image-plane direction ``beta``.

    ``P_cam``: (3, k) unit rays (FRD body here). ``axis_body``: (3,) optical axis in the same
    frame (default body forward ``(1, 0, 0)``; pass ``R_body_cam @ (0, 0, 1)`` for a tilted
    mount). ``kappa``: widening along the image's horizontal; ``kappa_vertical``: along its
    vertical (None = ``kappa``: isotropic radial widening); in between
    ``kappa(beta) = sqrt((kappa cos beta)^2 + (kappa_vertical sin beta)^2)``, with ``beta`` the
    angle of the ray's image-plane direction from image-right (``right_body``, default body
    right ``(0, 1, 0)``, made orthogonal to the axis). So two rays symmetric about the axis and
    ``theta`` apart horizontally become ``kappa theta`` apart (vertically: ``kappa_vertical
    theta``). The kernel ``pv_i . pv_j`` is still a Gram matrix of 3-vectors (rank <= 3).

    Returns (3, k) float64 unit rays. Raises InputError if a factor is < 1 or a widened ray
    would pass the antipode (``kappa(beta) psi > 180 deg``, see :func:`max_kappa`).
    """
    kh = _check_kappa(kappa)
    kv = kh if kappa_vertical is None else _check_kappa(kappa_vertical)
    P, a = _check_rays(P_cam, axis_body)
    cos_psi = np.clip(a @ P, -1.0, 1.0)  # (k,)
    perp = P - a[:, None] * cos_psi[None, :]  # (3, k), norm sin(psi)
    sin_psi = np.linalg.norm(perp, axis=0)
    psi = np.arctan2(sin_psi, cos_psi)
    if kv == kh:
        factor = np.full_like(psi, kh)
    else:
        r = np.array([0.0, 1.0, 0.0]) if right_body is None else np.asarray(right_body, float)
        r = r - (r @ a) * a
        if not np.linalg.norm(r) > 1e-9:
            raise InputError("right_body must not be parallel to the optical axis")
        r /= np.linalg.norm(r)
        down = np.cross(a, r)
        beta = np.arctan2(down @ perp, r @ perp)
        factor = np.hypot(kh * np.cos(beta), kv * np.sin(beta))
    widened = factor * psi
    worst = int(np.argmax(widened))
    if float(widened[worst]) > math.pi + 1e-9:
        raise InputError(
            f"widening (kappa={kappa:g}, kappa_vertical={kappa_vertical!r}) takes the ray "
            f"{math.degrees(float(psi[worst])):.1f} deg off axis past 180 deg; allowed: "
            f"widening factor <= {math.pi / float(psi[worst]):.3f} in that direction"
        )
    with np.errstate(invalid="ignore", divide="ignore"):
        unit_perp = np.where(sin_psi > 1e-12, perp / np.where(sin_psi > 1e-12, sin_psi, 1.0), 0.0)
    out = a[:, None] * np.cos(widened)[None, :] + unit_perp * np.sin(widened)[None, :]
    out /= np.linalg.norm(out, axis=0, keepdims=True)
    return np.ascontiguousarray(out)


# --- the predictor ---


def decision_separation_deg(alpha_eff: float, kappa: float) -> float:
    """True angular separation (deg) at which two equal targets' undecided state loses stability.

    With the adaptive gain the effective two-cluster slope is ``alpha_eff``; the virtual pitchfork
    is at ``theta*(alpha_eff)``; the true separation is ``theta*(alpha_eff) / kappa``.
    ``alpha_eff > 2``, ``kappa >= 1``. Example: alpha_eff 6, kappa 2 -> 62.2 deg.
    """
    return _critical_angle_deg(float(alpha_eff)) / _check_kappa(kappa)


def kappa_for_separation(separation_deg: float, alpha_eff: float) -> float:
    """The widening ``kappa`` that puts the decision at ``separation_deg`` (true, deg)."""
    s = float(separation_deg)
    if not (math.isfinite(s) and s > 0.0):
        raise InputError(f"separation_deg must be positive, got {separation_deg!r}")
    kappa = _critical_angle_deg(float(alpha_eff)) / s
    if kappa < 1.0:
        raise InputError(
            f"separation {s:g} deg is beyond the unwidened pitchfork "
            f"({_critical_angle_deg(float(alpha_eff)):.1f} deg for alpha_eff={alpha_eff:g})"
        )
    return kappa


def _logistic(z: float) -> float:
    return 1.0 / (1.0 + math.exp(-z)) if z >= 0 else math.exp(z) / (1.0 + math.exp(z))


def two_cluster_eigenvalue(mu: float, alpha_eff: float, total_rate: float = 1.0) -> float:
    """Antisymmetric (decision) eigenvalue of the two-cluster reduction at the undecided state.

    ``lambda = T (alpha_eff mu (1 - sigma0) / 2 - 1)``, ``sigma0 = logistic(alpha_eff (2-mu)/2)``,
    ``mu = 1 - cos(virtual separation)`` in [0, 2], ``T = sum_i S_i`` the population's total drive
    (``total_rate``, 1/model time). Zero exactly at ``mu*(alpha_eff)``; positive beyond.
    """
    sigma0 = _logistic(alpha_eff * (2.0 - mu) / 2.0)
    return float(total_rate) * (alpha_eff * mu * (1.0 - sigma0) / 2.0 - 1.0)


def fixed_gain_decision_separation_deg(
    alpha: float, gain: float, kappa: float, neurons_per_target: float, k: int
) -> float:
    """Decision separation (deg) with a FIXED evidence gain: depends on target size.

    Two equal binary clusters of ``neurons_per_target`` neurons each in a population of ``k``;
    the share ``s`` solves ``s = 2 m sigma0 / (2 m sigma0 + (k - 2m)/2)`` with
    ``sigma0 = logistic(alpha g^2 s (2 - mu)/2)``. Returns ``theta*(alpha g^2 s)/kappa`` at the
    self-consistent ``mu``; ``nan`` when no bifurcation happens for any separation.
    """
    m, kk = float(neurons_per_target), int(k)
    if not (m > 0.0 and 2.0 * m < kk):
        raise InputError(f"need 0 < neurons_per_target < k/2, got {m!r} of k={k!r}")
    kap = _check_kappa(kappa)

    def share(mu: float) -> float:
        s = 0.5
        for _ in range(200):
            sig = _logistic(alpha * gain**2 * s * (2.0 - mu) / 2.0)
            s_new = 2.0 * m * sig / (2.0 * m * sig + (kk - 2.0 * m) / 2.0)
            if abs(s_new - s) < 1e-13:
                break
            s = s_new
        return s

    def lam(mu: float) -> float:
        return two_cluster_eigenvalue(mu, alpha * gain**2 * share(mu))

    mus = np.linspace(1e-6, 2.0, 401)
    vals = np.array([lam(float(x)) for x in mus])
    pos = np.nonzero(vals > 0.0)[0]
    if pos.size == 0:
        return math.nan
    j = int(pos[0])
    if j == 0:
        return 0.0
    from scipy.optimize import brentq  # research-grade helper: keep scipy off the run path

    mu_star = brentq(lam, float(mus[j - 1]), float(mus[j]), xtol=1e-12)
    return math.degrees(math.acos(1.0 - mu_star)) / kap
