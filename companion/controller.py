"""The neural controller: evidence map in, body-frame (FRD) velocity and yaw-rate command out.

Per frame (``NeuralController.update``):

1. **Evidence per neuron.** ``evidence_cells="equal_angle"`` (default): the ``H x W`` evidence
   map integrated over ``rows x cols`` cells uniform in azimuth and elevation, each cell's value
   the solid-angle-weighted mean of its pixels (:class:`companion.geometry.SolidAngleResampler`),
   so a target's drive does not depend on where it sits in the image; the neurons' rays are the
   cells' centres. ``"pixels"``: area averaging (OpenCV ``INTER_AREA``, identical to
   :class:`companion.geometry.AreaDownsampler`) with the camera's own pixel rays.
2. **Gain.** ``u = g * u_pop``. ``gain_mode="adaptive"`` (default) sets
   ``g^2 = alpha_eff / (alpha * u_max * sum_i u_i n_i)`` from the state before the frame, so the
   two-option reduction always has the effective slope ``alpha_eff`` whatever the target size
   and distance (see :mod:`companion.fov`); ``"fixed"`` uses ``evidence_gain``.
3. **Dynamics.** ``substeps`` Euler + normalise steps of the paper's model, coupled through the
   *virtual* widened rays (``kappa``), then the dominant tangent eigenvalue at the new state.
4. **Threshold.** ``threshold_mode="background"`` (default): the mean activity of zero-evidence
   neurons (measured; analytic ``S(0) / sum S`` when the target fills the view) plus the larger
   of ``threshold_margin`` times it and ``threshold_sigmas`` standard deviations of it (the
   latter only with state noise, where background neurons scatter); the weights are the
   activity above it, ``w = max(n - thr, 0)`` (continuous: no jump when a neuron crosses).
   ``"centre"`` is the paper's literal rule (the centre pixel's activity, ``w = n`` where
   ``n > n_centre``); it deadlocks on a centred target.
5. **Velocity.** Direction ``d = P w / |P w|`` along the TRUE rays; speed
   ``speed_m_s * |P w| / sum(w)`` (the activity-weighted mean direction: slower when activity is
   split between far-apart options) times ``undecided_speed_factor`` while undecided.
6. **Yaw.** PD on the azimuth of ``d``: ``yawspeed = kp e + kd de/dt``, limited; positive to the
   right (FRD, clockwise seen from above).
7. **Decision events** from :class:`companion.decision.DecisionDetector`, fed with the
   eigenvalue (per model time unit; the detector divides it by ``c``) and the options (clusters
   of above-threshold activity with their bearings and shares): ``Indecision``, ``Commitment``
   (naming the chosen option) and ``Reversal`` (a change of mind after a commitment), in
   :attr:`NeuralController.last_events`; the output's ``committed_now`` / ``reversed_now`` flag
   the update where they happened.

All-zero evidence (nothing above ``evidence_floor``) gives the zero command and phase
``NO_EVIDENCE``; for ``dropout_hold_s`` after the last frame with evidence the neural state is
held (a dropped frame would otherwise relax it almost to uniform and the robot could re-decide
for the other target), then the dynamics run again and the state relaxes. Bad evidence (NaN,
inf, negative, wrong shape) raises :class:`companion.errors.InputError`.
"""

from __future__ import annotations

import functools
import math
from typing import TYPE_CHECKING, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

from companion.decision import (
    Commitment,
    DecisionConfig,
    DecisionDetector,
    DecisionEvent,
    Option,
    Reversal,
)
from companion.errors import InputError
from companion.types import ControllerOutput, DecisionPhase, VelocityCommand

if TYPE_CHECKING:
    from companion.geometry import SolidAngleResampler

__all__ = ["ControllerConfig", "NeuralController"]


class ControllerConfig(BaseModel):
    """Everything the controller needs; embedded in the service config under ``controller:``.

    Units are in the field names and descriptions. Model time: the neural dynamics' own time
    unit (the neuron time constant is 1); ``dt * substeps`` model time units pass per frame.
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    # --- evidence input and population geometry ---
    evidence_height: int = Field(144, ge=1, le=8192, description="Evidence map rows H (px).")
    evidence_width: int = Field(256, ge=1, le=8192, description="Evidence map columns W (px).")
    rows: int = Field(36, ge=1, le=1024, description="Population grid rows (neurons).")
    cols: int = Field(64, ge=1, le=1024, description="Population grid columns (neurons).")
    camera_model: Literal["pinhole", "equiangular"] = Field(
        "pinhole", description="Ray model of the camera: pinhole (rectified) or equiangular."
    )
    hfov_deg: float = Field(
        90.0, gt=0.0, lt=180.0, description="Horizontal field of view (deg), (0, 180)."
    )
    vfov_deg: float | None = Field(
        None,
        gt=0.0,
        lt=180.0,
        description="Vertical field of view (deg), (0, 180); None = square pixels "
        "(pinhole: 2 atan(tan(hfov/2) H/W); equiangular: hfov H/W).",
    )
    mount_pitch_deg: float = Field(
        0.0, ge=-90.0, le=90.0, description="Camera tilt above body forward (deg, + up), -90..90."
    )
    evidence_cells: Literal["equal_angle", "pixels"] = Field(
        "equal_angle",
        description="How evidence pixels become neurons. equal_angle: one neuron per cell of a "
        "grid uniform in azimuth and elevation over the view, its evidence the "
        "solid-angle-weighted mean of the pixels inside (a target drives the population the "
        "same wherever it sits in the image); pixels: area averaging of image pixels (on a "
        "pinhole, edge pixels are narrower in angle, so a target near the edge covers more "
        "neurons and gains weight).",
    )

    # --- neural dynamics ---
    c: float = Field(
        8.0,
        gt=0.0,
        le=1e4,
        description="Saturation bound times population size: a = c / k. Sets only the neural "
        "time scale (rates ~ c/2 per model time). (0, 1e4].",
    )
    alpha: float = Field(6.0, gt=0.0, le=1e3, description="Sigmoid slope alpha, (0, 1e3].")
    gain_mode: Literal["adaptive", "fixed"] = Field(
        "adaptive",
        description="adaptive: g^2 = alpha_eff / (alpha u_max sum(u n)) every frame, so the "
        "decision separation is theta*(alpha_eff)/kappa for any target size; fixed: g = "
        "evidence_gain.",
    )
    alpha_eff: float = Field(
        6.0,
        gt=2.0,
        le=100.0,
        description="Adaptive mode: effective two-option slope alpha g^2 s (> 2 for a pitchfork; "
        "5.87 gives the narrowest decision angle, larger values decide later). (2, 100].",
    )
    evidence_gain: float = Field(
        1.0, gt=0.0, le=1e3, description="Fixed mode: evidence gain g (u = g * evidence)."
    )
    gain_min: float = Field(0.1, gt=0.0, description="Adaptive mode: lower limit of g.")
    gain_max: float = Field(100.0, gt=0.0, description="Adaptive mode: upper limit of g.")
    kappa: float = Field(
        2.0,
        ge=1.0,
        le=10.0,
        description="Virtual widening: coupling uses rays at kappa times their angle off the "
        "optical axis (1 = the paper's literal geometry). 1..10, and kappa * (largest ray angle "
        "off axis) <= 180 deg.",
    )
    kappa_vertical: float | None = Field(
        3.0,
        ge=1.0,
        le=10.0,
        description="Virtual widening along the image's vertical (None = kappa: isotropic). "
        "Vertically separated pairs decide at theta*(alpha_eff)/kappa_vertical (41.5 deg at "
        "the default 3, inside the default camera's 58.7 deg vertical FOV; kappa 2 would give "
        "62.2 deg, outside it). 1..10.",
    )
    dt: float = Field(0.25, gt=0.0, le=1.0, description="Euler step (model time units), (0, 1].")
    substeps: int = Field(3, ge=1, le=100, description="Neural sub-steps per frame, 1..100.")
    noise_sigma: float = Field(
        1e-4,
        ge=0.0,
        le=1.0,
        description="Std of Gaussian noise added to the state after every sub-step (state "
        "units; the state sums to 1). The default 1e-4 breaks ties: without noise an exactly "
        "symmetric scene picks the same side every time, and with 1e-5 the SITL's JPEG "
        "artefacts (one or two pixels more on one side) still decided 25 of 28 flights; 1e-4 "
        "is below a quarter of the background activity 1/k on the default grid (1/2304 = "
        "4.3e-4). 0 = none. 0..1.",
    )
    noise_seed: int | None = Field(
        None, description="Seed of the noise generator (None: OS); reset(seed) reseeds."
    )
    dropout_hold_s: float = Field(
        1.0,
        ge=0.0,
        le=60.0,
        description="With no evidence (nothing above evidence_floor) the neural state is held, "
        "not advanced, for this long after the last frame with evidence, so a dropped frame "
        "does not erase the decision (zero evidence relaxes the state almost to uniform within "
        "one frame); after it the state relaxes. 0 = always advance. 0..60 s.",
    )

    # --- threshold / background ---
    threshold_mode: Literal["background", "centre"] = Field(
        "background",
        description="background: adaptive background estimate (default); centre: the paper's "
        "literal centre-pixel rule (deadlocks on a centred target; for comparison only).",
    )
    evidence_floor: float = Field(
        0.02,
        ge=0.0,
        description="Population evidence at or below this counts as background (evidence units; "
        "0..1 for an HSV mask). No cell above it = NO_EVIDENCE.",
    )
    threshold_margin: float = Field(
        0.02,
        ge=0.0,
        le=1.0,
        description="Threshold = background activity * (1 + margin). 0..1.",
    )
    threshold_sigmas: float = Field(
        3.0,
        ge=0.0,
        le=100.0,
        description="Threshold is at least the background mean plus this many standard "
        "deviations of the background activity (matters with state noise). 0..100.",
    )
    min_option_share: float = Field(
        0.05,
        ge=0.0,
        lt=1.0,
        description="A cluster of above-threshold activity counts as an option if it holds at "
        "least this share of the above-threshold activity. [0, 1).",
    )

    # --- velocity ---
    speed_m_s: float = Field(1.0, ge=0.0, le=30.0, description="Speed setting (m/s), 0..30.")
    undecided_speed_factor: float = Field(
        1.0,
        ge=0.0,
        le=1.0,
        description="Speed multiplier while undecided (several options active), 0..1.",
    )
    vertical: bool = Field(
        True, description="Command the down component (False: horizontal plane only)."
    )

    # --- yaw PD ---
    yaw_kp: float = Field(
        1.5, ge=0.0, le=100.0, description="Yaw P gain ((deg/s) per deg of azimuth error)."
    )
    yaw_kd: float = Field(
        0.05, ge=0.0, le=100.0, description="Yaw D gain ((deg/s) per (deg/s) of error rate)."
    )
    yaw_rate_limit_deg_s: float = Field(
        60.0, gt=0.0, le=720.0, description="Yaw-rate command limit (deg/s), (0, 720]."
    )

    decision: DecisionConfig = Field(default_factory=DecisionConfig)

    def with_overrides(self, **changes: object) -> ControllerConfig:
        """A validated copy with ``changes`` applied (``model_copy(update=...)`` would skip
        validation); raises pydantic's ValidationError naming the bad field and its range."""
        data = self.model_dump()
        for key, value in changes.items():
            if key == "decision" and isinstance(value, dict):
                value = {**data["decision"], **value}
            data[key] = value
        return type(self).model_validate(data)

    @model_validator(mode="after")
    def _check(self) -> ControllerConfig:
        if self.gain_min > self.gain_max:
            raise ValueError(f"gain_min ({self.gain_min}) must be <= gain_max ({self.gain_max})")
        if self.rows * self.cols < 2:
            raise ValueError("the population needs at least 2 neurons (rows * cols >= 2)")
        if self.rows > self.evidence_height or self.cols > self.evidence_width:
            raise ValueError(
                f"population {self.rows}x{self.cols} must not exceed the evidence map "
                f"{self.evidence_height}x{self.evidence_width}"
            )
        from companion.fov import virtual_rays

        P, axis = _rays(self)
        try:
            virtual_rays(P, self.kappa, axis, self.kappa_vertical)
        except InputError as exc:
            raise ValueError(f"{exc} (for this camera)") from exc
        return self


def _rays(cfg: ControllerConfig) -> tuple[np.ndarray, np.ndarray]:
    """True body rays (3, k) of the neurons and the optical axis (3,) for the configured camera
    (``evidence_cells="equal_angle"``: the centres of the equal-angle cells)."""
    from companion.geometry import (
        camera_mount_rotation,
        camera_vfov_deg,
        equiangular_rays,
        pinhole_rays,
    )

    R = camera_mount_rotation(pitch_deg=cfg.mount_pitch_deg)
    if cfg.evidence_cells == "equal_angle":
        v = camera_vfov_deg(
            cfg.camera_model, cfg.evidence_width, cfg.evidence_height, cfg.hfov_deg, cfg.vfov_deg
        )
        P = equiangular_rays(cfg.cols, cfg.rows, cfg.hfov_deg, v, R_body_cam=R)
    else:
        fn = pinhole_rays if cfg.camera_model == "pinhole" else equiangular_rays
        P = fn(cfg.cols, cfg.rows, cfg.hfov_deg, cfg.vfov_deg, R_body_cam=R)
    return P, R @ np.array([0.0, 0.0, 1.0])


@functools.lru_cache(maxsize=16)
def _resampler(
    model: str, h: int, w: int, rows: int, cols: int, hfov: float, vfov: float | None
) -> SolidAngleResampler:
    from companion.geometry import SolidAngleResampler

    return SolidAngleResampler(model, (h, w), rows, cols, hfov, vfov)


class NeuralController:
    """Stateful controller; construct with :meth:`from_config`. Not thread-safe."""

    def __init__(self, config: ControllerConfig) -> None:
        from companion.dynamics import NeuralPopulation
        from companion.fov import virtual_rays

        self.config = cfg = config
        self.k = cfg.rows * cfg.cols
        self.a = cfg.c / self.k
        self.P_body, self.axis_body = _rays(cfg)
        self.P_virtual = virtual_rays(self.P_body, cfg.kappa, self.axis_body, cfg.kappa_vertical)
        rng = np.random.default_rng(cfg.noise_seed) if cfg.noise_sigma > 0.0 else None
        self._pop = NeuralPopulation(
            self.P_virtual, self.a, cfg.alpha, cfg.dt, cfg.substeps, cfg.noise_sigma, rng
        )
        self._u_pop = np.zeros((cfg.rows, cfg.cols))
        self._u_eff = np.empty(self.k)
        self._centre = (cfg.rows // 2) * cfg.cols + cfg.cols // 2
        self._cells = (
            _resampler(
                cfg.camera_model,
                cfg.evidence_height,
                cfg.evidence_width,
                cfg.rows,
                cfg.cols,
                cfg.hfov_deg,
                cfg.vfov_deg,
            )
            if cfg.evidence_cells == "equal_angle"
            else None
        )
        self._detector = DecisionDetector(cfg.decision)
        self.reset()

    @classmethod
    def from_config(cls, config: ControllerConfig) -> NeuralController:
        return cls(config)

    def reset(self, seed: int | None = None) -> None:
        """Uniform neural state, no decision, yaw PD history cleared, clock at 0. ``seed``:
        reseed the state noise (so runs from the same seed repeat); None keeps the generator."""
        if seed is not None:
            if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)):
                raise InputError(f"seed must be an integer or None, got {seed!r}")
            if self.config.noise_sigma > 0.0:
                self._pop.reseed(np.random.default_rng(int(seed)))
        self._pop.reset()
        self._detector.reset()
        self._t_s = 0.0
        self._t_evidence_s: float | None = None  # clock of the last frame with evidence
        self._err_prev_deg: float | None = None
        self.last_events: tuple[DecisionEvent, ...] = ()
        self.last_gain = float("nan")
        self.last_threshold = float("nan")
        self.last_options = 0
        self.last_option_list: tuple[Option, ...] = ()

    @property
    def state(self) -> np.ndarray:
        """(k,) neural state, row-major over the population grid (read-only view)."""
        return self._pop.state

    @property
    def phase(self) -> DecisionPhase:
        return self._detector.phase

    # ---------------------------------------------------------------------------------------

    def _check_shape(self, evidence_hw: np.ndarray) -> np.ndarray:
        cfg = self.config
        e = np.asarray(evidence_hw)
        shape = (cfg.evidence_height, cfg.evidence_width)
        if e.shape != shape:
            raise InputError(f"evidence map must have shape {shape} (H, W), got {e.shape}")
        return e.astype(np.float32) if e.dtype == np.bool_ else e

    def _check_evidence(self, evidence_hw: np.ndarray) -> np.ndarray:
        e = self._check_shape(evidence_hw)
        if e.dtype == np.bool_:
            return e.astype(np.float32)
        if not (np.issubdtype(e.dtype, np.floating) or np.issubdtype(e.dtype, np.integer)):
            raise InputError(f"evidence map must be numeric or bool, got dtype {e.dtype}")
        lo, hi = float(e.min()), float(e.max())
        if not (lo >= 0.0 and hi < math.inf):
            what = "NaN" if np.isnan(e).any() else "inf" if np.isinf(e).any() else "negative values"
            raise InputError(f"evidence map contains {what}; evidence must be finite and >= 0")
        return e

    def _downsample(self, e: np.ndarray) -> np.ndarray:
        """Evidence per neuron, (rows, cols). ``evidence_cells="equal_angle"``: the
        solid-angle-weighted mean over each equal-angle cell
        (:class:`companion.geometry.SolidAngleResampler`); ``"pixels"``: area average, OpenCV
        INTER_AREA, which equals :class:`companion.geometry.AreaDownsampler` (tested to 1e-7)
        and needs no BLAS."""
        import cv2

        cfg = self.config
        if self._cells is not None:
            self._u_pop[...] = self._cells(e)
            return self._u_pop
        if e.dtype != np.float64 and e.dtype != np.float32:
            e = e.astype(np.float32)
        if e.shape == (cfg.rows, cfg.cols):
            self._u_pop[...] = e
        else:
            self._u_pop[...] = cv2.resize(e, (cfg.cols, cfg.rows), interpolation=cv2.INTER_AREA)
        return self._u_pop

    def update(
        self, evidence_hw: np.ndarray, dt_s: float, *, checked: bool = False
    ) -> ControllerOutput:
        """One frame: ``evidence_hw`` (H, W) >= 0 finite, ``dt_s`` > 0 seconds since the last.

        ``checked``: the caller validated the map already (the control loop does, once per
        frame, in ``companion.loop``); only its shape is checked again here.

        Returns the command, the phase (COMMITTED also after a ``"vision"`` commitment, which
        has no eigenvalue crossing), the dominant tangent eigenvalue at the new state (per model
        time unit; the detector compares ``Re / c``), the commanded direction and the flags
        ``committed_now`` / ``reversed_now``; the events are in :attr:`last_events`."""
        cfg = self.config
        dt = float(dt_s)
        if not (dt > 0.0 and math.isfinite(dt)):
            raise InputError(f"dt_s must be a positive finite number of seconds, got {dt_s!r}")
        e = self._check_shape(evidence_hw) if checked else self._check_evidence(evidence_hw)
        self._t_s += dt
        u_pop = self._downsample(e).reshape(self.k)
        u_max = float(u_pop.max())
        n_prev = self._pop.state
        has_evidence = u_max > cfg.evidence_floor
        hold = (
            not has_evidence
            and self._t_evidence_s is not None
            and self._t_s - self._t_evidence_s <= cfg.dropout_hold_s
        )
        if has_evidence:
            self._t_evidence_s = self._t_s

        # gain
        if cfg.gain_mode == "adaptive":
            if has_evidence:
                s_w = float(u_pop @ n_prev)
                g2 = cfg.alpha_eff / (cfg.alpha * u_max * max(s_w, 1e-12))
                g = min(max(math.sqrt(g2), cfg.gain_min), cfg.gain_max)
            else:
                g = cfg.gain_min
        else:
            g = cfg.evidence_gain
        u = np.multiply(u_pop, g, out=self._u_eff)
        self.last_gain = g

        # a dropout keeps the state (and the last evidence, so the eigenvalue is the last one)
        n = self._pop.state if hold else self._pop.advance(u)
        eig = self._pop.dominant_tangent_eigenvalue()  # at the new state, under u

        if not has_evidence:
            self._err_prev_deg = None
            self.last_threshold = float("nan")
            self.last_options = 0
            self.last_events = tuple(self._detector.update(self._t_s, eig, 0, None, cfg.c))
            return ControllerOutput(
                VelocityCommand.zero(), self._detector.phase, eig, None, 0.0, False
            )

        w = self._weights(n, u, u_pop)
        w_sum = float(w.sum())
        pw = self.P_body @ w
        found = self._options(w, pw) if w_sum > 0.0 else ()
        options = len(found)
        self.last_options = options
        self.last_option_list = found
        norm = float(np.linalg.norm(pw))
        direction: tuple[float, float, float] | None
        if w_sum > 0.0 and norm > 1e-12 * w_sum:
            d = pw / norm
            direction = (float(d[0]), float(d[1]), float(d[2]))
            speed = cfg.speed_m_s * min(norm / w_sum, 1.0)
        else:
            direction, speed = None, 0.0

        events = self._detector.update(
            self._t_s, eig, max(options, 1), direction, cfg.c, found if found else None
        )
        self.last_events = tuple(events)
        phase = self._detector.phase
        if phase == DecisionPhase.UNDECIDED:
            speed *= cfg.undecided_speed_factor
        command = self._command(direction, speed, dt)
        target_share = float(np.count_nonzero(u_pop > cfg.evidence_floor)) / self.k
        committed_now = any(isinstance(ev, Commitment) for ev in events)
        reversed_now = any(isinstance(ev, Reversal) for ev in events)
        return ControllerOutput(
            command, phase, eig, direction, target_share, committed_now, reversed_now
        )

    def _weights(self, n: np.ndarray, u: np.ndarray, u_pop: np.ndarray) -> np.ndarray:
        cfg = self.config
        if cfg.threshold_mode == "centre":
            thr = float(n[self._centre])
            self.last_threshold = thr
            return np.where(n > thr, n, 0.0)
        bg = u_pop <= cfg.evidence_floor
        n_bg_count = int(np.count_nonzero(bg))
        spread = 0.0
        if n_bg_count >= max(2, self.k // 100):
            n_b = n[bg]
            n_bg = float(n_b.mean())
            if cfg.threshold_sigmas > 0.0 and cfg.noise_sigma > 0.0:
                spread = cfg.threshold_sigmas * float(n_b.std())
        else:  # the target fills the view: quasi-static activity of a zero-evidence neuron
            from companion.dynamics import sigmoid

            x = u * ((self.P_virtual @ (u * n)) @ self.P_virtual)
            total = float(sigmoid(x, self.a, cfg.alpha).sum())
            n_bg = (self.a / 2.0) / total
        thr = n_bg + max(n_bg * cfg.threshold_margin, spread)
        self.last_threshold = thr
        w = n - thr
        np.maximum(w, 0.0, out=w)
        return w

    def _options(self, w: np.ndarray, pw: np.ndarray) -> tuple[Option, ...]:
        """The options: 8-connected clusters of above-threshold activity holding at least
        ``min_option_share`` of it, ordered left to right, each with its bearing (of the
        cluster's activity-weighted mean true ray) and its share of the activity.
        ``pw``: ``P_body @ w`` (the bearing of a single cluster)."""
        cfg = self.config
        import cv2

        active = (w > 0.0).reshape(cfg.rows, cfg.cols).view(np.uint8)
        n_labels, labels = cv2.connectedComponents(active, connectivity=8)
        if n_labels == 2:
            x, y, z = float(pw[0]), float(pw[1]), float(pw[2])
            az = math.degrees(math.atan2(y, x))
            return (Option(az, math.degrees(math.atan2(-z, math.hypot(x, y))), 1.0),)
        flat = labels.ravel()
        mass = np.bincount(flat, weights=w, minlength=n_labels)[1:]  # label 0: background
        total = float(mass.sum())
        keep = (
            [int(j) for j in np.nonzero(mass >= cfg.min_option_share * total)[0]]
            if n_labels > 2
            else [0]
        )
        P = self.P_body
        n_l = n_labels
        px = np.bincount(flat, weights=w * P[0], minlength=n_l)[1:]
        py = np.bincount(flat, weights=w * P[1], minlength=n_l)[1:]
        pz = np.bincount(flat, weights=w * P[2], minlength=n_l)[1:]
        out: list[Option] = []
        for j in keep:
            x, y, z = float(px[j]), float(py[j]), float(pz[j])
            az = math.degrees(math.atan2(y, x))
            el = math.degrees(math.atan2(-z, math.hypot(x, y)))
            out.append(Option(az, el, float(mass[j]) / total))
        out.sort(key=lambda o: o.azimuth_deg)
        return tuple(out)

    def _command(
        self, direction: tuple[float, float, float] | None, speed: float, dt: float
    ) -> VelocityCommand:
        cfg = self.config
        if direction is None:
            self._err_prev_deg = None
            return VelocityCommand.zero()
        fx, fy, fz = direction
        err = math.degrees(math.atan2(fy, fx))
        derr = 0.0 if self._err_prev_deg is None else (err - self._err_prev_deg) / dt
        self._err_prev_deg = err
        lim = cfg.yaw_rate_limit_deg_s
        yaw = min(max(cfg.yaw_kp * err + cfg.yaw_kd * derr, -lim), lim)
        down = speed * fz if cfg.vertical else 0.0
        return VelocityCommand(speed * fx, speed * fy, down, yaw)
