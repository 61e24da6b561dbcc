"""Compiled hot loops of the neural dynamics (numba): one pass per quantity, no temporaries.

numpy's float64 ``exp`` is scalar on CPUs without AVX-512 (about 7 ns per element on the dev
machine, 16 us for k = 2304) and every numpy call costs 1.5-4 us, so the numpy formulation of a
step cannot go below about 50 us. These kernels fuse the step into three vectorised passes and
use their own ``exp`` (:func:`exp`): Cody-Waite reduction by ``ln 2``, a degree-13 polynomial
evaluated in Estrin's scheme (short dependency chains) and the power of two built from the bits,
so the compiler vectorises it (AVX2: 4 lanes; NEON: 2). Error <= 2 ulp over the clamped range;
arguments are clamped to [-708, 709], where ``exp`` is finite and normal, so the sigmoid's
``1 / (1 + exp(.))`` gives 0 (to 1e-308) where numpy would give ``1 / inf``.

Only ``contract`` (fused multiply-add) and, in the reductions, ``reassoc`` are allowed: no
assumption of finite values, so NaN/inf in the inputs still propagate to the checks. Callers
validate shapes, dtypes (float64, C-contiguous) and scalars; the kernels report bad values
(negative or NaN evidence and state, non-finite products) by their return value and the caller
builds the error message. Compiled on first use and cached next to this file (or in numba's
user-wide cache when the package directory is read-only).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any, TypeVar

import numba
import numpy as np

__all__ = [
    "advance",
    "coupled",
    "dominant_cubic_root",
    "dominant_tangent3",
    "exp",
    "step_into",
    "tangent_sums",
]

_EXACT = {"contract"}  # FMA only: the range reduction must not be reassociated
_REDUCE = {"contract", "reassoc"}  # sums may be reordered (vectorised), rounding differs ~1 ulp
_opts = {"nogil": True, "error_model": "numpy"}


_F = TypeVar("_F", bound=Callable[..., Any])


def njit(**flags: Any) -> Callable[[_F], _F]:
    """``numba.njit`` with an on-disk cache when a writable cache location exists (the package
    directory, ``NUMBA_CACHE_DIR`` or the user's cache directory); without one (a read-only
    install run by a user without a home) numba refuses ``cache=True``, and the kernels are then
    compiled in every process instead."""

    def decorate(fn: _F) -> _F:  # the compiled dispatcher is called like ``fn``
        try:
            return numba.njit(cache=True, **flags)(fn)
        except RuntimeError:  # "cannot cache function ...: no locator available"
            return numba.njit(cache=False, **flags)(fn)

    return decorate


#: tolerance on sum(n) == 1 where a derivation needs n on the simplex
SIMPLEX_ATOL = 1e-6

_LOG2E = 1.4426950408889634
_LN2_HI = 6.93147180369123816490e-01  # ln 2 split: _LN2_HI has zeros in its low bits
_LN2_LO = 1.90821492927058770002e-10
_SHIFTER = 6755399441055744.0  # 1.5 * 2**52: adding it rounds to an integer held in the low bits
_SHIFTER_BITS = int(np.float64(_SHIFTER).view(np.int64))
_C = [1.0 / math.factorial(i) for i in range(14)]
_C2, _C3, _C4, _C5, _C6, _C7, _C8, _C9, _C10, _C11, _C12, _C13 = _C[2:]


@njit(inline="always", fastmath=_EXACT, **_opts)
def exp(x: float) -> float:
    """``e**x`` for float64 ``x`` clamped to [-708, 709]; <= 2 ulp from the correctly rounded
    value there (checked against numpy in the tests). NaN in, NaN out."""
    x = min(max(x, -708.0), 709.0)
    shifted = x * _LOG2E + _SHIFTER
    kf = shifted - _SHIFTER  # round(x / ln 2), exactly
    r = (x - kf * _LN2_HI) - kf * _LN2_LO  # |r| <= ln(2) / 2
    r2 = r * r
    r4 = r2 * r2
    s0 = (1.0 + r) + (_C2 + _C3 * r) * r2
    s1 = (_C4 + _C5 * r) + (_C6 + _C7 * r) * r2
    s2 = (_C8 + _C9 * r) + (_C10 + _C11 * r) * r2
    s3 = _C12 + _C13 * r
    p = (s0 + s1 * r4) + (s2 + s3 * r4) * (r4 * r4)
    ki = np.float64(shifted).view(np.int64) - _SHIFTER_BITS  # in [-1022, 1023]
    return p * np.int64((ki + 1023) << 52).view(np.float64)


@njit(fastmath=_REDUCE, **_opts)
def coupled(n: np.ndarray, u: np.ndarray, P: np.ndarray, y: np.ndarray) -> bool:
    """``y = P (u * n)`` (d,); True when every ``u_i, n_i >= 0`` (NaN fails) and ``y`` is
    finite (an inf or NaN anywhere in ``n, u, P`` reaches ``y``)."""
    d, k = P.shape
    ok = True
    for i in range(k):
        ok &= (u[i] >= 0.0) & (n[i] >= 0.0)
    for j in range(d):
        s = 0.0
        for i in range(k):
            s += P[j, i] * (u[i] * n[i])
        y[j] = s
        ok &= math.isfinite(s)
    return ok


@njit(fastmath=_REDUCE, **_opts)
def _exponent(u: np.ndarray, P: np.ndarray, y: np.ndarray, alpha: float, t: np.ndarray) -> None:
    """``t = -alpha W n = -alpha u * (P^T y)`` (k,) from ``y = P (u * n)``."""
    d, k = P.shape
    c = -alpha * y[0]
    for i in range(k):
        t[i] = P[0, i] * c
    for j in range(1, d):
        c = -alpha * y[j]
        for i in range(k):
            t[i] += P[j, i] * c
    for i in range(k):
        t[i] *= u[i]


@njit(fastmath=_REDUCE, **_opts)
def _coupled3(n: np.ndarray, u: np.ndarray, P: np.ndarray, y: np.ndarray) -> bool:
    """:func:`coupled` for ``d = 3`` in one pass."""
    k = n.shape[0]
    p0, p1, p2 = P[0], P[1], P[2]
    ok = True
    y0 = y1 = y2 = 0.0
    for i in range(k):
        ui, ni = u[i], n[i]
        ok &= (ui >= 0.0) & (ni >= 0.0)
        x = ui * ni
        y0 += p0[i] * x
        y1 += p1[i] * x
        y2 += p2[i] * x
    y[0], y[1], y[2] = y0, y1, y2
    return ok & math.isfinite(y0) & math.isfinite(y1) & math.isfinite(y2)


@njit(fastmath=_EXACT, **_opts)
def _sigmoid3_into(
    n: np.ndarray,
    u: np.ndarray,
    P: np.ndarray,
    y: np.ndarray,
    alpha: float,
    keep: float,
    gain: float,
    out: np.ndarray,
) -> None:
    """``out = keep n + gain / (1 + exp(-alpha u (P^T y)))`` for ``d = 3`` in one pass
    (:func:`_exponent` and :func:`_sigmoid_into` fused)."""
    p0, p1, p2 = P[0], P[1], P[2]
    c0, c1, c2 = -alpha * y[0], -alpha * y[1], -alpha * y[2]
    for i in range(n.shape[0]):
        t = u[i] * (p0[i] * c0 + p1[i] * c1 + p2[i] * c2)
        out[i] = keep * n[i] + gain / (1.0 + exp(t))


@njit(fastmath=_EXACT, **_opts)
def _sigmoid_into(n: np.ndarray, keep: float, gain: float, t: np.ndarray, out: np.ndarray) -> None:
    """``out = keep n + gain / (1 + exp(t))``. ``out`` must be a third array: when it overlaps
    ``n`` or ``t`` the compiled loop falls back from vector to scalar code (2x slower)."""
    for i in range(n.shape[0]):
        out[i] = keep * n[i] + gain / (1.0 + exp(t[i]))


@njit(fastmath=_REDUCE, **_opts)
def _normalise(x: np.ndarray) -> None:
    acc = 0.0
    for i in range(x.shape[0]):
        acc += x[i]
    inv = 1.0 / acc
    for i in range(x.shape[0]):
        x[i] *= inv


@njit(fastmath=_EXACT, **_opts)
def _logistic_into(t: np.ndarray) -> None:
    """``t = 1 / (1 + exp(t))``."""
    for i in range(t.shape[0]):
        t[i] = 1.0 / (1.0 + exp(t[i]))


@njit(fastmath=_REDUCE, **_opts)
def step_into(
    n: np.ndarray,
    u: np.ndarray,
    P: np.ndarray,
    alpha: float,
    keep: float,
    gain: float,
    out: np.ndarray,
) -> bool:
    """One step ``out = normalise(keep n + gain S(W n) / a)`` (``out`` is not ``n``).
    ``keep, gain = 1, a dt / (1 - dt)`` for ``dt < 1`` (the Euler step up to a positive factor),
    ``0, a`` for ``dt = 1``. False (``out`` untouched) on bad values."""
    d = P.shape[0]
    return _euler_step(
        n, u, P, alpha, keep, gain, np.empty(d), np.empty(0 if d == 3 else n.size), out
    )


@njit(fastmath=_REDUCE, **_opts)
def _euler_step(
    n: np.ndarray,
    u: np.ndarray,
    P: np.ndarray,
    alpha: float,
    keep: float,
    gain: float,
    y: np.ndarray,
    t: np.ndarray,
    out: np.ndarray,
) -> bool:
    """The body of :func:`step_into`; ``y`` (d,) and, unless ``d = 3``, ``t`` (k,) scratch."""
    if P.shape[0] == 3:
        if not _coupled3(n, u, P, y):
            return False
        _sigmoid3_into(n, u, P, y, alpha, keep, gain, out)
    else:
        if not coupled(n, u, P, y):
            return False
        _exponent(u, P, y, alpha, t)
        _sigmoid_into(n, keep, gain, t, out)
    _normalise(out)
    return True


@njit(fastmath=_REDUCE, **_opts)
def advance(
    n: np.ndarray,
    u: np.ndarray,
    P: np.ndarray,
    alpha: float,
    keep: float,
    gain: float,
    noise: np.ndarray,
    y: np.ndarray,
    t: np.ndarray,
    w: np.ndarray,
) -> bool:
    """``noise.shape[0]`` steps of :func:`step_into` on ``n`` (normalised, >= 0), in place,
    under ``u``; ``noise`` (m, k) is ``sigma`` times standard normals added after each step
    (clipped at 0, renormalised; all clipped: restart uniform), or (m, 0) for none. ``y`` (d,),
    ``t`` and ``w`` (k,) scratch. False, with ``n`` untouched, when ``u`` has a negative or NaN
    entry or a product is not finite."""
    m = noise.shape[0]
    k = n.shape[0]
    src, dst = n, w
    for s in range(m):
        if not _euler_step(src, u, P, alpha, keep, gain, y, t, dst):
            return False
        if noise.shape[1] == k:
            acc = 0.0
            for i in range(k):
                v = max(dst[i] + noise[s, i], 0.0)
                dst[i] = v
                acc += v
            if acc > 0.0:
                inv = 1.0 / acc
                for i in range(k):
                    dst[i] *= inv
            else:
                for i in range(k):
                    dst[i] = 1.0 / k
        src, dst = dst, src
    if m % 2 == 1:  # the result is in w
        for i in range(k):
            n[i] = w[i]
    return True


@njit(fastmath=_REDUCE, **_opts)
def tangent_sums(
    n: np.ndarray,
    u: np.ndarray,
    P: np.ndarray,
    alpha: float,
    y: np.ndarray,
    pv: np.ndarray,
    G: np.ndarray,
    t: np.ndarray,
) -> tuple[float, float]:
    """The O(k) sums of the tangent Jacobian: with ``r = 1 / (1 + exp(-alpha W n))`` and
    ``v = u r (1 - r)`` (``S' = a alpha r (1 - r)``): ``y = P (u n)`` (d,), ``pv = P v`` (d,),
    ``G = P diag(u v) P^T`` (d, d); returns ``(sum(r), sum(n))`` (``sum(r)`` NaN when a product
    is not finite or a value is negative or NaN). ``t`` (k,) scratch."""
    d, k = P.shape
    n_sum = 0.0
    for i in range(k):
        n_sum += n[i]
    if not coupled(n, u, P, y):
        return math.nan, n_sum
    _exponent(u, P, y, alpha, t)
    _logistic_into(t)  # r
    r_sum = 0.0
    for i in range(k):
        r = t[i]
        r_sum += r
        t[i] = u[i] * (r - r * r)  # v
    for j in range(d):
        s = 0.0
        for i in range(k):
            s += P[j, i] * t[i]
        pv[j] = s
    for i in range(k):
        t[i] *= u[i]  # u v
    for j in range(d):
        for m in range(j, d):
            s = 0.0
            for i in range(k):
                s += P[j, i] * P[m, i] * t[i]
            G[j, m] = s
            G[m, j] = s
    return r_sum, n_sum


@njit(fastmath=_EXACT, **_opts)
def dominant_tangent3(
    n: np.ndarray,
    u: np.ndarray,
    P: np.ndarray,
    a: float,
    alpha: float,
    y: np.ndarray,
    pv: np.ndarray,
    G: np.ndarray,
    t: np.ndarray,
) -> complex:
    """The dominant tangent eigenvalue for ``d = 3`` (``k > 4``): ``-beta + `` the dominant
    root of ``M = a alpha (G - y pv^T)``'s characteristic polynomial, or ``-beta`` (the
    ``k - 1 - d`` fold eigenvalue) when larger; ``beta = a sum(r) + 1 - sum(n)``. NaN on bad
    values or when ``sum(n)`` is not within ``SIMPLEX_ATOL`` of 1."""
    r_sum, n_sum = tangent_sums(n, u, P, alpha, y, pv, G, t)
    if not abs(n_sum - 1.0) <= SIMPLEX_ATOL:
        return complex(math.nan, 0.0)
    beta = a * r_sum + 1.0 - n_sum
    c = a * alpha
    m00, m01, m02 = (
        c * (G[0, 0] - y[0] * pv[0]),
        c * (G[0, 1] - y[0] * pv[1]),
        c * (G[0, 2] - y[0] * pv[2]),
    )
    m10, m11, m12 = (
        c * (G[1, 0] - y[1] * pv[0]),
        c * (G[1, 1] - y[1] * pv[1]),
        c * (G[1, 2] - y[1] * pv[2]),
    )
    m20, m21, m22 = (
        c * (G[2, 0] - y[2] * pv[0]),
        c * (G[2, 1] - y[2] * pv[1]),
        c * (G[2, 2] - y[2] * pv[2]),
    )
    tr = m00 + m11 + m22
    c2 = m00 * m11 - m01 * m10 + m00 * m22 - m02 * m20 + m11 * m22 - m12 * m21
    det = (
        m00 * (m11 * m22 - m12 * m21)
        - m01 * (m10 * m22 - m12 * m20)
        + m02 * (m10 * m21 - m11 * m20)
    )
    if not (math.isfinite(tr + c2 + det) and math.isfinite(beta)):
        return complex(math.nan, 0.0)
    lam = dominant_cubic_root(tr, c2, det) - beta
    if lam.real >= -beta:
        return lam
    return complex(-beta, 0.0)


@njit(fastmath=_EXACT, **_opts)
def _depressed_cubic(tr: float, c2: float, det: float) -> tuple[float, float, float, float, float]:
    """``lambda^3 - tr lambda^2 + c2 lambda - det`` as ``x^3 + A x + B`` (``lambda = x + sh``):
    returns ``sh, A, B``, the discriminant and ``2 sqrt(-A/3)``."""
    sh = tr / 3.0
    A = c2 - tr * tr / 3.0
    B = -2.0 * tr**3 / 27.0 + tr * c2 / 3.0 - det
    disc = (0.5 * B) ** 2 + (A / 3.0) ** 3
    rad = 2.0 * math.sqrt(-A / 3.0) if A < 0.0 else 0.0
    return sh, A, B, disc, rad


@njit(fastmath=_EXACT, **_opts)
def _cbrt(x: float) -> float:
    return math.copysign(abs(x) ** (1.0 / 3.0), x)


@njit(fastmath=_EXACT, **_opts)
def _cardano(A: float, B: float, disc: float) -> tuple[float, float, float]:
    """Real root and the complex pair ``re +- i im`` of ``x^3 + A x + B`` when ``disc > 0``."""
    sq = math.sqrt(disc)
    p1 = _cbrt(-0.5 * B + sq)
    p2 = _cbrt(-0.5 * B - sq)
    x1 = p1 + p2
    return x1, -0.5 * x1, 0.5 * math.sqrt(3.0) * (p1 - p2)


@njit(fastmath=_EXACT, **_opts)
def _newton_cubic(lam: complex, tr: float, c2: float, det: float) -> complex:  # or float
    """Two Newton steps on ``lambda^3 - tr lambda^2 + c2 lambda - det`` (real stays real)."""
    for _ in range(2):
        f = ((lam - tr) * lam + c2) * lam - det
        df = (3.0 * lam - 2.0 * tr) * lam + c2
        if df == 0:
            break
        lam -= f / df
    return lam


@njit(fastmath=_EXACT, **_opts)
def dominant_cubic_root(tr: float, c2: float, det: float) -> complex:
    """Largest-real-part root of ``lambda^3 - tr lambda^2 + c2 lambda - det`` (positive
    imaginary part for a pair): only the candidates for the maximum are computed and polished."""
    sh, A, B, disc, rad = _depressed_cubic(tr, c2, det)
    if disc > 0.0:  # one real root and a complex pair
        x1, re, im = _cardano(A, B, disc)
        lam1 = complex(_newton_cubic(x1 + sh, tr, c2, det), 0.0)
        pair = _newton_cubic(complex(re + sh, abs(im)), tr, c2, det)
        if lam1.real > pair.real or (lam1.real == pair.real and lam1.imag >= pair.imag):
            return lam1
        return pair
    if A * rad != 0.0:  # three real roots: the j = 0 one of the trigonometric form is the largest
        arg = max(-1.0, min(1.0, 3.0 * B / (A * rad)))
        return complex(_newton_cubic(rad * math.cos(math.acos(arg) / 3.0) + sh, tr, c2, det), 0.0)
    return complex(_newton_cubic(-_cbrt(B) + sh, tr, c2, det), 0.0)
