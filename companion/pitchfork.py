"""The critical point of the symmetric two-option pitchfork: ``mu*(alpha)`` and ``theta*(alpha)``.

With two equal targets at angular separation ``theta`` (``mu = 1 - cos(theta)`` in [0, 2]), the
undecided state of the coarse model loses stability at ``mu*`` solving
``at mu tanh(at (2 - mu)) - at mu + 1 = 0`` (``at = alpha / 4``), which exists only for
``alpha > 2``. The product needs this number (:mod:`companion.fov` predicts where the vehicle
decides from it); the full analysis (criticality, continuation, Fig. 7) is research code in
:mod:`companion.research.bifurcation`, which builds on this module.
"""

from __future__ import annotations

import math

import numpy as np

from companion.errors import InputError

__all__ = ["critical_angle_deg", "critical_mu"]


def _check_alpha(alpha: float) -> float:
    try:
        v = float(alpha)
    except (TypeError, ValueError) as exc:
        raise InputError(f"alpha must be a number > 2, got {alpha!r}") from exc
    if not math.isfinite(v) or v <= 2.0:
        raise InputError(
            f"alpha must be > 2 for the two-option pitchfork to exist (got {alpha!r}): for "
            "alpha <= 2 the undecided state stays stable at every angle up to 180 deg"
        )
    return v


def _h(mu: float, at: float) -> float:
    return at * mu * math.tanh(at * (2.0 - mu)) - at * mu + 1.0


def critical_mu(alpha: float) -> float:
    """Critical ``mu* = 1 - cos(theta*)`` of the symmetric two-option pitchfork, for ``alpha > 2``.

    Root in (0, 2) of ``h(mu) = at mu tanh(at (2 - mu)) - at mu + 1`` with ``at = alpha / 4``
    (``h(0) = 1``, ``h(2) = 1 - 2 at < 0``, ``h`` strictly decreasing: exactly one root).
    Raises :class:`InputError` for ``alpha <= 2``.
    """
    from scipy.optimize import brentq  # lazily: scipy.optimize costs ~0.8 s to import

    at = _check_alpha(alpha) / 4.0
    return float(brentq(_h, 0.0, 2.0, args=(at,), xtol=1e-15, rtol=4 * np.finfo(float).eps))


def critical_angle_deg(alpha: float) -> float:
    """Critical angular separation ``theta* = arccos(1 - mu*)`` of two targets, degrees."""
    return math.degrees(math.acos(1.0 - critical_mu(alpha)))
