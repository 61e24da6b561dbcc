"""Bifurcation analysis of the two-option coarse-grained model (paper: Methods and Supplement S3).

With two targets at angular separation ``theta`` (``mu = 1 - cos(theta)`` in [0, 2]) and cluster
sizes ``C1, C2``, the coarse model on the simplex (``n2 = 1 - n1``) is the scalar ODE

    dn1/dt = g(n1, mu) = C1 (1 - n1) S(mu n1 + 1 - mu) - C2 n1 S(1 - mu n1),
    S(y) = a / (1 + exp(-alpha y)).

For ``C1 = C2`` the undecided state ``n1 = 1/2`` is an equilibrium for every ``mu`` and loses
stability at ``mu*`` solving ``at mu tanh(at (2 - mu)) - at mu + 1 = 0`` (``at = alpha / 4``),
which exists only for ``alpha > 2``; ``mu*`` does not depend on ``a``. The pitchfork is
supercritical when ``q = 3 T + at mu* (3 T^2 - 1) < 0`` (``T = tanh(at (2 - mu*))``) and
subcritical when ``q > 0`` (the supplement's non-degeneracy condition, sign of ``f_xxx``).

:func:`continue_two_option` traces all equilibria over ``mu`` by pseudo-arclength continuation,
with stability (the tangent eigenvalue ``dg/dn1``) and the folds and branch points on the way;
:func:`write_fig7` draws the paper's Fig. 7 from it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from scipy.optimize import brentq

from companion.errors import InputError
from companion.pitchfork import critical_angle_deg, critical_mu

if TYPE_CHECKING:
    from matplotlib.axes import Axes

__all__ = [
    "Branch",
    "Continuation",
    "CriticalPoint",
    "SpecialPoint",
    "continue_two_option",
    "critical_angle_deg",
    "critical_mu",
    "criticality_change_alpha",
    "min_critical_angle",
    "pitchfork_coefficient",
    "pitchfork_kind",
    "symmetric_fold",
    "two_option_rhs",
    "write_fig7",
]


@dataclass(frozen=True, slots=True)
class CriticalPoint:
    """A point of the pitchfork curve: slope ``alpha``, ``mu*`` and ``theta*`` (degrees)."""

    alpha: float
    mu: float
    theta_deg: float


def min_critical_angle() -> CriticalPoint:
    """The smallest critical angle over all ``alpha > 2`` (about 124.36 deg at alpha 5.8696).

    From the supplement: ``d mu*/d alpha = 0`` where ``at = 1 / (mu (2 - mu))``; substituted in
    ``h = 0`` this gives ``tanh(1 / mu) + 1 - mu = 0``, solved here to machine precision.
    """
    mu = float(brentq(lambda m: math.tanh(1.0 / m) + 1.0 - m, 1.0, 2.0, xtol=1e-15))
    at = 1.0 / (mu * (2.0 - mu))
    return CriticalPoint(alpha=4.0 * at, mu=mu, theta_deg=math.degrees(math.acos(1.0 - mu)))


def pitchfork_coefficient(alpha: float) -> float:
    """``q = 3 T + at mu* (3 T^2 - 1)``, ``T = tanh(at (2 - mu*))``: the sign of ``f_xxx``.

    ``f_xxx(0, mu*, 0) = 2 a at^2 mu*^2 sech^2(at (2 - mu*)) q`` in the supplement's
    ``x = 2 n1 - 1`` coordinate (checked symbolically); ``q < 0`` supercritical, ``q > 0``
    subcritical.
    """
    mu = critical_mu(alpha)
    at = float(alpha) / 4.0
    T = math.tanh(at * (2.0 - mu))
    return 3.0 * T + at * mu * (3.0 * T * T - 1.0)


def pitchfork_kind(alpha: float, tol: float = 1e-12) -> str:
    """``"supercritical"``, ``"subcritical"`` or ``"degenerate"`` (``|q| <= tol``), for alpha > 2.

    Supercritical: the decided branches appear for ``mu > mu*`` and are stable (a soft decision).
    Subcritical: they exist (unstable) already for ``mu < mu*`` and fold back in saddle-nodes;
    at ``mu*`` the undecided state jumps to a distant decided branch (hysteresis). The paper's
    Fig. 7 value ``alpha = 6`` is subcritical (q = 1.69); the kind changes at
    :func:`criticality_change_alpha` (about 3.7).
    """
    q = pitchfork_coefficient(alpha)
    if abs(q) <= tol:
        return "degenerate"
    return "supercritical" if q < 0.0 else "subcritical"


def criticality_change_alpha() -> float:
    """The slope where the pitchfork changes from supercritical (below) to subcritical (above)."""
    return float(brentq(pitchfork_coefficient, 2.0 + 1e-9, 20.0, xtol=1e-13))


# --------------------------------------------------------------------------------------------
# the two-option scalar model and its continuation


def _S(y: float, a: float, alpha: float) -> float:
    return a / (1.0 + math.exp(-alpha * y))


def _dS(y: float, a: float, alpha: float) -> float:
    e = math.exp(-alpha * abs(y))
    return a * alpha * e / (1.0 + e) ** 2


def two_option_rhs(n1: float, mu: float, C1: float, C2: float, a: float, alpha: float) -> float:
    """``g(n1, mu) = C1 (1 - n1) S(mu n1 + 1 - mu) - C2 n1 S(1 - mu n1)`` (paper eq. for dn1/dt)."""
    return C1 * (1.0 - n1) * _S(mu * n1 + 1.0 - mu, a, alpha) - C2 * n1 * _S(
        1.0 - mu * n1, a, alpha
    )


def _grad(n1: float, mu: float, p: tuple[float, float, float, float]) -> tuple[float, float]:
    """(dg/dn1, dg/dmu). dg/dn1 is the tangent-space eigenvalue of the 2-D coarse model."""
    C1, C2, a, alpha = p
    A, B = mu * n1 + 1.0 - mu, 1.0 - mu * n1
    SA, SB, dA, dB = _S(A, a, alpha), _S(B, a, alpha), _dS(A, a, alpha), _dS(B, a, alpha)
    g_n = -C1 * SA - C2 * SB + mu * (C1 * (1.0 - n1) * dA + C2 * n1 * dB)
    g_mu = -C1 * (1.0 - n1) ** 2 * dA + C2 * n1 * n1 * dB
    return g_n, g_mu


@dataclass(frozen=True)
class Branch:
    """One continued curve of equilibria: arrays of equal length, in continuation order.

    ``eigenvalue``: ``dg/dn1`` (1 / model time), the only tangent eigenvalue; ``stable`` where < 0.
    """

    mu: np.ndarray
    n1: np.ndarray
    eigenvalue: np.ndarray
    stable: np.ndarray


@dataclass(frozen=True, slots=True)
class SpecialPoint:
    """Where the eigenvalue crosses zero on a branch: ``kind`` is ``"branch"`` (pitchfork:
    ``dg/dmu = 0`` too) or ``"fold"`` (saddle-node: the branch turns back in ``mu``)."""

    kind: str
    mu: float
    n1: float


@dataclass(frozen=True)
class Continuation:
    """All equilibria of the two-option model over ``mu`` for one parameter set."""

    C1: float
    C2: float
    a: float
    alpha: float
    branches: tuple[Branch, ...]
    special_points: tuple[SpecialPoint, ...]

    def primary(self) -> Branch:
        """The branch connected to ``mu = 0`` (the undecided / continuous branch)."""
        return self.branches[0]

    def equilibria_at(self, mu: float) -> np.ndarray:
        """Sorted ``n1`` of all equilibria at ``mu`` (interpolated along the branches)."""
        out: list[float] = []
        for b in self.branches:
            m = b.mu - mu
            idx = np.flatnonzero(np.sign(m[:-1]) * np.sign(m[1:]) <= 0)
            for i in idx:
                if m[i] == m[i + 1]:
                    continue
                w = m[i] / (m[i] - m[i + 1])
                out.append(float(b.n1[i] + w * (b.n1[i + 1] - b.n1[i])))
        vals = np.unique(np.round(np.sort(out), 9))
        return vals


def _trace(
    x0: np.ndarray,
    direction: float,
    p: tuple[float, float, float, float],
    mu_range: tuple[float, float],
    ds: float,
    max_steps: int,
) -> np.ndarray:
    """Pseudo-arclength continuation of g(n1, mu) = 0 in the (mu, n1) plane from x0 (on it).

    ``direction``: initial sign of d mu / ds. Stops when mu or n1 leaves the domain.
    Returns (m, 2) points (mu, n1).
    """
    mu_lo, mu_hi = mu_range

    def F(x: np.ndarray) -> float:
        return two_option_rhs(x[1], x[0], *p)

    def grad(x: np.ndarray) -> np.ndarray:
        g_n, g_mu = _grad(x[1], x[0], p)
        return np.array([g_mu, g_n])

    def tangent(x: np.ndarray, prev: np.ndarray | None) -> np.ndarray:
        gr = grad(x)
        t = np.array([-gr[1], gr[0]])
        nt = np.linalg.norm(t)
        if nt < 1e-14:  # singular point: keep the previous direction
            return prev if prev is not None else np.array([direction, 0.0])
        t /= nt
        if prev is None:
            if t[0] * direction < 0 or (t[0] == 0 and direction < 0):
                t = -t
        elif t @ prev < 0:
            t = -t
        return t

    pts = [x0.copy()]
    x = x0.copy()
    t = tangent(x, None)
    for _ in range(max_steps):
        h = ds
        for _attempt in range(8):
            xp = x + h * t
            y = xp.copy()
            ok = False
            for _it in range(20):
                gr = grad(y)
                r = np.array([F(y), t @ (y - xp)])
                Jm = np.array([gr, t])
                try:
                    dy = np.linalg.solve(Jm, -r)
                except np.linalg.LinAlgError:
                    break
                y += dy
                if np.abs(dy).max() < 1e-13:
                    ok = True
                    break
            if ok and abs(F(y)) < 1e-11 and np.linalg.norm(y - x) < 3 * h:
                break
            h /= 2
        else:
            break
        t_new = tangent(y, t)
        x, t = y, t_new
        pts.append(x.copy())
        if not (mu_lo - 1e-12 <= x[0] <= mu_hi + 1e-12) or not (0.0 <= x[1] <= 1.0):
            break
    return np.array(pts)


def _branch(points: np.ndarray, p: tuple[float, float, float, float]) -> Branch:
    mu, n1 = points[:, 0], points[:, 1]
    lam = np.array([_grad(b, m, p)[0] for m, b in zip(mu, n1, strict=True)])
    return Branch(mu=mu, n1=n1, eigenvalue=lam, stable=lam < 0.0)


def _refine_singular(guess: np.ndarray, p: tuple[float, float, float, float]) -> np.ndarray:
    """Newton on ``g = 0, dg/dn1 = 0`` in (mu, n1), finite-difference Jacobian."""

    def eqs(x: np.ndarray) -> np.ndarray:
        return np.array([two_option_rhs(x[1], x[0], *p), _grad(x[1], x[0], p)[0]])

    x = guess.astype(float).copy()
    h = 1e-6
    for _ in range(40):
        r = eqs(x)
        J = np.empty((2, 2))
        for j in range(2):
            e = np.zeros(2)
            e[j] = h
            J[:, j] = (eqs(x + e) - eqs(x - e)) / (2 * h)
        try:
            dx = np.linalg.solve(J, -r)
        except np.linalg.LinAlgError:
            break
        x += dx
        if np.abs(dx).max() < 1e-14:
            break
    if not np.all(np.isfinite(x)) or np.abs(x - guess).max() > 0.05:
        return guess
    return x


def _special_points(b: Branch, p: tuple[float, float, float, float]) -> list[SpecialPoint]:
    """Zero crossings of the eigenvalue along a branch, classified and refined.

    A fold is where the branch turns back in ``mu`` (``mu`` has a local extremum there); it is
    a regular solution of ``g = 0, dg/dn1 = 0`` and Newton refines it. Otherwise the branch
    passes through a branch point (pitchfork), where that system is singular; there the
    crossing is refined by bisection in ``mu`` of the eigenvalue along the branch.
    """
    found = []
    lam = b.eigenvalue
    for i in np.flatnonzero(np.sign(lam[:-1]) * np.sign(lam[1:]) < 0):
        lo, hi = max(0, i - 3), min(b.mu.size, i + 5)
        dmu = np.diff(b.mu[lo:hi])
        turns = bool(np.any(dmu > 0) and np.any(dmu < 0))
        w = lam[i] / (lam[i] - lam[i + 1])
        guess = np.array(
            [b.mu[i] + w * (b.mu[i + 1] - b.mu[i]), b.n1[i] + w * (b.n1[i + 1] - b.n1[i])]
        )
        if turns:
            sol = _refine_singular(guess, p)
            found.append(SpecialPoint(kind="fold", mu=float(sol[0]), n1=float(sol[1])))
            continue
        # bisect along the coordinate that changes most between the two points, solving
        # g = 0 for the other one by Newton (the branch is a regular graph over that one)
        p0, p1 = np.array([b.mu[i], b.n1[i]]), np.array([b.mu[i + 1], b.n1[i + 1]])
        c = 0 if abs(p1[0] - p0[0]) >= abs(p1[1] - p0[1]) else 1  # 0: mu, 1: n1

        def on_branch(
            s_: float, p0: np.ndarray = p0, p1: np.ndarray = p1, c: int = c
        ) -> np.ndarray:
            pt = p0 + (s_ - p0[c]) / (p1[c] - p0[c]) * (p1 - p0)
            for _ in range(30):  # Newton in the other coordinate
                g = two_option_rhs(pt[1], pt[0], *p)
                if abs(g) < 1e-15:  # converged (and avoids dividing rounding by a tiny slope)
                    break
                g_n, g_mu = _grad(pt[1], pt[0], p)
                der = g_n if c == 0 else g_mu
                if der == 0.0:
                    break
                step_ = -g / der
                pt[1 - c] += step_
                if abs(step_) < 1e-15:
                    break
            return pt

        s0, s1, l0 = p0[c], p1[c], lam[i]
        for _ in range(60):
            mid = 0.5 * (s0 + s1)
            pt = on_branch(mid)
            lm = _grad(pt[1], pt[0], p)[0]
            if np.sign(lm) == np.sign(l0):
                s0, l0 = mid, lm
            else:
                s1 = mid
        bp = on_branch(0.5 * (s0 + s1))
        found.append(SpecialPoint(kind="branch", mu=float(bp[0]), n1=float(bp[1])))
    return found


def _roots_in_n1(mu: float, p: tuple[float, float, float, float], grid: int = 4001) -> list[float]:
    xs = np.linspace(0.0, 1.0, grid)
    g = np.array([two_option_rhs(x, mu, *p) for x in xs])
    roots = []
    for i in np.flatnonzero(np.sign(g[:-1]) * np.sign(g[1:]) <= 0):
        if g[i] == 0.0:
            roots.append(float(xs[i]))
        elif g[i + 1] != 0.0:
            roots.append(float(brentq(lambda x: two_option_rhs(x, mu, *p), xs[i], xs[i + 1])))
    return sorted(set(np.round(roots, 12).tolist()))


def continue_two_option(
    C1: float = 1.0,
    C2: float = 1.0,
    a: float = 0.8,
    alpha: float = 6.0,
    mu_range: tuple[float, float] = (0.0, 2.0),
    ds: float = 2e-3,
) -> Continuation:
    """Equilibria of the two-option model over ``mu`` in ``mu_range``, with stability.

    The primary branch starts at ``mu_range[0]`` (unique equilibrium there for small ``mu``);
    every other equilibrium found at ``mu_range[1]`` that no branch has visited yet seeds a
    further branch, continued backwards. Branch points and folds are located by solving
    ``g = 0, dg/dn1 = 0``. ``C1, C2 > 0`` cluster sizes, ``a > 0``, ``alpha > 0``.
    """
    vals = [float(v) for v in (C1, C2, a, alpha)]
    if not all(math.isfinite(v) and v > 0 for v in vals):
        raise InputError(f"C1, C2, a, alpha must be finite and > 0, got {vals}")
    lo, hi = (float(m) for m in mu_range)
    if not 0.0 <= lo < hi <= 2.0:
        raise InputError(f"mu_range must satisfy 0 <= lo < hi <= 2, got {mu_range!r}")
    p = (vals[0], vals[1], vals[2], vals[3])
    max_steps = int(20.0 / ds)
    start = _roots_in_n1(lo, p)
    if len(start) != 1:
        raise InputError(
            f"expected one equilibrium at mu = {lo}, found {len(start)}; lower mu_range"
        )
    curves = [_trace(np.array([lo, start[0]]), +1.0, p, (lo, hi), ds, max_steps)]
    for r in _roots_in_n1(hi, p):
        visited = any(np.min(np.hypot(c[:, 0] - hi, c[:, 1] - r)) < 10 * ds for c in curves)
        if not visited:
            curves.append(_trace(np.array([hi, r]), -1.0, p, (lo, hi), ds, max_steps))
    branches = tuple(_branch(c, p) for c in curves)
    specials: list[SpecialPoint] = []
    for b in branches:
        for sp in _special_points(b, p):
            if not any(abs(sp.mu - q.mu) < 1e-6 and abs(sp.n1 - q.n1) < 1e-6 for q in specials):
                specials.append(sp)
    specials.sort(key=lambda s: (s.mu, s.n1))
    return Continuation(
        C1=p[0], C2=p[1], a=p[2], alpha=p[3], branches=branches, special_points=tuple(specials)
    )


def symmetric_fold(alpha: float, a: float = 0.8) -> SpecialPoint | None:
    """For a subcritical pitchfork (equal clusters): the saddle-node where the decided branches
    first appear (smallest ``mu`` with ``n1 > 1/2``); ``None`` when supercritical.

    Below ``mu*`` and above this fold, decided and undecided states are both stable
    (hysteresis). Independent of ``a``.
    """
    if pitchfork_kind(alpha) != "subcritical":
        return None
    cont = continue_two_option(1.0, 1.0, a, alpha)
    folds = [s for s in cont.special_points if s.kind == "fold" and s.n1 > 0.5]
    return min(folds, key=lambda s: s.mu) if folds else None


# --------------------------------------------------------------------------------------------
# Fig. 7


def _plot_branches(ax: Axes, cont: Continuation, mu_star: float) -> None:
    for b in cont.branches:
        stable = b.stable
        # split into runs of equal stability so that each run is one line
        cuts = np.flatnonzero(stable[1:] != stable[:-1]) + 1
        for seg in np.split(np.arange(b.mu.size), cuts):
            if seg.size == 0:
                continue
            seg_ext = np.append(seg, seg[-1] + 1) if seg[-1] + 1 < b.mu.size else seg
            style = "-" if stable[seg[0]] else "--"
            ax.plot(b.mu[seg_ext], b.n1[seg_ext], style, color="C0", lw=1.8)
    for sp in cont.special_points:
        marker = "o" if sp.kind == "branch" else "s"
        ax.plot(sp.mu, sp.n1, marker, color="C3", ms=5, zorder=5)
    ax.axvline(mu_star, color="0.6", lw=1.2, zorder=0)
    ax.set_xlim(0.0, 2.0)
    ax.set_ylim(-0.02, 1.02)
    ax.set_xlabel(r"$\mu = 1 - \cos\theta_{12}$")
    ax.set_ylabel(r"$\bar n_1$")


def write_fig7(directory: str | Path, a: float = 0.8, alpha: float = 6.0) -> list[Path]:
    """Write Fig. 7's three panels as PNGs into ``directory`` and return their paths.

    (a) symmetric clusters ``C1 = C2 = 1``; (b) ``C1 = 1, C2 = 1.3``; (c) the tangent eigenvalue
    along the continuous (lower) branch of (b). Solid = stable, dashed = unstable; circles mark
    branch points, squares folds; the gray line is the analytic ``mu*``.
    """
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    out_dir = Path(directory)
    out_dir.mkdir(parents=True, exist_ok=True)
    mu_star = critical_mu(alpha)
    sym = continue_two_option(1.0, 1.0, a, alpha)
    asym = continue_two_option(1.0, 1.3, a, alpha)
    kind = pitchfork_kind(alpha)
    paths = []

    fig, ax = plt.subplots(figsize=(5, 3.6), dpi=130)
    _plot_branches(ax, sym, mu_star)
    ax.set_title(
        rf"(a) $|C_1| = |C_2| = 1$, $a = {a:g}$, $\alpha = {alpha:g}$: {kind} pitchfork"
        "\n" + rf"$\mu^* = {mu_star:.4f}$ ($\theta^* = {critical_angle_deg(alpha):.1f}°$)",
        fontsize=9,
    )
    fig.tight_layout()
    paths.append(out_dir / "fig7_a_symmetric.png")
    fig.savefig(paths[-1])
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(5, 3.6), dpi=130)
    _plot_branches(ax, asym, mu_star)
    ax.set_title(r"(b) $|C_1| = 1$, $|C_2| = 1.3$: imperfect pitchfork", fontsize=9)
    fig.tight_layout()
    paths.append(out_dir / "fig7_b_asymmetric.png")
    fig.savefig(paths[-1])
    plt.close(fig)

    lower = asym.primary()
    fig, ax = plt.subplots(figsize=(5, 3.6), dpi=130)
    ax.plot(lower.mu, lower.eigenvalue, color="C0", lw=1.8)
    ax.axvline(mu_star, color="0.6", lw=1.2, zorder=0)
    ax.axhline(0.0, color="k", lw=0.6)
    i = int(np.argmax(lower.eigenvalue))
    ax.plot(lower.mu[i], lower.eigenvalue[i], "o", color="C3", ms=4)
    ax.set_xlim(0.0, 2.0)
    ax.set_xlabel(r"$\mu = 1 - \cos\theta_{12}$")
    ax.set_ylabel(r"tangent eigenvalue $\lambda$")
    ax.set_title(
        rf"(c) $\lambda$ along the continuous (lower) branch of (b); peak {lower.eigenvalue[i]:.3f}"
        rf" at $\mu = {lower.mu[i]:.3f}$",
        fontsize=9,
    )
    fig.tight_layout()
    paths.append(out_dir / "fig7_c_eigenvalue.png")
    fig.savefig(paths[-1])
    plt.close(fig)
    return paths
