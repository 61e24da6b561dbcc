"""The paper's neural decision dynamics, exact and O(k): never builds the k x k coupling matrix.

Model (Methods of the paper; notation of ``docs/model.md``):

- ``k`` neurons, state ``n`` (k,) on the unit simplex (``n >= 0``, ``sum(n) = 1``).
- ``P`` (d, k): coupling directions, column ``i`` the unit vector of neuron ``i`` (``d = 3`` for
  body-frame rays from :mod:`companion.geometry`; ``d = 2`` for planar models; any ``d >= 1``).
- ``u`` (k,): evidence, finite and ``>= 0``. Coupling ``W(u) = U P^T P U`` with ``U = diag(u)``,
  applied as ``W n = u * (P^T (P (u * n)))``: rank <= d, O(k d).
- ``S(x) = a / (1 + exp(-alpha x))``, ``f(n) = -n + S(W n)``.
- Continuous time ``dn/dt = f - (1^T f) n`` (:func:`vector_field`); discrete time: Euler
  ``n_hat = (1 - dt) n + dt S(W n)``, then ``n = n_hat / sum(n_hat)`` (:func:`step`).
- Time is in the model's units (the neural time constant is 1). ``dt`` must be in (0, 1], so
  ``n_hat`` is a positive combination and the state cannot leave the simplex.

Coarse-grained K-target model (Methods, clustered inputs): ``P`` replaced by ``P_bar`` (d, K), the
unit vectors towards the K targets, and ``C = diag(|C_s|)`` multiplying ``S``; the evidence does not
enter (it is binary and absorbed into the clusters): :func:`coarse_vector_field`,
:func:`coarse_step`.

Decision modes: :func:`dominant_tangent_eigenvalue` is the eigenvalue with the largest real part
of the Jacobian of :func:`vector_field` restricted to the simplex's tangent space, with the
correct derivative ``S' = alpha S (1 - S/a)``; :func:`paper_lambda1` is the paper's printed
quantity, for comparison only. See ``docs/model.md`` for the derivation.

Every public function validates its inputs and raises :class:`companion.errors.InputError`
naming what was wrong and what is allowed. All arrays are float64.
"""

from __future__ import annotations

import cmath
import math

import numpy as np

from companion import kernels
from companion.errors import InputError
from companion.kernels import _cardano, _depressed_cubic, _newton_cubic

__all__ = [
    "NeuralPopulation",
    "coarse_dominant_tangent_eigenvalue",
    "coarse_step",
    "coarse_tangent_jacobian",
    "coarse_vector_field",
    "dominant_tangent_eigenvalue",
    "full_jacobian_dense",
    "paper_lambda1",
    "paper_sigmoid_derivative",
    "sigmoid",
    "sigmoid_derivative",
    "step",
    "tangent_basis",
    "tangent_eigenvalues_dense",
    "tangent_jacobian_dense",
    "vector_field",
]

# exp() of float64 overflows above ~709.78; arguments are clipped to this only when needed.
_EXP_LIMIT = 700.0
# Tolerance on sum(n) == 1 for the functions whose derivation needs n on the simplex.
_SIMPLEX_ATOL = kernels.SIMPLEX_ATOL


# --------------------------------------------------------------------------------------------
# validation


def _positive(name: str, value: float, upper: float | None = None) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError) as exc:
        raise InputError(f"{name} must be a positive number, got {value!r}") from exc
    if not math.isfinite(v) or v <= 0.0 or (upper is not None and v > upper):
        allowed = f"(0, {upper:g}]" if upper is not None else "> 0 and finite"
        raise InputError(f"{name} must be {allowed}, got {value!r}")
    return v


def _directions(P: np.ndarray, name: str = "P") -> np.ndarray:
    P = np.asarray(P)
    if P.ndim != 2 or P.shape[0] < 1 or P.shape[1] < 1:
        raise InputError(f"{name} must have shape (d, k) with d, k >= 1, got {P.shape}")
    P = np.ascontiguousarray(P, dtype=np.float64)
    if not np.all(np.isfinite(P)):
        raise InputError(f"{name} contains NaN or inf; directions must be finite unit vectors")
    return P


def _evidence(u: np.ndarray, k: int) -> tuple[np.ndarray, float]:
    """Validate evidence: shape (k,), finite, >= 0. Returns (u float64, max(u))."""
    u = np.asarray(u)
    if u.shape != (k,):
        raise InputError(f"evidence u must have shape ({k},) to match P (d, {k}), got {u.shape}")
    u = u.astype(np.float64, copy=False)
    u_min = float(u.min())  # NaN propagates through min and max
    u_max = float(u.max())
    if not (u_min >= 0.0 and u_max < math.inf):
        if np.isnan(u).any():
            what = "NaN"
        elif np.isinf(u).any():
            what = "inf"
        else:
            what = f"negative values (min {u_min:g})"
        raise InputError(f"evidence u contains {what}; evidence must be finite and >= 0")
    return u, u_max


def _state(n: np.ndarray, k: int, *, simplex: bool) -> np.ndarray:
    n = np.asarray(n)
    if n.shape != (k,):
        raise InputError(f"state n must have shape ({k},) to match P (d, {k}), got {n.shape}")
    n = n.astype(np.float64, copy=False)
    if not np.all(np.isfinite(n)):
        raise InputError("state n contains NaN or inf; the state must be finite")
    if simplex and (float(n.min()) < -_SIMPLEX_ATOL or abs(float(n.sum()) - 1.0) > _SIMPLEX_ATOL):
        raise InputError(
            f"state n must lie on the unit simplex (n >= 0, sum 1 within {_SIMPLEX_ATOL:g}), "
            f"got min {float(n.min()):g}, sum {float(n.sum()):.9g}"
        )
    return n


# --------------------------------------------------------------------------------------------
# the nonlinearity


def sigmoid(x: np.ndarray, a: float, alpha: float) -> np.ndarray:
    """``S(x) = a / (1 + exp(-alpha x))``, elementwise; never overflows (any finite ``x``)."""
    a = _positive("a", a)
    alpha = _positive("alpha", alpha)
    t = np.multiply(np.asarray(x, dtype=np.float64), -alpha)
    np.clip(t, -_EXP_LIMIT, _EXP_LIMIT, out=t)
    np.exp(t, out=t)
    t += 1.0
    return np.divide(a, t, out=t)


def sigmoid_derivative(x: np.ndarray, a: float, alpha: float) -> np.ndarray:
    """``S'(x) = alpha S (1 - S/a) = (a alpha / 4) sech^2(alpha x / 2)``, elementwise.

    Computed as ``a alpha e / (1 + e)^2`` with ``e = exp(-alpha |x|)`` (exact, no overflow).
    """
    a = _positive("a", a)
    alpha = _positive("alpha", alpha)
    e = np.exp(-alpha * np.abs(np.asarray(x, dtype=np.float64)))
    return a * alpha * e / (1.0 + e) ** 2


def paper_sigmoid_derivative(x: np.ndarray, a: float, alpha: float) -> np.ndarray:
    """The derivative printed in the paper's Jacobian, ``a alpha sech^2(alpha x)``. WRONG.

    For comparison with the paper only: the true derivative of ``S`` is
    :func:`sigmoid_derivative`, ``(a alpha / 4) sech^2(alpha x / 2)``; the printed one is 4x too
    large at ``x = 0`` and decays twice as fast.
    """
    a = _positive("a", a)
    alpha = _positive("alpha", alpha)
    e = np.exp(-2.0 * alpha * np.abs(np.asarray(x, dtype=np.float64)))
    return a * alpha * 4.0 * e / (1.0 + e) ** 2


# --------------------------------------------------------------------------------------------
# the full model


def _coupled_input(n: np.ndarray, u: np.ndarray, P: np.ndarray) -> np.ndarray:
    """``W(u) n = u * (P^T (P (u * n)))``, (k,), without forming W."""
    y = P @ (u * n)
    z = y @ P
    z *= u
    return z


def vector_field(n: np.ndarray, u: np.ndarray, P: np.ndarray, a: float, alpha: float) -> np.ndarray:
    """Continuous-time dynamics ``dn/dt = f - (1^T f) n``, ``f = -n + S(W(u) n)``.

    ``n`` (k,) finite (normally on the simplex), ``u`` (k,) evidence >= 0, ``P`` (d, k) unit
    coupling directions, ``a > 0`` saturation bound, ``alpha > 0`` slope. Returns (k,), in state
    units per model time unit; its components sum to ``(1^T f)(1 - 1^T n)`` (zero on the simplex).
    """
    P = _directions(P)
    k = P.shape[1]
    u, _ = _evidence(u, k)
    n = _state(n, k, simplex=False)
    f = sigmoid(_coupled_input(n, u, P), a, alpha)
    f -= n
    f -= f.sum() * n
    return f


def step(
    n: np.ndarray,
    u: np.ndarray,
    P: np.ndarray,
    a: float,
    alpha: float,
    dt: float,
    out: np.ndarray | None = None,
) -> np.ndarray:
    """One discrete update: ``n_hat = (1 - dt) n + dt S(W(u) n)``, ``n_new = n_hat / sum(n_hat)``.

    ``n`` (k,) a point of the simplex (finite, >= 0), ``u`` (k,) evidence >= 0, ``P`` (d, k),
    ``a, alpha > 0``, ``dt`` in (0, 1] model time units. Returns the new state (k,) float64,
    written into ``out`` if given (``out`` may not be ``n``). All-zero evidence is legal:
    ``S(0) = a/2`` for every neuron, so the state relaxes toward uniform.

    The update runs in one compiled kernel (:mod:`companion.kernels`) that also checks the
    values (a NaN/inf or a negative entry anywhere); the precise error message is built only on
    failure. For many steps under the same evidence use :class:`NeuralPopulation`.
    """
    P = _fast_directions(P)
    k = P.shape[1]
    u = np.ascontiguousarray(u, dtype=np.float64)
    n = np.ascontiguousarray(n, dtype=np.float64)
    if u.shape != (k,) or n.shape != (k,):
        raise InputError(
            f"u and n must have shape ({k},) to match P (d, {k}), got u {u.shape}, n {n.shape}"
        )
    a = _positive("a", a)
    alpha = _positive("alpha", alpha)
    dt = _positive("dt", dt, upper=1.0)
    if out is None:
        out = np.empty(k)
    elif type(out) is not np.ndarray or out.shape != (k,) or out.dtype != np.float64 or out is n:
        raise InputError(f"out must be a new float64 array of shape ({k},), not n")
    keep, gain = _euler_factors(a, dt)
    if not kernels.step_into(n, u, P, alpha, keep, gain, out):
        _raise_bad_values(n, u, P)
    return out


def _fast_directions(P: np.ndarray) -> np.ndarray:
    """``P`` as the kernels take it (float64, C-contiguous, 2-D); values are checked later."""
    if type(P) is np.ndarray and P.dtype == np.float64 and P.ndim == 2 and P.size:
        return np.ascontiguousarray(P)  # P itself when it is contiguous
    return _directions(P)


def _euler_factors(a: float, dt: float) -> tuple[float, float]:
    """``(keep, gain)`` with ``n_hat = keep n + gain S / a`` equal to the Euler step up to a
    positive factor (removed by the normalisation): ``(1, a dt / (1 - dt))``, or ``(0, a)`` at
    ``dt = 1``."""
    return (1.0, a * dt / (1.0 - dt)) if dt < 1.0 else (0.0, a)


def _raise_bad_values(n: np.ndarray, u: np.ndarray, P: np.ndarray, simplex: bool = False) -> None:
    """A kernel refused the values: name the culprit (the full checks raise)."""
    k = P.shape[1]
    _directions(P)
    _evidence(u, k)
    _state(n, k, simplex=simplex)
    if float(n.min()) < 0.0:
        raise InputError("state n must be >= 0 (a point of the simplex)")
    raise InputError("non-finite coupling P (u * n): evidence and state must be finite")


class NeuralPopulation:
    """Stateful population: owns the state, preallocated buffers, and sub-stepping per frame.

    ``P`` (d, k) coupling directions (copied), ``a, alpha > 0``, ``dt`` in (0, 1] (model time per
    sub-step), ``substeps >= 1`` (default sub-steps per :meth:`advance`), ``noise_sigma >= 0``:
    standard deviation of Gaussian noise added to the state after every sub-step (then clipped
    at 0 and renormalised, so the state stays on the simplex); needs ``rng``
    (a :class:`numpy.random.Generator`) when > 0.

    The state starts uniform (``1/k``). :meth:`advance` runs all its sub-steps in one compiled
    kernel (:mod:`companion.kernels`), with no allocation without noise; the numbers equal
    repeated :func:`step` to rounding. :attr:`state` and the array returned by :meth:`advance`
    are read-only *views*: they change on the next call; copy them to keep a history.
    """

    def __init__(
        self,
        P: np.ndarray,
        a: float,
        alpha: float,
        dt: float,
        substeps: int = 1,
        noise_sigma: float = 0.0,
        rng: np.random.Generator | None = None,
    ) -> None:
        self._P = _directions(P).copy()
        d, k = self._P.shape
        self.k = k
        self._d = d
        self.a = _positive("a", a)
        self.alpha = _positive("alpha", alpha)
        self.dt = _positive("dt", dt, upper=1.0)
        self.substeps = self._check_substeps(substeps)
        sigma = float(noise_sigma)
        if not math.isfinite(sigma) or sigma < 0.0:
            raise InputError(f"noise_sigma must be finite and >= 0, got {noise_sigma!r}")
        if sigma > 0.0 and not isinstance(rng, np.random.Generator):
            raise InputError("noise_sigma > 0 needs rng, a numpy.random.Generator (seeded)")
        self.noise_sigma = sigma
        self._rng = rng
        self._keep, self._gain = _euler_factors(self.a, self.dt)
        self._n = np.full(k, 1.0 / k)  # always normalised between calls
        self._u = np.zeros(k)
        self._u_next = np.empty(k)
        self._t = np.empty(k)
        self._w = np.empty(k)
        self._y = np.empty(d)
        self._pv = np.empty(d)
        self._G = np.empty((d, d))
        self._no_noise = [np.empty((m, 0)) for m in range(self.substeps + 1)]
        self._view = self._n.view()
        self._view.flags.writeable = False
        # compile the kernels (or load them from numba's cache) now, not in the first frame
        kernels.advance(
            self._n, self._u, self._P, 1.0, 1.0, 1.0, self._no_noise[0], self._y, self._t, self._w
        )
        self.dominant_tangent_eigenvalue()

    @staticmethod
    def _check_substeps(substeps: int) -> int:
        if isinstance(substeps, bool) or int(substeps) != substeps or int(substeps) < 1:
            raise InputError(f"substeps must be an integer >= 1, got {substeps!r}")
        return int(substeps)

    @property
    def P(self) -> np.ndarray:
        """(d, k) coupling directions (read-only view)."""
        v = self._P.view()
        v.flags.writeable = False
        return v

    @property
    def state(self) -> np.ndarray:
        """(k,) current state on the simplex (read-only view; changes on the next advance)."""
        return self._view

    @property
    def evidence(self) -> np.ndarray:
        """(k,) evidence of the last :meth:`advance` (read-only view; zeros before the first)."""
        v = self._u.view()
        v.flags.writeable = False
        return v

    def reset(self, n0: np.ndarray | None = None) -> None:
        """Set the state to uniform ``1/k`` (default) or to ``n0`` (k,), a point of the simplex."""
        if n0 is None:
            self._n.fill(1.0 / self.k)
        else:
            self._n[:] = _state(n0, self.k, simplex=True)
            np.maximum(self._n, 0.0, out=self._n)
            self._n /= self._n.sum()

    def reseed(self, rng: np.random.Generator) -> None:
        """Use ``rng`` for the state noise from now on (e.g. a freshly seeded generator)."""
        if not isinstance(rng, np.random.Generator):
            raise InputError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
        self._rng = rng

    def advance(self, u: np.ndarray, substeps: int | None = None) -> np.ndarray:
        """Integrate ``substeps`` (default: the constructor's) Euler+normalise steps under ``u``.

        ``u``: evidence, shape (k,) or any 2-D grid with k cells in row-major order (e.g.
        (rows, cols)), finite and >= 0. Returns the new state (read-only view). On bad evidence
        the state is left as it was and :class:`~companion.errors.InputError` says what was
        wrong.
        """
        m = self.substeps if substeps is None else self._check_substeps(substeps)
        u_arr = np.asarray(u)
        if u_arr.shape != (self.k,) and not (u_arr.ndim == 2 and u_arr.size == self.k):
            raise InputError(
                f"evidence u must have shape ({self.k},) or a 2-D grid of {self.k} cells, "
                f"got {u_arr.shape}"
            )
        if u_arr.dtype.kind not in "biuf":
            raise InputError(f"evidence u must be numeric, got dtype {u_arr.dtype}")
        u_next = self._u_next
        np.copyto(u_next, u_arr.reshape(self.k))
        if self.noise_sigma > 0.0:
            noise = self._rng.standard_normal((m, self.k))  # type: ignore[union-attr]
            noise *= self.noise_sigma
        else:
            noise = self._no_noise[m] if m < len(self._no_noise) else np.empty((m, 0))
        # the kernel checks u on its first pass, before it writes the state
        if not kernels.advance(
            self._n,
            u_next,
            self._P,
            self.alpha,
            self._keep,
            self._gain,
            noise,
            self._y,
            self._t,
            self._w,
        ):
            _evidence(u_next, self.k)
            raise InputError("non-finite coupling P (u * n): evidence must be finite")
        self._u, self._u_next = u_next, self._u
        return self._view

    def vector_field(self) -> np.ndarray:
        """:func:`vector_field` at the current state under the last evidence."""
        return vector_field(self._n, self._u, self._P, self.a, self.alpha)

    def dominant_tangent_eigenvalue(self) -> complex:
        """:func:`dominant_tangent_eigenvalue` at the current state under the last evidence,
        without re-validating the state and evidence the population owns and with no
        allocation."""
        if self.k <= self._d + 1:
            return dominant_tangent_eigenvalue(self._n, self._u, self._P, self.a, self.alpha)
        return _tangent_dominant(
            self._n, self._u, self._P, self.a, self.alpha, self._y, self._pv, self._G, self._t
        )


# --------------------------------------------------------------------------------------------
# decision modes: Jacobian restricted to the simplex's tangent space, O(k)


def _dominance_key(z: complex) -> tuple[float, float]:
    return (z.real, z.imag)


def _pick_dominant(eigs: np.ndarray) -> complex:
    """Largest real part; among a complex pair, the one with positive imaginary part."""
    vals = np.asarray(eigs, dtype=np.complex128).tolist()
    return complex(max(vals, key=_dominance_key))


def dominant_tangent_eigenvalue(
    n: np.ndarray,
    u: np.ndarray,
    P: np.ndarray,
    a: float,
    alpha: float,
) -> complex:
    """Dominant decision eigenvalue at ``n``: largest-real-part eigenvalue of the Jacobian of
    :func:`vector_field` restricted to the tangent space ``{v : 1^T v = 0}`` of the simplex.

    ``n`` (k,) on the simplex (sum 1 within 1e-6; the formula needs only that), ``u`` (k,)
    evidence >= 0, ``P`` (d, k).
    Units: 1 / model time. Positive real part = the current (undecided) state is unstable.

    O(k d^2 + d^3): with ``z = W n``, ``s = S(z)``, ``D = diag(S'(z))``, ``beta = 1 + 1^T f`` and
    ``Q = I - n 1^T``, the Jacobian is ``J = -beta I + n 1^T + Q D W``; on the tangent space the
    ``n 1^T`` term vanishes and ``Q D W = (Q D U P^T)(P U)`` has rank <= d with range inside the
    tangent space, so the tangent spectrum is ``-beta + eig(M)`` (M the d x d matrix
    ``P diag(u^2 S') P^T - (P (u n)) (P (u S'))^T``) plus ``-beta`` repeated ``k - 1 - d`` times.
    The sums run in one compiled kernel (:mod:`companion.kernels`). For ``k <= d + 1`` a dense
    solve is used (tiny). For ``k = 1`` there is no tangent space and ``-inf`` is returned
    (nothing to decide).
    """
    P = _fast_directions(P)
    d, k = P.shape
    u = np.ascontiguousarray(u, dtype=np.float64)
    n = np.ascontiguousarray(n, dtype=np.float64)
    a = _positive("a", a)
    alpha = _positive("alpha", alpha)
    if u.shape != (k,) or n.shape != (k,) or k <= d + 1:
        u, _ = _evidence(u, k)
        n = _state(n, k, simplex=True)
        if k == 1:
            return complex(-math.inf, 0.0)
        return _pick_dominant(tangent_eigenvalues_dense(n, u, P, a, alpha))
    return _tangent_dominant(
        n, u, P, a, alpha, np.empty(d), np.empty(d), np.empty((d, d)), np.empty(k)
    )


def _tangent_dominant(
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
    """The dominant tangent eigenvalue for ``k > d + 1`` and ``n`` on the simplex (scratch
    ``y, pv`` (d,), ``G`` (d, d), ``t`` (k,)). With ``r = 1 / (1 + exp(-alpha z))``:
    ``S = a r``, ``S' = a alpha r (1 - r)``, ``beta = 1 + 1^T S - 1^T n``."""
    if P.shape[0] == 3:
        lam = kernels.dominant_tangent3(n, u, P, a, alpha, y, pv, G, t)
        if not cmath.isfinite(lam):
            _raise_bad_values(n, u, P, simplex=True)
        return lam
    r_sum, n_sum = kernels.tangent_sums(n, u, P, alpha, y, pv, G, t)
    if not abs(n_sum - 1.0) <= _SIMPLEX_ATOL:
        _state(n, P.shape[1], simplex=True)
    beta = a * r_sum + 1.0 - n_sum
    eigs, _ = _tangent_tail(y.tolist(), pv.tolist(), G.tolist(), a, alpha, beta)
    if not (math.isfinite(beta) and all(cmath.isfinite(e) for e in eigs)):
        _raise_bad_values(n, u, P)
    return max([*eigs, complex(-beta)], key=_dominance_key)


def _tangent_tail(
    yl: list[float], pl: list[float], g: list[list[float]], a: float, alpha: float, beta: float
) -> tuple[list[complex], float]:
    """``M = a alpha (G - y p^T)`` in plain Python floats (numpy's per-call overhead dominates
    at this size); returns ``[-beta + dominant eig(M)]`` and ``beta``. (``d = 3`` runs compiled:
    :func:`companion.kernels.dominant_tangent3`.)"""
    d, c = len(yl), a * alpha
    M = [[c * (g[i][j] - yl[i] * pl[j]) for j in range(d)] for i in range(d)]
    if not all(math.isfinite(x) for row in M for x in row):
        return [complex(math.nan)], beta
    return [max(_small_eigvals(M), key=_dominance_key) - beta], beta


def _small_eigvals(M: np.ndarray | list[list[float]]) -> list[complex]:
    """Eigenvalues of a real d x d matrix; closed form for d <= 3 (numpy's eigvals costs tens of
    microseconds of overhead at this size), polished by Newton steps on the characteristic
    polynomial; ``numpy.linalg.eigvals`` for larger d."""
    m = M.tolist() if isinstance(M, np.ndarray) else M
    d = len(m)
    if d == 1:
        return [complex(m[0][0])]
    if d == 2:
        tr = m[0][0] + m[1][1]
        det = m[0][0] * m[1][1] - m[0][1] * m[1][0]
        disc = cmath.sqrt(0.25 * tr * tr - det)
        return [0.5 * tr + disc, 0.5 * tr - disc]
    if d != 3:
        return [complex(e) for e in np.linalg.eigvals(np.asarray(m, dtype=np.float64))]
    tr = m[0][0] + m[1][1] + m[2][2]
    c2 = (
        m[0][0] * m[1][1]
        - m[0][1] * m[1][0]
        + m[0][0] * m[2][2]
        - m[0][2] * m[2][0]
        + m[1][1] * m[2][2]
        - m[1][2] * m[2][1]
    )
    det = (
        m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1])
        - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
        + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0])
    )
    sh, A, B, disc, rad = _depressed_cubic(tr, c2, det)
    if disc > 0.0:  # one real root and a complex pair
        x1, re, im = _cardano(A, B, disc)
        # real Newton for the real root, complex Newton for one member of the pair only
        pair = _newton_cubic(complex(re + sh, abs(im)), tr, c2, det)
        return [complex(_newton_cubic(x1 + sh, tr, c2, det)), pair, pair.conjugate()]
    if A * rad != 0.0:  # three real roots (A * rad underflows to 0 for a near-triple root)
        arg = max(-1.0, min(1.0, 3.0 * B / (A * rad)))
        phi = math.acos(arg) / 3.0
        real = [rad * math.cos(phi - 2.0 * math.pi * j / 3.0) + sh for j in range(3)]
    else:  # triple root
        real = [-math.copysign(abs(B) ** (1.0 / 3.0), B) + sh] * 3
    return [complex(_newton_cubic(x, tr, c2, det)) for x in real]


def paper_lambda1(n: np.ndarray, u: np.ndarray, P: np.ndarray, a: float, alpha: float) -> complex:
    """The paper's lambda_1, for comparison only: the largest-real-part eigenvalue of the paper's
    printed ``J(n) = (I - n 1^T)(-I + a alpha diag(sech^2(alpha W n)) W) - (1^T f) I`` over all
    of R^k.

    Two things make it unsuitable as a decision signal (see docs/paper-corrections.md): the
    derivative ``a alpha sech^2(alpha x)`` is not the derivative of ``S`` (it should be
    ``(a alpha / 4) sech^2(alpha x / 2)``), and the spectrum includes the mode transverse to the
    simplex (left eigenvector ``1^T``, eigenvalue ``-(1^T f)``), which the dynamics never move
    along and which is often the largest. O(k d + d^3) via the rank <= d + 1 structure.
    """
    P = _directions(P)
    d, k = P.shape
    u, _ = _evidence(u, k)
    n = _state(n, k, simplex=False)
    a = _positive("a", a)
    alpha = _positive("alpha", alpha)
    z = _coupled_input(n, u, P)
    s = sigmoid(z, a, alpha)
    dsp = paper_sigmoid_derivative(z, a, alpha)
    beta = 1.0 + float(s.sum() - n.sum())
    if k <= d + 1:
        J = _jacobian_from_parts(n, u, P, dsp, beta)
        return _pick_dominant(np.linalg.eigvals(J))
    # J = -beta I + A B, A = [n, Q D U P^T] (k, d+1), B = [1^T; P U] (d+1, k): eig(B A) + -beta.
    n_sum = float(n.sum())
    us = u * dsp
    Pus = P @ us
    BA = np.empty((d + 1, d + 1))
    BA[0, 0] = n_sum
    BA[0, 1:] = (1.0 - n_sum) * Pus
    BA[1:, 0] = P @ (u * n)
    BA[1:, 1:] = (P * (u * us)) @ P.T - np.outer(BA[1:, 0], Pus)
    eigs = np.append(np.linalg.eigvals(BA) - beta, -beta)
    return _pick_dominant(eigs)


# --------------------------------------------------------------------------------------------
# dense references (small k: tests and diagnostics)


def _jacobian_from_parts(
    n: np.ndarray, u: np.ndarray, P: np.ndarray, dsig: np.ndarray, beta: float
) -> np.ndarray:
    k = n.shape[0]
    W = (P * u).T @ (P * u)
    Q = np.eye(k) - np.outer(n, np.ones(k))
    return -beta * np.eye(k) + np.outer(n, np.ones(k)) + Q @ (dsig[:, None] * W)


def full_jacobian_dense(
    n: np.ndarray,
    u: np.ndarray,
    P: np.ndarray,
    a: float,
    alpha: float,
    method: str = "exact",
    eps: float = 1e-6,
) -> np.ndarray:
    """(k, k) Jacobian of :func:`vector_field` over R^k, built densely (small k only).

    ``method="exact"`` uses the analytic form ``-beta I + n 1^T + (I - n 1^T) D W``;
    ``method="fd"`` uses central finite differences of :func:`vector_field` with step ``eps``.
    """
    P = _directions(P)
    k = P.shape[1]
    u, _ = _evidence(u, k)
    n = _state(n, k, simplex=False)
    if method == "fd":
        h = _positive("eps", eps)
        J = np.empty((k, k))
        for j in range(k):
            e = np.zeros(k)
            e[j] = h
            J[:, j] = (
                vector_field(n + e, u, P, a, alpha) - vector_field(n - e, u, P, a, alpha)
            ) / (2.0 * h)
        return J
    if method != "exact":
        raise InputError(f"method must be 'exact' or 'fd', got {method!r}")
    z = _coupled_input(n, u, P)
    s = sigmoid(z, a, alpha)
    beta = 1.0 + float(s.sum() - n.sum())
    return _jacobian_from_parts(n, u, P, sigmoid_derivative(z, a, alpha), beta)


def tangent_basis(k: int) -> np.ndarray:
    """(k, k-1) orthonormal basis of the simplex's tangent space ``{v : 1^T v = 0}``."""
    if int(k) != k or k < 1:
        raise InputError(f"k must be an integer >= 1, got {k!r}")
    k = int(k)
    if k == 1:
        return np.zeros((1, 0))
    # Householder reflector mapping e_1 to 1/sqrt(k): its other columns span 1-perp.
    v = np.full(k, 1.0 / math.sqrt(k))
    v[0] -= 1.0
    H = np.eye(k) - 2.0 * np.outer(v, v) / float(v @ v)
    return np.ascontiguousarray(H[:, 1:])


def _on_tangent(J: np.ndarray) -> np.ndarray:
    """(k-1, k-1) ``V^T J V`` of a (k, k) Jacobian, ``V = tangent_basis(k)``."""
    V = tangent_basis(J.shape[0])
    return V.T @ J @ V


def tangent_jacobian_dense(
    n: np.ndarray,
    u: np.ndarray,
    P: np.ndarray,
    a: float,
    alpha: float,
    method: str = "exact",
    eps: float = 1e-6,
) -> np.ndarray:
    """(k-1, k-1) Jacobian of :func:`vector_field` restricted to the simplex's tangent space,
    in the orthonormal basis :func:`tangent_basis` (``V^T J V``; exact because the tangent space
    is invariant under J when ``1^T n = 1``). ``n`` must lie on the simplex. Small k only.
    """
    P = _directions(P)
    k = P.shape[1]
    n = _state(n, k, simplex=True)
    return _on_tangent(full_jacobian_dense(n, u, P, a, alpha, method=method, eps=eps))


def tangent_eigenvalues_dense(
    n: np.ndarray, u: np.ndarray, P: np.ndarray, a: float, alpha: float, method: str = "exact"
) -> np.ndarray:
    """All k-1 tangent-space eigenvalues (complex), from a dense solve. Small k only."""
    return np.linalg.eigvals(tangent_jacobian_dense(n, u, P, a, alpha, method=method)).astype(
        np.complex128
    )


# --------------------------------------------------------------------------------------------
# coarse-grained K-target model


def _coarse_inputs(
    n: np.ndarray, P_bar: np.ndarray, C: np.ndarray, *, simplex: bool
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    P_bar = _directions(P_bar, "P_bar")
    K = P_bar.shape[1]
    C = np.asarray(C)
    if C.shape != (K,):
        raise InputError(f"C must have shape ({K},) to match P_bar (d, {K}), got {C.shape}")
    C = C.astype(np.float64, copy=False)
    if not (np.all(np.isfinite(C)) and float(C.min()) > 0.0):
        raise InputError("cluster weights C must be finite and > 0")
    return _state(n, K, simplex=simplex), P_bar, C


def coarse_vector_field(
    n: np.ndarray, P_bar: np.ndarray, C: np.ndarray, a: float, alpha: float
) -> np.ndarray:
    """Coarse-grained K-target dynamics ``dn/dt = f - (1^T f) n``, ``f = -n + C S(G n)``,
    ``G = P_bar^T P_bar``.

    ``n`` (K,) cluster activities (on the simplex), ``P_bar`` (d, K) unit vectors towards the
    targets (d = 2 or 3), ``C`` (K,) cluster sizes ``|C_s| > 0`` (all ones for the paper's
    equal-input benchmark model), ``a, alpha > 0``. Evidence does not enter (Methods: binary
    inputs, absorbed into ``C``). Returns (K,).
    """
    n, P_bar, C = _coarse_inputs(n, P_bar, C, simplex=False)
    G = P_bar.T @ P_bar
    f = C * sigmoid(G @ n, a, alpha) - n
    return f - f.sum() * n


def coarse_step(
    n: np.ndarray,
    P_bar: np.ndarray,
    C: np.ndarray,
    a: float,
    alpha: float,
    dt: float,
    noise: np.ndarray | None = None,
) -> np.ndarray:
    """One coarse-model update: ``n_hat = (1 - dt) n + dt C S(P_bar^T P_bar n) [+ noise]``,
    clipped at 0 when noise is given, then normalised to the simplex.

    ``n`` (K,) on the simplex, ``P_bar`` (d, K), ``C`` (K,) > 0, ``dt`` in (0, 1].
    ``noise``: optional (K,) additive perturbation of the state, drawn by the caller from a
    seeded generator (e.g. ``0.01 * rng.standard_normal(K)``). Returns a new (K,) array.
    """
    n, P_bar, C = _coarse_inputs(n, P_bar, C, simplex=False)
    if float(n.min()) < 0.0 or not float(n.sum()) > 0.0:
        raise InputError("state n must be >= 0 with a positive sum (a point of the simplex)")
    eta = None
    if noise is not None:
        eta = np.asarray(noise, dtype=np.float64)
        if eta.shape != n.shape or not np.all(np.isfinite(eta)):
            raise InputError(f"noise must be a finite array of shape {n.shape}, got {eta.shape}")
    return CoarseModel(C, a, alpha, dt).step(n, P_bar, eta)


def coarse_tangent_jacobian(
    n: np.ndarray, P_bar: np.ndarray, C: np.ndarray, a: float, alpha: float
) -> np.ndarray:
    """(K-1, K-1) Jacobian of :func:`coarse_vector_field` on the simplex's tangent space
    (basis :func:`tangent_basis`). ``n`` on the simplex."""
    n, P_bar, C = _coarse_inputs(n, P_bar, C, simplex=True)
    K = n.shape[0]
    G = P_bar.T @ P_bar
    z = G @ n
    s = sigmoid(z, a, alpha)
    Df = -np.eye(K) + (C * sigmoid_derivative(z, a, alpha))[:, None] * G
    f = C * s - n
    return _on_tangent((np.eye(K) - np.outer(n, np.ones(K))) @ Df - f.sum() * np.eye(K))


def coarse_dominant_tangent_eigenvalue(
    n: np.ndarray, P_bar: np.ndarray, C: np.ndarray, a: float, alpha: float
) -> complex:
    """Largest-real-part tangent eigenvalue of the coarse model (``-inf`` for K = 1)."""
    J = coarse_tangent_jacobian(n, P_bar, C, a, alpha)
    if J.shape[0] == 0:
        return complex(-math.inf, 0.0)
    return _pick_dominant(np.linalg.eigvals(J))


class CoarseModel:
    """The coarse-grained model with its constants checked once, for planners that step it every
    control cycle (the paper's 2-D benchmarks, K = 2-3 goals).

    ``C`` (K,) > 0 cluster weights, ``a``, ``alpha`` > 0, ``dt`` in (0, 1]. :meth:`step` is the
    one implementation of the update (:func:`coarse_step` validates its inputs and calls it);
    it does not re-validate the constants, and still checks the shapes of ``n`` and ``P_bar``,
    which change every call. ``P_bar`` (d, K) must hold unit vectors (the caller builds
    them). At this size numpy's per-call overhead (1.5-4 us a call) is the whole cost, so the
    update is one compiled kernel (:meth:`update_into`, a few microseconds a step with the call).
    """

    def __init__(self, C: np.ndarray, a: float, alpha: float, dt: float) -> None:
        C = np.asarray(C)
        if C.ndim != 1 or C.shape[0] < 1:
            raise InputError(f"C must be a non-empty 1-D array of cluster weights, got {C.shape}")
        C = np.ascontiguousarray(C, dtype=np.float64)
        if not (np.all(np.isfinite(C)) and float(C.min()) > 0.0):
            raise InputError("cluster weights C must be finite and > 0")
        C.setflags(write=False)
        self._C = C
        self._a = _positive("a", a)
        self._alpha = _positive("alpha", alpha)
        self._dt = _positive("dt", dt, upper=1.0)

    @property
    def K(self) -> int:
        return self._C.shape[0]

    @property
    def C(self) -> np.ndarray:
        """(K,) the cluster weights, float64, read-only."""
        return self._C

    @property
    def a(self) -> float:
        return self._a

    @property
    def alpha(self) -> float:
        return self._alpha

    @property
    def dt(self) -> float:
        return self._dt

    def step(self, n: np.ndarray, P_bar: np.ndarray, noise: np.ndarray | None = None) -> np.ndarray:
        """One update of the (K,) state ``n``; see :func:`coarse_step`. Returns a new array.

        A caller that steps every control cycle with float64 arrays it owns can call
        :meth:`update_into` with :attr:`C`, :attr:`a`, :attr:`alpha`, :attr:`dt` instead (no
        conversions, no new arrays; the same numbers).
        """
        K = self._C.shape[0]
        if n.shape != (K,) or P_bar.ndim != 2 or P_bar.shape[1] != K:
            raise InputError(
                f"n must have shape ({K},) and P_bar shape (d, {K}), got {n.shape}, {P_bar.shape}"
            )
        if noise is not None:
            noise = np.ascontiguousarray(noise, dtype=np.float64)
            if noise.shape != (K,):
                raise InputError(f"noise must have shape ({K},), got {noise.shape}")
        out = np.empty(K)
        P_bar = np.ascontiguousarray(P_bar, dtype=np.float64)
        n = np.ascontiguousarray(n, dtype=np.float64)
        self.update_into(n, P_bar, self._C, self._a, self._alpha, self._dt, noise, out, 1.0, None)
        return out

    @staticmethod
    @kernels.njit(nogil=True, error_model="numpy")  # no fastmath: every rounding as written
    def update_into(  # numba infers the types at the call; these are for the reader and mypy
        n: np.ndarray, P_bar: np.ndarray, C: np.ndarray, a: float, alpha: float, dt: float,
        noise: np.ndarray | None, out: np.ndarray, v0: float, v_out: np.ndarray | None,
    ) -> bool:  # fmt: skip
        """The update, compiled (numba), into ``out`` (K,), and the readout ``v0 P_bar out`` into
        ``v_out`` (d,) unless it is None; False (nothing written) if a shape is wrong.

        ``n`` (K,), ``P_bar`` (d, K), ``C`` (K,), ``noise`` (K,) or None, ``out`` (K,): float64;
        ``out`` may be ``n`` (``q`` uses all of ``n`` first; ``n_j`` is read before ``out_j`` is
        written). Operation order and rounding are those of the formula written out in plain
        Python floats: ``q = P_bar n`` summed exactly (Shewchuk's partials, as CPython's
        ``math.fsum``), ``z = P_bar^T q`` summed left to right, ``n_hat_j = (1 - dt) n_j +
        (dt C_j) S(z_j)`` with ``S(z) = a / (1 + exp(-alpha z))`` (exponent clipped to +-700),
        plus noise and clipped at 0, then divided by its left-to-right sum (uniform when that
        sum is <= 0); the readout sums left to right (as numpy's ``@`` did for the planner here,
        bit for bit), then scales by ``v0``.
        """
        d, K = P_bar.shape
        if n.shape[0] != K or C.shape[0] != K or out.shape[0] != K:
            return False
        if (noise is not None and noise.shape[0] != K) or (
            v_out is not None and v_out.shape[0] != d
        ):
            return False
        partials = np.empty(K)
        q = np.empty(d)
        for i in range(d):  # q_i = fsum_j(P_ij n_j): Shewchuk's partials, as CPython's math.fsum
            m = 0
            special = 0.0  # sum of the non-finite terms: inf/NaN propagate (math.fsum raises
            for j in range(K):  # on inf - inf and on an overflowing partial instead)
                x = P_bar[i, j] * n[j]
                if not math.isfinite(x):
                    special += x
                    continue
                kept = 0
                for p in range(m):
                    y = partials[p]
                    if abs(x) < abs(y):
                        x, y = y, x
                    hi = x + y
                    lo = y - (hi - x)
                    if lo != 0.0:
                        partials[kept] = lo
                        kept += 1
                    x = hi
                m = kept
                if x != 0.0:
                    partials[m] = x
                    m += 1
            hi = 0.0
            if m > 0:
                m -= 1
                hi = partials[m]
                lo = 0.0
                while m > 0:
                    x = hi
                    m -= 1
                    y = partials[m]
                    hi = x + y
                    lo = y - (hi - x)
                    if lo != 0.0:
                        break
                if m > 0 and (
                    (lo < 0.0 and partials[m - 1] < 0.0) or (lo > 0.0 and partials[m - 1] > 0.0)
                ):
                    y = lo * 2.0  # a half-way case rounded the wrong way: correct it
                    x = hi + y
                    if y == x - hi:
                        hi = x
            q[i] = hi if special == 0.0 else hi + special
        total = 0.0
        for j in range(K):
            z = 0.0
            for i in range(d):
                z += P_bar[i, j] * q[i]
            x = -alpha * z
            if x < -_EXP_LIMIT:  # as min(max(x, -700), 700); NaN stays NaN
                x = -_EXP_LIMIT
            if x > _EXP_LIMIT:
                x = _EXP_LIMIT
            v = (1.0 - dt) * n[j] + dt * C[j] * (a / (1.0 + math.exp(x)))
            if noise is not None:
                v = v + noise[j]
                if v < 0.0:  # as max(v, 0.0): -0.0 stays, NaN stays
                    v = 0.0
            out[j] = v
            total += v
        if total <= 0.0:
            for j in range(K):
                out[j] = 1.0 / K
        else:
            for j in range(K):
                out[j] = out[j] / total
        if v_out is not None:
            for i in range(d):
                v = 0.0
                for j in range(K):
                    v += P_bar[i, j] * out[j]
                v_out[i] = v0 * v
        return True
