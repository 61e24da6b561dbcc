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

from companion.errors import InputError

__all__ = [
    "NeuralPopulation",
    "coarse_dominant_tangent_eigenvalue",
    "coarse_step",
    "coarse_tangent_jacobian",
    "coarse_vector_field",
    "direction_products",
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
_SIMPLEX_ATOL = 1e-6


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


def _one_plus_exp_neg_alpha_wn(
    y: np.ndarray, yl: list[float], P: np.ndarray, u: np.ndarray, alpha: float, out: np.ndarray
) -> np.ndarray:
    """``1 + exp(-alpha W(u) n)`` (k,), written into ``out``, from ``y = P (u * n)`` (d,) and
    ``yl = y.tolist()``; ``y`` is overwritten. The hot kernel of :func:`step` and the tangent
    eigenvalue; ``out`` may be the buffer that held ``u * n``. The caller handles floating-point
    errors (``exp`` overflow gives ``inf``, the correct limit)."""
    for i, yi in enumerate(yl):  # y *= -alpha in Python floats (a ufunc call costs more)
        y[i] = yi * -alpha
    t = np.dot(y, P, out=out)
    t *= u  # t = -alpha W n
    np.exp(t, out=t)
    t += 1.0
    return t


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

    Validation is folded into the computation (one reduction over ``u`` and one over ``n``; a
    NaN/inf anywhere shows up in the d-vector ``P (u * n)``); the precise error message is built
    only on failure. For many steps under the same evidence use :class:`NeuralPopulation`.
    """
    P = _directions(P) if not (type(P) is np.ndarray and P.dtype == np.float64) else P
    if P.ndim != 2:
        raise InputError(f"P must have shape (d, k), got {P.shape}")
    k = P.shape[1]
    u = np.asarray(u, dtype=np.float64)
    n = np.asarray(n, dtype=np.float64)
    if u.shape != (k,) or n.shape != (k,):
        raise InputError(
            f"u and n must have shape ({k},) to match P (d, {k}), got u {u.shape}, n {n.shape}"
        )
    a = _positive("a", a)
    alpha = _positive("alpha", alpha)
    dt = _positive("dt", dt, upper=1.0)
    if out is None:
        out = np.empty(k)
    elif out.shape != (k,) or out.dtype != np.float64 or out is n:
        raise InputError(f"out must be a new float64 array of shape ({k},), not n")
    # one errstate for the whole kernel: bad input (0 * inf) is reported below as InputError, and
    # exp -> inf gives S = 0, the correct limit.
    with np.errstate(over="ignore", invalid="ignore"):
        x = u * n
        y = P @ x
        yl = y.tolist()
        if not (u.min() >= 0.0 and n.min() >= 0.0 and all(map(math.isfinite, yl))):
            _directions(P)
            _evidence(u, k)
            _state(n, k, simplex=False)
            raise InputError("state n must be >= 0 (a point of the simplex)")
        t = _one_plus_exp_neg_alpha_wn(y, yl, P, u, alpha, out=x)
    if dt < 1.0:
        # (1 - dt) n + dt S, up to a positive factor that the normalisation removes
        np.divide(a * dt / (1.0 - dt), t, out=t)
        np.add(n, t, out=out)
    else:
        np.divide(a, t, out=out)
    out /= out.sum()
    return out


class NeuralPopulation:
    """Stateful population: owns the state, preallocated buffers, and sub-stepping per frame.

    ``P`` (d, k) coupling directions (copied), ``a, alpha > 0``, ``dt`` in (0, 1] (model time per
    sub-step), ``substeps >= 1`` (default sub-steps per :meth:`advance`), ``noise_sigma >= 0``:
    standard deviation of Gaussian noise added to the state after every sub-step (then clipped
    at 0 and renormalised, so the state stays on the simplex); needs ``rng``
    (a :class:`numpy.random.Generator`) when > 0. ``dtype``: ``float64`` (default) or
    ``float32`` for the hot loop (faster ``exp``: about 1.5-2x per sub-step with evidence on
    every neuron; the state and the eigenvalue are still reported in float64, agreement with
    float64 about 1e-5 relative).

    The state starts uniform (``1/k``). :meth:`advance` validates the evidence once per call and
    runs the sub-steps with no allocation. Inside one call it carries the state unnormalised
    (``n_true = n / sigma``) and folds the ``1 - dt`` factor into the normalisation, which is
    exact algebra (the result equals repeated :func:`step` to rounding) and saves two passes
    over the array per sub-step; ``sigma`` comes out of the same matrix-vector product as
    ``P U n`` (a row of ones appended to ``P U``). :attr:`state` and the array returned by
    :meth:`advance` are read-only *views*: they change on the next call; copy them to keep a
    history.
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
        dtype: type | np.dtype = np.float64,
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
        dt_ = np.dtype(dtype)
        if dt_ not in (np.dtype(np.float64), np.dtype(np.float32)):
            raise InputError(f"dtype must be float64 or float32, got {dtype!r}")
        self.dtype = dt_
        self._n = np.full(k, 1.0 / k)  # float64 state, always normalised between calls
        self._u = np.zeros(k)
        self._u_max = 0.0
        self._mask = np.empty(k, dtype=bool)
        self._active: np.ndarray | None = None  # neurons with evidence, if the last call was sparse
        self._Pw = self._P.astype(dt_)  # P in the work dtype
        self._w = np.empty(k, dtype=dt_)  # work state (unnormalised inside advance)
        self._t = np.empty(k, dtype=dt_)
        # (d + 1) x m blocks [P U; 1] for m neurons (m = k on the dense path), flat so that the
        # first m columns are a contiguous block: one product gives P U w and sum(w)
        self._A = np.empty((d + 1) * k, dtype=dt_)
        self._y = np.empty(d + 1, dtype=dt_)
        self._ys = np.empty(d + 1, dtype=dt_)
        self._ua = np.empty(k, dtype=dt_)
        self._noise = np.empty(k, dtype=dt_) if sigma > 0.0 else None
        # |alpha (W n)_i| <= alpha max(u)^2 max|p|^2 on the simplex: below this bound exp cannot
        # overflow (float64 above 709.8, float32 above 88.7) and no errstate is needed
        self._p2max = float(np.max(np.einsum("ij,ij->j", self._P, self._P)))
        self._exp_safe = 700.0 if dt_ == np.dtype(np.float64) else 80.0
        # renormalise the unnormalised carry above this (far from the dtype's overflow)
        self._sigma_max = 1e30 if dt_ == np.dtype(np.float64) else 1e15
        self._view = self._n.view()
        self._view.flags.writeable = False
        self._PP: np.ndarray | None = None  # direction_products(P), built on first use
        self._Q: np.ndarray | None = None  # [P; PP]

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

    #: use the sparse path when at most this fraction of the neurons has non-zero evidence
    SPARSE_FRACTION = 0.5

    def advance(self, u: np.ndarray, substeps: int | None = None) -> np.ndarray:
        """Integrate ``substeps`` (default: the constructor's) Euler+normalise steps under ``u``.

        ``u``: evidence, shape (k,) or any 2-D grid with k cells in row-major order (e.g.
        (rows, cols)), finite and >= 0. Returns the new state (read-only view).

        When at most :attr:`SPARSE_FRACTION` of the neurons have evidence (and there is no
        noise), the sub-steps run over those neurons only: a neuron with ``u_i = 0`` has
        ``(W n)_i = 0`` and ``S = a/2`` exactly, so all of them receive the same increment,
        which is carried as one number and applied once per call. Exact algebra, O(m) per
        sub-step for m neurons with evidence, O(k) once per call.
        """
        m = self.substeps if substeps is None else self._check_substeps(substeps)
        u_arr = np.asarray(u)
        if u_arr.ndim == 2 and u_arr.size == self.k:
            u_arr = u_arr.reshape(self.k)
        u_arr, u_max = _evidence(u_arr, self.k)
        np.copyto(self._u, u_arr)
        self._u_max = u_max
        gain = self.a * self.dt / (1.0 - self.dt) if self.dt < 1.0 else self.a
        active = None
        if self._noise is None:
            mask = np.greater(self._u, 0.0, out=self._mask)
            if np.count_nonzero(mask) <= self.SPARSE_FRACTION * self.k:
                active = np.flatnonzero(mask)
        self._active = active
        # the exp argument is -alpha z - ln(gain sigma), sigma >= 1 without noise
        bound = self.alpha * u_max * u_max * self._p2max + max(0.0, -math.log(gain))
        if self._noise is None and bound < self._exp_safe:
            self._run(active, m, gain)
        else:
            with np.errstate(over="ignore"):  # exp -> inf gives S = 0, the correct limit
                self._run(active, m, gain)
        return self._view

    def _run(self, active: np.ndarray | None, m: int, gain: float) -> None:
        if active is None:
            self._advance_dense(m, gain)
        else:
            self._advance_sparse(active, m, gain)

    def _advance_dense(self, m: int, gain: float) -> None:
        d, k = self._d, self.k
        A = self._A.reshape(d + 1, k)
        u = self._u
        if self._ua.dtype != u.dtype:  # a same-dtype multiply is much cheaper than a mixed one
            u = self._ua
            np.copyto(u, self._u)
        np.multiply(self._Pw, u, out=A[:d])  # P U, once per frame
        A[d].fill(1.0)
        w, t, y, ys, noise = self._w, self._t, self._y, self._ys, self._noise
        np.copyto(w, self._n)
        neg_alpha, full_step, sigma_max = -self.alpha, self.dt >= 1.0, self._sigma_max
        for _ in range(m):
            np.dot(A, w, out=y)  # [P U w; sum(w)]
            vals = y.tolist()
            sigma = vals[d]
            c = neg_alpha / sigma
            if sigma > sigma_max:
                w /= sigma
                sigma = 1.0
            for i in range(d):
                ys[i] = vals[i] * c
            gs = gain * sigma
            ys[d] = -math.log(gs)
            # g S = 1 / (1/g + exp(-alpha z - ln g)), g = sigma dt/(1-dt): the row of ones in
            # A adds -ln g inside the same product, and a reciprocal is cheaper than a divide
            np.dot(ys, A, out=t)
            np.exp(t, out=t)
            t += 1.0 / gs
            np.reciprocal(t, out=t)  # sigma * dt/(1-dt) * S
            if full_step:
                w, t = t, w
            else:
                w += t
            if noise is not None:
                s = float(w.sum())
                self._rng.standard_normal(out=noise)  # type: ignore[union-attr]
                noise *= self.noise_sigma * s
                w += noise
                np.maximum(w, 0.0, out=w)
                if not float(w.sum()) > 0.0:  # every neuron clipped to zero: restart uniform
                    w.fill(1.0 / k)
        n = self._n
        np.copyto(n, w)
        n /= n.sum()
        if w is not self._w:  # dt == 1 swapped the buffers an odd number of times
            self._w, self._t = w, t

    def _advance_sparse(self, active: np.ndarray, m: int, gain: float) -> None:
        d, k = self._d, self.k
        n_act = active.size
        n_rest = k - n_act
        A = self._A[: (d + 1) * n_act].reshape(d + 1, n_act)
        B = A[:d]  # P U over the active neurons; A = [P U; 1]
        wa, ta, ua, y, ys = self._w[:n_act], self._t[:n_act], self._ua[:n_act], self._y, self._ys
        n = self._n
        np.take(self._Pw, active, axis=1, out=B)
        np.take(self._u, active, out=ua)
        B *= ua
        A[d].fill(1.0)
        np.take(n, active, out=wa)
        # inactive neurons: w_i = keep * n_i + off (the same keep and off for all of them);
        # their total is keep * rest + n_rest * off, rest = 1 - sum(n_active) (from the first
        # product: n is normalised between calls)
        rest = -1.0
        keep, off = 1.0, 0.0
        neg_alpha, full_step, sigma_max = -self.alpha, self.dt >= 1.0, self._sigma_max
        for _ in range(m):
            np.dot(A, wa, out=y)  # [P U w; sum(w)] over the active neurons
            vals = y.tolist()
            if rest < 0.0:
                rest = max(0.0, 1.0 - vals[d])
            sigma = vals[d] + keep * rest + n_rest * off
            c = neg_alpha / sigma
            if sigma > sigma_max:
                wa /= sigma
                keep, off, sigma = keep / sigma, off / sigma, 1.0
            for i in range(d):
                ys[i] = vals[i] * c
            gs = gain * sigma
            ys[d] = -math.log(gs)
            np.dot(ys, A, out=ta)  # -alpha z - ln g (see _advance_dense)
            np.exp(ta, out=ta)
            ta += 1.0 / gs
            np.reciprocal(ta, out=ta)
            inc = 0.5 * gs  # the same for every inactive neuron: S(0) = a/2
            if full_step:
                np.copyto(wa, ta)
                keep, off = 0.0, inc
            else:
                wa += ta
                off += inc
        if keep != 1.0:
            n *= keep
        n += off
        n[active] = wa
        n /= n.sum()

    def vector_field(self) -> np.ndarray:
        """:func:`vector_field` at the current state under the last evidence."""
        return vector_field(self._n, self._u, self._P, self.a, self.alpha)

    def dominant_tangent_eigenvalue(self) -> complex:
        """:func:`dominant_tangent_eigenvalue` at the current state under the last evidence.

        Same numbers (float64), without re-validating the state and evidence the population
        already owns; after a sparse :meth:`advance` the sums run over the neurons with
        evidence only (a neuron with ``u_i = 0`` adds ``S = a/2`` to ``beta`` and nothing to
        ``M``): O(m) for m neurons with evidence.
        """
        if self._PP is None:
            self._PP = direction_products(self._P)
            self._Q = np.concatenate([self._P, self._PP])  # [P; PP], constant
        d, k = self._d, self.k
        if k <= d + 1:
            return dominant_tangent_eigenvalue(
                self._n, self._u, self._P, self.a, self.alpha, PP=self._PP
            )
        active = self._active
        if active is None:
            n, u, P, PP, rest = self._n, self._u, self._P, self._PP, 0
        else:  # neurons with evidence only; [P; PP] gathered in one call
            Q = self._Q.take(active, axis=1)  # type: ignore[union-attr]
            n, u, P, PP = self._n[active], self._u[active], Q[:d], Q[d:]
            rest = k - active.size
        if self.alpha * self._u_max * self._u_max * self._p2max < 700.0:
            eigs, beta = _tangent_core(n, u, P, self.a, self.alpha, PP, 1.0, rest)
        else:
            with np.errstate(over="ignore"):
                eigs, beta = _tangent_core(n, u, P, self.a, self.alpha, PP, 1.0, rest)
        eigs.append(complex(-beta))
        return max(eigs, key=_dominance_key)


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
    PP: np.ndarray | None = None,
) -> complex:
    """Dominant decision eigenvalue at ``n``: largest-real-part eigenvalue of the Jacobian of
    :func:`vector_field` restricted to the tangent space ``{v : 1^T v = 0}`` of the simplex.

    ``n`` (k,) on the simplex (sum 1 within 1e-6; the formula needs only that), ``u`` (k,)
    evidence >= 0, ``P`` (d, k).
    Units: 1 / model time. Positive real part = the current (undecided) state is unstable.

    O(k d + d^3): with ``z = W n``, ``s = S(z)``, ``D = diag(S'(z))``, ``beta = 1 + 1^T f`` and
    ``Q = I - n 1^T``, the Jacobian is ``J = -beta I + n 1^T + Q D W``; on the tangent space the
    ``n 1^T`` term vanishes and ``Q D W = (Q D U P^T)(P U)`` has rank <= d with range inside the
    tangent space, so the tangent spectrum is ``-beta + eig(M)`` (M the d x d matrix
    ``P diag(u^2 S') P^T - (P (u n)) (P (u S'))^T``) plus ``-beta`` repeated ``k - 1 - d`` times.
    For ``k <= d`` a dense solve is used (tiny). For ``k = 1`` there is no tangent space and
    ``-inf`` is returned (nothing to decide). ``PP``: optional :func:`direction_products` of
    ``P``, precomputed once per geometry (saves a few microseconds per call).
    """
    if not (type(P) is np.ndarray and P.dtype == np.float64 and P.ndim == 2):
        P = _directions(P)
    d, k = P.shape
    u = np.asarray(u, dtype=np.float64)
    n = np.asarray(n, dtype=np.float64)
    a = _positive("a", a)
    alpha = _positive("alpha", alpha)
    if u.shape != (k,) or n.shape != (k,) or k <= d:
        u, _ = _evidence(u, k)
        n = _state(n, k, simplex=True)
        if k == 1:
            return complex(-math.inf, 0.0)
        return _pick_dominant(tangent_eigenvalues_dense(n, u, P, a, alpha))
    # cheap checks; NaN/inf anywhere make M non-finite, then the full checks name the culprit
    # (the derivation needs 1^T n = 1 only, not n >= 0, so the state's sign is not checked here)
    n_sum = float(n.sum())
    if not (u.min() >= 0.0 and abs(n_sum - 1.0) <= _SIMPLEX_ATOL):
        _evidence(u, k)
        _state(n, k, simplex=True)
    if PP is not None and (
        not isinstance(PP, np.ndarray)
        or PP.shape != (d * (d + 1) // 2, k)
        or PP.dtype != np.float64
    ):
        raise InputError(f"PP must be direction_products(P), shape ({d * (d + 1) // 2}, {k})")
    with np.errstate(invalid="ignore", over="ignore"):
        eigs, beta = _tangent_core(n, u, P, a, alpha, PP, n_sum)
    if not (all(cmath.isfinite(e) for e in eigs) and math.isfinite(beta)):
        _directions(P)
        _evidence(u, k)
        _state(n, k, simplex=True)
        raise InputError("non-finite Jacobian; inputs must be finite")
    if k - 1 > d:
        eigs.append(complex(-beta))
    return max(eigs, key=_dominance_key)


def direction_products(P: np.ndarray) -> np.ndarray:
    """``(d (d + 1) / 2, k)`` rows ``P[i] * P[j]`` for ``i <= j`` (row-major upper triangle).

    Precompute once per geometry and pass to :func:`dominant_tangent_eigenvalue` as ``PP``:
    the weighted Gram matrix ``sum_k w_k p_k p_k^T`` is then one matrix-vector product
    (a (d, k) x (k, d) matrix product costs 5-10x more here).
    """
    P = _directions(P)
    iu, ju = np.triu_indices(P.shape[0])
    return np.ascontiguousarray(P[iu] * P[ju])


def _tangent_core(
    n: np.ndarray,
    u: np.ndarray,
    P: np.ndarray,
    a: float,
    alpha: float,
    PP: np.ndarray | None = None,
    n_sum: float | None = None,
    rest: int = 0,
) -> tuple[list[complex], float]:
    """``[-beta + (dominant eigenvalue of M)]`` and ``beta``, for validated inputs, k > d.

    With ``r = 1 / (1 + exp(-alpha z))``: ``S = a r``, ``S' = a alpha r (1 - r)``,
    ``beta = 1 + 1^T S - 1^T n = a 1^T r`` on the simplex. ``n, u, P, PP`` may be restricted to
    the m neurons with evidence: each of the ``rest`` neurons without evidence adds ``r = 1/2``
    to ``beta`` and nothing to ``M``. The caller handles floating-point errors (``exp``
    overflow gives ``r = 0``, the correct limit).
    """
    x = u * n
    y = P @ x  # P U n
    yl = y.tolist()
    t = _one_plus_exp_neg_alpha_wn(y, yl, P, u, alpha, out=x)
    r = np.reciprocal(t, out=t)
    beta = a * (float(r.sum()) + 0.5 * rest) + 1.0 - (float(n.sum()) if n_sum is None else n_sum)
    v = r * r
    np.subtract(r, v, out=v)  # r (1 - r) = S' / (a alpha)
    v *= u
    Pv = P @ v  # P U S' / (a alpha)
    v *= u
    d = P.shape[0]
    if PP is None:
        Pw = P * v
        G = np.empty((d, d))  # sum_k v_k p_k p_k^T
        for i in range(d):  # d matrix-vector products: much cheaper here than one (d,k)x(k,d)
            np.dot(P, Pw[i], out=G[i])
        g = G.tolist()
    else:
        up = (PP @ v).tolist()  # upper triangle, row-major
        g = [[0.0] * d for _ in range(d)]
        pos = 0
        for i in range(d):
            for j in range(i, d):
                g[i][j] = g[j][i] = up[pos]
                pos += 1
    return _tangent_tail(yl, Pv.tolist(), g, a, alpha, beta)


def _tangent_tail(
    yl: list[float], pl: list[float], g: list[list[float]], a: float, alpha: float, beta: float
) -> tuple[list[complex], float]:
    """``M = a alpha (G - y p^T)`` in plain Python floats (numpy's per-call overhead dominates
    at this size); returns ``[-beta + dominant eig(M)]`` and ``beta``."""
    d, c = len(yl), a * alpha
    if d == 3:  # unrolled: only the characteristic polynomial is needed
        y0, y1, y2 = yl
        p0, p1, p2 = pl
        (g00, g01, g02), (g10, g11, g12), (g20, g21, g22) = g
        m00, m01, m02 = c * (g00 - y0 * p0), c * (g01 - y0 * p1), c * (g02 - y0 * p2)
        m10, m11, m12 = c * (g10 - y1 * p0), c * (g11 - y1 * p1), c * (g12 - y1 * p2)
        m20, m21, m22 = c * (g20 - y2 * p0), c * (g21 - y2 * p1), c * (g22 - y2 * p2)
        tr = m00 + m11 + m22
        c2 = m00 * m11 - m01 * m10 + m00 * m22 - m02 * m20 + m11 * m22 - m12 * m21
        det = (
            m00 * (m11 * m22 - m12 * m21)
            - m01 * (m10 * m22 - m12 * m20)
            + m02 * (m10 * m21 - m11 * m20)
        )
        if not math.isfinite(tr + c2 + det):  # a NaN/inf entry reaches c2 or det
            return [complex(math.nan)], beta
        return [_dominant_cubic_root(tr, c2, det) - beta], beta
    M = [[c * (g[i][j] - yl[i] * pl[j]) for j in range(d)] for i in range(d)]
    if not all(math.isfinite(x) for row in M for x in row):
        return [complex(math.nan)], beta
    return [max(_small_eigvals(M), key=_dominance_key) - beta], beta


def _dominant_cubic_root(tr: float, c2: float, det: float) -> complex:
    """Largest-real-part root of ``lambda^3 - tr lambda^2 + c2 lambda - det`` (positive
    imaginary part for a pair): only the candidates for the maximum are computed and polished."""
    sh, A, B, disc, rad = _depressed_cubic(tr, c2, det)
    if disc > 0.0:  # one real root and a complex pair
        x1, re, im = _cardano(A, B, disc)
        lam1 = complex(_newton_cubic(x1 + sh, tr, c2, det))
        pair = _newton_cubic(complex(re + sh, abs(im)), tr, c2, det)
        return max(lam1, pair, key=_dominance_key)
    if A * rad != 0.0:  # three real roots: the j = 0 one of the trigonometric form is the largest
        arg = max(-1.0, min(1.0, 3.0 * B / (A * rad)))
        return complex(_newton_cubic(rad * math.cos(math.acos(arg) / 3.0) + sh, tr, c2, det))
    return complex(_newton_cubic(-math.copysign(abs(B) ** (1.0 / 3.0), B) + sh, tr, c2, det))


def _depressed_cubic(tr: float, c2: float, det: float) -> tuple[float, float, float, float, float]:
    """``lambda^3 - tr lambda^2 + c2 lambda - det`` as ``x^3 + A x + B`` (``lambda = x + sh``):
    returns ``sh, A, B``, the discriminant and ``2 sqrt(-A/3)``."""
    sh = tr / 3.0
    A = c2 - tr * tr / 3.0
    B = -2.0 * tr**3 / 27.0 + tr * c2 / 3.0 - det
    disc = (0.5 * B) ** 2 + (A / 3.0) ** 3
    rad = 2.0 * math.sqrt(-A / 3.0) if A < 0.0 else 0.0
    return sh, A, B, disc, rad


def _cardano(A: float, B: float, disc: float) -> tuple[float, float, float]:
    """Real root and the complex pair ``re +- i im`` of ``x^3 + A x + B`` when ``disc > 0``."""
    sq = math.sqrt(disc)
    p1 = math.copysign(abs(-0.5 * B + sq) ** (1.0 / 3.0), -0.5 * B + sq)
    p2 = math.copysign(abs(-0.5 * B - sq) ** (1.0 / 3.0), -0.5 * B - sq)
    x1 = p1 + p2
    return x1, -0.5 * x1, 0.5 * math.sqrt(3.0) * (p1 - p2)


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


def _newton_cubic(lam, tr: float, c2: float, det: float):  # noqa: ANN001, ANN202 - float|complex
    """Two Newton steps on ``lambda^3 - tr lambda^2 + c2 lambda - det`` (real stays real)."""
    for _ in range(2):
        f = ((lam - tr) * lam + c2) * lam - det
        df = (3.0 * lam - 2.0 * tr) * lam + c2
        if df == 0:
            break
        lam -= f / df
    return lam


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
    them). At this size numpy's per-call overhead (a few microseconds) is the whole cost, so the
    update runs on plain Python floats.
    """

    def __init__(self, C: np.ndarray, a: float, alpha: float, dt: float) -> None:
        C = np.asarray(C)
        if C.ndim != 1 or C.shape[0] < 1:
            raise InputError(f"C must be a non-empty 1-D array of cluster weights, got {C.shape}")
        C = C.astype(np.float64)
        if not (np.all(np.isfinite(C)) and float(C.min()) > 0.0):
            raise InputError("cluster weights C must be finite and > 0")
        self._C = C.tolist()
        self._a = _positive("a", a)
        self._alpha = _positive("alpha", alpha)
        self._dt = _positive("dt", dt, upper=1.0)

    @property
    def K(self) -> int:
        return len(self._C)

    def step(self, n: np.ndarray, P_bar: np.ndarray, noise: np.ndarray | None = None) -> np.ndarray:
        """One update of the (K,) state ``n``; see :func:`coarse_step`. Returns a new array."""
        K = len(self._C)
        if n.shape != (K,) or P_bar.ndim != 2 or P_bar.shape[1] != K:
            raise InputError(
                f"n must have shape ({K},) and P_bar shape (d, {K}), got {n.shape}, {P_bar.shape}"
            )
        nl = n.tolist()
        rows = P_bar.tolist()
        q = [math.fsum(r * m for r, m in zip(row, nl, strict=True)) for row in rows]  # P n
        a, alpha, dt = self._a, self._alpha, self._dt
        n_hat = []
        for j in range(K):
            z = sum(row[j] * qi for row, qi in zip(rows, q, strict=True))  # (P^T P n)_j
            x = min(max(-alpha * z, -_EXP_LIMIT), _EXP_LIMIT)
            n_hat.append((1.0 - dt) * nl[j] + dt * self._C[j] * (a / (1.0 + math.exp(x))))
        if noise is not None:
            n_hat = [max(v + e, 0.0) for v, e in zip(n_hat, noise.tolist(), strict=True)]
        total = sum(n_hat)
        if total <= 0.0:
            return np.full(K, 1.0 / K)
        return np.array(n_hat) / total
