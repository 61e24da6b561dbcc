"""The paper's Sec. 2.2 world: disk targets in the plane seen by a forward pinhole camera.

World frame: the horizontal NED plane (north, east, metres); yaw in degrees clockwise from
north. Body frame FRD; the camera looks along body forward, one row of ``cols`` pixels spanning
``hfov_deg`` (a pinhole: uniform in ``tan(azimuth)``). Evidence is computed analytically: the
fraction of each pixel's azimuth interval covered by the silhouette of a target disk (angular
half-width ``asin(r / distance)``, the exact tangent angle), nearer disks occluding farther ones;
all targets carry the same evidence (one colour), so the map is the union. The vehicle is a
first-order velocity / yaw-rate system tracking the controller's body-frame command. Optional
position noise (a random walk, m / sqrt(s)) and start jitter make seeded trials differ.

:func:`run_trial` runs one closed loop through :class:`companion.controller.NeuralController`;
:func:`run_batch` runs many seeded trials; :func:`summarise` turns them into statistics.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from companion.controller import ControllerConfig, NeuralController
from companion.decision import Commitment, Indecision, Reversal
from companion.errors import InputError
from companion.types import ControllerOutput, DecisionPhase, VelocityCommand

__all__ = [
    "Disk",
    "Scenario",
    "Trace",
    "TrialResult",
    "disk_coverage",
    "pinhole_column_edges_rad",
    "run_batch",
    "run_trial",
    "separation_deg",
    "summarise",
]


@dataclass(frozen=True, slots=True)
class Disk:
    """A circular target: centre (north, east) in metres, radius in metres (> 0)."""

    north_m: float
    east_m: float
    radius_m: float


@dataclass(frozen=True)
class Scenario:
    """A 2-D world and how to run it.

    ``targets``: the disks. ``start_ne_m`` / ``start_yaw_deg``: nominal start pose;
    ``start_jitter_m`` (std of the east offset) and ``heading_jitter_deg`` (std) randomise it.
    ``frame_hz``: camera and control rate. ``tau_v_s`` / ``tau_yaw_s``: first-order time
    constants of the velocity and yaw-rate response. ``reach_margin_m``: a target is reached when
    the vehicle is within ``radius + margin`` of its centre. ``sequential``: after a reach the
    target is removed and the run continues (until all are reached or ``max_time_s``).
    ``position_noise_m_sqrt_s``: random-walk position noise. ``stall_speed_m_s`` /
    ``stall_time_s``: a run whose commanded speed stays below the first for the second while
    evidence is in view, without a reach, is stalled (ended). ``search_yaw_rate_deg_s`` > 0: a
    world-side search behaviour (not the controller's): with nothing in view the vehicle turns
    in place at this rate. ``evidence_dropout_prob``: probability that a frame's evidence is
    all zero (a dropped or corrupted frame); ``evidence_false_prob``: per-pixel probability of a
    spurious full-evidence pixel (clutter). ``binary_evidence``: a pixel's evidence is 1 when
    the targets cover at least half of it, else 0 (a thresholded colour mask), instead of the
    covered fraction. ``controller``: the controller configuration (its
    evidence map is ``1 x cols`` here).
    """

    name: str
    targets: tuple[Disk, ...]
    controller: ControllerConfig
    start_ne_m: tuple[float, float] = (0.0, 0.0)
    start_yaw_deg: float = 0.0
    start_jitter_m: float = 0.02
    heading_jitter_deg: float = 0.5
    frame_hz: float = 15.0
    tau_v_s: float = 0.3
    tau_yaw_s: float = 0.15
    reach_margin_m: float = 0.25
    sequential: bool = False
    max_time_s: float = 30.0
    position_noise_m_sqrt_s: float = 0.0
    stall_speed_m_s: float = 0.02
    stall_time_s: float = 2.0
    search_yaw_rate_deg_s: float = 0.0
    evidence_dropout_prob: float = 0.0
    evidence_false_prob: float = 0.0
    binary_evidence: bool = False
    description: str = ""


@dataclass
class Trace:
    """Per-frame history of one trial (for figures). Arrays grow by frame."""

    t_s: list[float] = field(default_factory=list)
    pos_ne_m: list[tuple[float, float]] = field(default_factory=list)
    yaw_deg: list[float] = field(default_factory=list)
    eigenvalue: list[float] = field(default_factory=list)  # Re(lambda) / (a k)
    state: list[np.ndarray] = field(default_factory=list)
    evidence: list[np.ndarray] = field(default_factory=list)
    heading_cmd_deg: list[float] = field(default_factory=list)  # world course of the command
    speed_m_s: list[float] = field(default_factory=list)
    phase: list[str] = field(default_factory=list)


@dataclass
class TrialResult:
    """Outcome of one trial. Times in seconds from the start; angles in degrees.

    ``reached``: index of the first target reached (-1: none). ``separation_at_decision_deg``:
    angular separation of targets 0 and 1 (centres, seen from the vehicle) at the first
    indecision event, i.e. when the undecided state lost stability (nan if none).
    ``commit_kind``: "bifurcation" or "vision" of the first commitment, while targets 0 and 1 are
    both present, after the controller had been UNDECIDED (so a spurious single-option commit
    before the two targets are resolved as two options does not count).
    ``both_in_view_at_commit``: both centres inside the FOV at that commitment.
    ``commit_target``: index (0 or 1) of the target whose bearing is nearest the direction that
    commitment reported (-1: none); a run that commits to one target and then flies to the
    other has ``commit_target != reached``; it is taken from the option the commitment names
    (its bearing), or the commanded direction when it names none. ``commitments``: all
    commitment events while targets 0 and 1 are both present; ``reversals``: the
    :class:`~companion.decision.Reversal` events (changes of mind after a commitment) in the
    whole run.
    """

    seed: int
    reached: int = -1
    t_reach_s: float = math.nan
    reached_sequence: list[int] = field(default_factory=list)
    stalled: bool = False
    t_decision_s: float = math.nan
    separation_at_decision_deg: float = math.nan
    both_in_view_at_decision: bool = False
    t_commit_s: float = math.nan
    commit_kind: str = ""
    separation_at_commit_deg: float = math.nan
    both_in_view_at_commit: bool = False
    commit_target: int = -1
    commitments: int = 0
    reversals: int = 0
    t_first_reversal_s: float = math.nan
    events: list[tuple[float, str, float, float]] = field(default_factory=list)  # t, kind, n, e
    duration_s: float = 0.0
    trace: Trace | None = None


# --- geometry (pure) ---


def pinhole_column_edges_rad(cols: int, hfov_deg: float) -> np.ndarray:
    """(cols + 1,) azimuth edges (rad, positive right) of a pinhole row of ``cols`` pixels."""
    if cols < 1 or not (0.0 < hfov_deg < 180.0):
        raise InputError(f"need cols >= 1 and 0 < hfov_deg < 180, got {cols}, {hfov_deg}")
    half = math.tan(math.radians(hfov_deg) / 2.0)
    return np.arctan((np.arange(cols + 1) / cols * 2.0 - 1.0) * half)


def _bearings(pos_ne: np.ndarray, yaw_deg: float, disks: np.ndarray) -> tuple[np.ndarray, ...]:
    d = disks[:, :2] - pos_ne[None, :]
    dist = np.hypot(d[:, 0], d[:, 1])
    world = np.arctan2(d[:, 1], d[:, 0])
    rel = (world - math.radians(yaw_deg) + math.pi) % (2.0 * math.pi) - math.pi
    return rel, dist


def disk_coverage(
    pos_ne_m: np.ndarray, yaw_deg: float, disks: np.ndarray, edges_rad: np.ndarray
) -> np.ndarray:
    """Visible fraction of every pixel covered by every disk, with occlusion.

    ``pos_ne_m`` (2,) camera position, ``yaw_deg`` heading, ``disks`` (K, 3) rows
    ``(north_m, east_m, radius_m)``, ``edges_rad`` (cols + 1,) increasing pixel azimuth edges
    (positive right). Returns (K, cols) in [0, 1]; column sums are the union coverage (<= 1).
    A disk containing the camera covers the whole view.
    """
    disks = np.asarray(disks, dtype=np.float64).reshape(-1, 3)
    K, cols = disks.shape[0], edges_rad.shape[0] - 1
    out = np.zeros((K, cols))
    if K == 0:
        return out
    rel, dist = _bearings(np.asarray(pos_ne_m, dtype=np.float64), yaw_deg, disks)
    half = np.arcsin(np.clip(disks[:, 2] / np.maximum(dist, 1e-12), 0.0, 1.0))
    lo_e, hi_e = edges_rad[:-1], edges_rad[1:]
    width = hi_e - lo_e
    visible = np.abs(rel) - half <= math.pi / 2.0
    lo_all, hi_all = rel - half, rel + half
    order = np.argsort(lo_all[visible])
    lo_v, hi_v = lo_all[visible][order], hi_all[visible][order]
    if np.all(dist > disks[:, 2]) and np.all(hi_v[:-1] < lo_v[1:]):
        # fast path (the common case): no disk overlaps another in azimuth, no occlusion
        lo, hi = lo_all[visible][:, None], hi_all[visible][:, None]
        part = np.clip(np.minimum(hi, hi_e) - np.maximum(lo, lo_e), 0.0, None) / width
        out[visible] = np.clip(part, 0.0, 1.0)
        return out
    covered = np.zeros(cols)  # union coverage of the nearer disks, as a fraction
    intervals: list[tuple[float, float]] = []
    for t in np.argsort(dist - disks[:, 2]):
        if dist[t] <= disks[t, 2]:
            lo, hi = -math.pi, math.pi
        else:
            lo, hi = rel[t] - half[t], rel[t] + half[t]
        if abs(rel[t]) - half[t] > math.pi / 2.0:
            continue  # entirely behind the camera
        intervals.append((lo, hi))
        union = _union_coverage(intervals, lo_e, hi_e, width)
        out[t] = np.clip(union - covered, 0.0, 1.0)
        covered = union
    return out


def _union_coverage(
    intervals: list[tuple[float, float]], lo_e: np.ndarray, hi_e: np.ndarray, width: np.ndarray
) -> np.ndarray:
    merged: list[list[float]] = []
    for lo, hi in sorted(intervals):
        if merged and lo <= merged[-1][1]:
            merged[-1][1] = max(merged[-1][1], hi)
        else:
            merged.append([lo, hi])
    cov = np.zeros_like(width)
    for lo, hi in merged:
        cov += np.clip(np.minimum(hi, hi_e) - np.maximum(lo, lo_e), 0.0, None)
    return np.clip(cov / width, 0.0, 1.0)


def separation_deg(pos_ne_m: np.ndarray, a: Disk, b: Disk) -> float:
    """Angle (deg) between the directions from ``pos_ne_m`` to the centres of ``a`` and ``b``."""
    va = np.array([a.north_m, a.east_m]) - pos_ne_m
    vb = np.array([b.north_m, b.east_m]) - pos_ne_m
    c = float(va @ vb) / max(float(np.linalg.norm(va) * np.linalg.norm(vb)), 1e-12)
    return math.degrees(math.acos(min(max(c, -1.0), 1.0)))


# --- the closed loop ---


def _in_view(pos: np.ndarray, yaw: float, disks: np.ndarray, half_fov_rad: float) -> np.ndarray:
    rel, _ = _bearings(pos, yaw, disks)
    return np.abs(rel) <= half_fov_rad


class InputDrivenController:
    """The paper's comparison (Fig. 4a, grey): motion along the raw evidence, ``v ~ P u``.

    Same interface as the parts of :class:`NeuralController` that :func:`run_trial` uses; the
    speed and yaw PD are the neural controller's (from the same config).
    """

    def __init__(self, config: ControllerConfig) -> None:
        self._inner = NeuralController.from_config(config)
        self.config = config
        self.last_events: tuple[object, ...] = ()
        self._state = np.zeros(self._inner.k)

    @property
    def state(self) -> np.ndarray:
        return self._state

    def reset(self) -> None:
        self._inner.reset()

    def update(self, evidence_hw: np.ndarray, dt_s: float) -> ControllerOutput:
        out = self._inner.update(evidence_hw, dt_s)  # for its checks, yaw PD state and phase
        u = self._inner._u_pop.reshape(-1)
        total = float(u.sum())
        self._state = u / total if total > 0 else np.zeros_like(u)
        pu = self._inner.P_body @ u
        norm = float(np.linalg.norm(pu))
        if norm <= 0.0:
            return out
        d = pu / norm
        speed = self.config.speed_m_s * min(norm / total, 1.0)
        cmd = self._inner._command((float(d[0]), float(d[1]), float(d[2])), speed, dt_s)
        return ControllerOutput(cmd, out.phase, out.eigenvalue, out.direction_body, 0.0)


def run_trial(
    scenario: Scenario, seed: int, record: bool = False, input_driven: bool = False
) -> TrialResult:
    """One seeded closed-loop run. ``record=True`` keeps a :class:`Trace` for figures;
    ``input_driven=True`` replaces the neural controller by :class:`InputDrivenController`."""
    rng = np.random.default_rng(seed)
    cc = scenario.controller
    if cc.evidence_height != 1 or cc.rows != 1:
        raise InputError("the 2-D world needs a controller with evidence_height = rows = 1")
    if cc.noise_sigma > 0.0:
        cc = cc.with_overrides(noise_seed=int(rng.integers(2**63)))
    ctrl: NeuralController | InputDrivenController
    ctrl = InputDrivenController(cc) if input_driven else NeuralController.from_config(cc)
    edges = pinhole_column_edges_rad(cc.evidence_width, cc.hfov_deg)
    half_fov = math.radians(cc.hfov_deg) / 2.0
    all_disks = np.array([[d.north_m, d.east_m, d.radius_m] for d in scenario.targets])
    alive = np.ones(len(scenario.targets), dtype=bool)

    pos = np.array(scenario.start_ne_m, dtype=np.float64)
    yaw = scenario.start_yaw_deg + scenario.heading_jitter_deg * float(rng.standard_normal())
    yaw_r = math.radians(yaw)
    pos += (
        scenario.start_jitter_m
        * float(rng.standard_normal())
        * np.array([-math.sin(yaw_r), math.cos(yaw_r)])
    )
    vel = np.zeros(2)
    yaw_rate = 0.0
    dt = 1.0 / scenario.frame_hz
    kv = 1.0 - math.exp(-dt / scenario.tau_v_s)
    ky = 1.0 - math.exp(-dt / scenario.tau_yaw_s)
    res = TrialResult(seed=seed, trace=Trace() if record else None)
    two = len(scenario.targets) >= 2
    sep_prev = separation_deg(pos, *scenario.targets[:2]) if two else math.nan
    slow_for = 0.0
    seen_undecided = False  # a commitment counts only after the robot was undecided
    t = 0.0
    n_frames = int(round(scenario.max_time_s * scenario.frame_hz))
    for _ in range(n_frames):
        disks = all_disks[alive]
        cov = disk_coverage(pos, yaw, disks, edges)
        u = np.minimum(cov.sum(axis=0), 1.0)
        if scenario.binary_evidence:
            u = (u >= 0.5).astype(np.float64)
        if scenario.evidence_false_prob > 0.0:
            u = np.maximum(u, rng.random(u.shape) < scenario.evidence_false_prob)
        if scenario.evidence_dropout_prob > 0.0 and rng.random() < scenario.evidence_dropout_prob:
            u = np.zeros_like(u)
        out = ctrl.update(u[None, :], dt)
        t += dt
        sep = separation_deg(pos, *scenario.targets[:2]) if two else math.nan
        seen_undecided = seen_undecided or out.phase == DecisionPhase.UNDECIDED
        both = bool(two and alive[:2].all() and _in_view(pos, yaw, all_disks[:2], half_fov).all())
        for ev in ctrl.last_events:
            if isinstance(ev, Indecision):
                res.events.append((ev.t_s, "indecision", float(pos[0]), float(pos[1])))
                if math.isnan(res.t_decision_s) and two and alive[:2].all():
                    frac = min(max((ev.t_s - (t - dt)) / dt, 0.0), 1.0)
                    res.t_decision_s = ev.t_s
                    res.separation_at_decision_deg = sep_prev + frac * (sep - sep_prev)
                    res.both_in_view_at_decision = both
            elif isinstance(ev, Reversal):
                res.events.append((ev.t_s, "reversal", float(pos[0]), float(pos[1])))
                res.reversals += 1
                if math.isnan(res.t_first_reversal_s):
                    res.t_first_reversal_s = ev.t_s
            elif isinstance(ev, Commitment):
                res.events.append((ev.t_s, ev.kind, float(pos[0]), float(pos[1])))
                if two and alive[:2].all():
                    res.commitments += 1
                if not res.commit_kind and two and alive[:2].all() and seen_undecided:
                    res.t_commit_s = ev.t_s
                    res.commit_kind = ev.kind
                    res.separation_at_commit_deg = sep
                    res.both_in_view_at_commit = both
                    named = ev.option_azimuth_deg
                    az = named if math.isfinite(named) else ev.azimuth_deg
                    if math.isfinite(az):
                        rel, _ = _bearings(pos, yaw, all_disks[:2])
                        res.commit_target = int(np.argmin(np.abs(np.degrees(rel) - az)))
        sep_prev = sep

        cmd = out.command
        searching = out.phase == DecisionPhase.NO_EVIDENCE and scenario.search_yaw_rate_deg_s > 0
        if searching:
            cmd = VelocityCommand(0.0, 0.0, 0.0, scenario.search_yaw_rate_deg_s)
        c, s = math.cos(math.radians(yaw)), math.sin(math.radians(yaw))
        v_cmd = np.array(
            [cmd.forward_m_s * c - cmd.right_m_s * s, cmd.forward_m_s * s + cmd.right_m_s * c]
        )
        vel += kv * (v_cmd - vel)
        yaw_rate += ky * (cmd.yawspeed_deg_s - yaw_rate)
        pos = pos + vel * dt
        if scenario.position_noise_m_sqrt_s > 0.0:
            pos = pos + scenario.position_noise_m_sqrt_s * math.sqrt(dt) * rng.standard_normal(2)
        yaw = (yaw + yaw_rate * dt + 180.0) % 360.0 - 180.0

        if record and res.trace is not None:
            tr = res.trace
            tr.t_s.append(t)
            tr.pos_ne_m.append((float(pos[0]), float(pos[1])))
            tr.yaw_deg.append(yaw)
            tr.eigenvalue.append(out.eigenvalue.real / cc.c)
            tr.state.append(np.array(ctrl.state))
            tr.evidence.append(u.copy())
            tr.heading_cmd_deg.append(
                math.degrees(math.atan2(v_cmd[1], v_cmd[0])) if np.any(v_cmd) else math.nan
            )
            tr.speed_m_s.append(float(np.hypot(*v_cmd)))
            tr.phase.append(out.phase.value)

        d_all = np.hypot(all_disks[:, 0] - pos[0], all_disks[:, 1] - pos[1])
        hit = np.nonzero(alive & (d_all <= all_disks[:, 2] + scenario.reach_margin_m))[0]
        if hit.size:
            j = int(hit[np.argmin(d_all[hit])])
            res.reached_sequence.append(j)
            res.events.append((t, "reached", float(pos[0]), float(pos[1])))
            if res.reached < 0:
                res.reached, res.t_reach_s = j, t
            alive[j] = False
            if not scenario.sequential or not alive.any():
                break
            ctrl.reset()
            slow_for = 0.0
            continue
        speed_cmd = math.hypot(cmd.forward_m_s, cmd.right_m_s)
        stuck = speed_cmd < scenario.stall_speed_m_s and not searching
        slow_for = slow_for + dt if stuck else 0.0
        if slow_for >= scenario.stall_time_s:
            res.stalled = True
            break
    res.duration_s = t
    return res


def run_batch(scenario: Scenario, runs: int, seed: int) -> list[TrialResult]:
    """``runs`` independent trials; trial ``i`` uses the i-th child of ``SeedSequence(seed)``."""
    if runs < 1:
        raise InputError(f"runs must be >= 1, got {runs}")
    children = np.random.SeedSequence(seed).spawn(runs)
    return [run_trial(scenario, int(c.generate_state(1)[0])) for c in children]


def summarise(scenario: Scenario, results: list[TrialResult]) -> dict[str, object]:
    """Statistics of a batch (plain JSON-able dict)."""
    from companion.fov import decision_separation_deg

    cc = scenario.controller
    n = len(results)
    reached = [r for r in results if r.reached >= 0]
    counts = [sum(1 for r in results if r.reached == j) for j in range(len(scenario.targets))]
    seps = np.array([r.separation_at_decision_deg for r in results])
    seps_ok = seps[np.isfinite(seps)]
    decided = [r for r in results if r.commit_kind]
    predicted = (
        decision_separation_deg(cc.alpha_eff, cc.kappa)
        if cc.gain_mode == "adaptive" and len(scenario.targets) == 2
        else None
    )

    def _stat(x: np.ndarray) -> dict[str, float] | None:
        x = x[np.isfinite(x)]
        if x.size == 0:
            return None
        return {
            "mean": float(np.mean(x)),
            "std": float(np.std(x)),
            "min": float(np.min(x)),
            "max": float(np.max(x)),
        }

    radii = [d.radius_m for d in scenario.targets]
    largest = int(np.argmax(radii))
    out: dict[str, object] = {
        "scenario": scenario.name,
        "runs": n,
        "reach_rate": len(reached) / n,
        "reached_counts": counts,
        "stalled": sum(1 for r in results if r.stalled),
        "time_to_reach_s": _stat(np.array([r.t_reach_s for r in reached])),
        "bifurcation_decisions": sum(1 for r in decided if r.commit_kind == "bifurcation"),
        "vision_decisions": sum(1 for r in decided if r.commit_kind == "vision"),
        "both_in_view_at_decision": sum(1 for r in results if r.both_in_view_at_decision),
        "both_in_view_at_commit": sum(1 for r in results if r.both_in_view_at_commit),
        "commit_toward_reached": sum(
            1 for r in results if r.commit_target >= 0 and r.commit_target == r.reached
        ),
        "first_commit_toward_reached": sum(
            1 for r in results if r.commit_target >= 0 and r.commit_target == r.reached
        ),
        "reversals": sum(r.reversals for r in results),
        "trials_with_reversal": sum(1 for r in results if r.reversals > 0),
        "trials_with_several_commitments": sum(1 for r in results if r.commitments > 1),
        "decision_separation_deg": _stat(seps_ok),
        "commit_separation_deg": _stat(np.array([r.separation_at_commit_deg for r in results])),
        "commit_after_loss_deg": _stat(
            np.array([r.separation_at_commit_deg - r.separation_at_decision_deg for r in results])
        ),
        "predicted_separation_deg": predicted,
        "decision_time_s": _stat(np.array([r.t_decision_s for r in results])),
        "commit_time_s": _stat(np.array([r.t_commit_s for r in results])),
    }
    if len(set(radii)) > 1 and len(scenario.targets) == 2:
        out["larger_chosen_rate"] = counts[largest] / n
    start = np.array(scenario.start_ne_m, dtype=np.float64)
    dists = [math.hypot(d.north_m - start[0], d.east_m - start[1]) for d in scenario.targets]
    if len(scenario.targets) == 2 and abs(dists[0] - dists[1]) > 1e-6:
        out["nearer_chosen_rate"] = counts[int(np.argmin(dists))] / n
    if scenario.sequential:
        out["mean_targets_reached"] = float(np.mean([len(r.reached_sequence) for r in results]))
    return out
