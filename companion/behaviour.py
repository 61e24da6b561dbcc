"""Behaviours on top of the neural controller: target reached, local avoidance, sequential
navigation, and the evidence-loss policy.

Target reached / local avoidance (the paper's rule): when the share of the view that is target
reaches ``reached_share``, the vehicle stops (``stop_s``); with ``on_reached: next`` it then turns
away (``turn_away_deg`` at ``turn_rate_deg_s``, away from the side the target was on), moves off
(flies forward, where the camera looks, at ``move_off_speed_m_s`` until it is ``move_off_m`` from
the reached target) and seeks the next target while the reached one is suppressed.

Suppression is tied to the reached target's *world position*. At arrival the target fills half the
view, so it is right in front of the vehicle: its position is estimated as ``suppression.ahead_m``
ahead of the vehicle's telemetry position along the world bearing of the commanded direction
(heading + bearing of the direction in the image). For ``suppression.duration_s``, every frame,
the bearing from where the vehicle is *now* to that position is computed, and every evidence
column within ``asin(radius_m / distance)`` of it (the disc of ``suppression.radius_m`` around the
estimate, as seen from here) is zeroed before the controller sees the map; from inside the disc
the whole view is zeroed (next to or inside a target, all the camera sees is that target). So the
reached target stays hidden while the vehicle turns, moves, and sees it from elsewhere at another
bearing, and it shrinks with distance to what it covers. (It also hides any other target behind
it on that line of sight: the price of needing no target identity.) Without a position fix (at
arrival or now) it falls back to the yaw sector of ``suppression.half_width_deg`` around the
stored world bearing. The move-off takes the vehicle out of the disc before it seeks again (the
configuration requires ``move_off_m > suppression.radius_m``).

Evidence loss: when the controller reports ``NO_EVIDENCE``, its own output is used for up to
``evidence_loss.memory_s`` (the neural state decays slowly, so a short dropout or a few corrupt
frames keep the chosen direction); after that the vehicle hovers or searches (turns in place).
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field

import numpy as np

from companion.config import BehaviourConfig
from companion.errors import InputError
from companion.types import ControllerOutput, DecisionPhase, VelocityCommand


class BehaviourState(enum.Enum):
    SEEKING = "seeking"
    EVIDENCE_LOST = "evidence_lost"
    STOPPING = "stopping"
    TURNING_AWAY = "turning_away"
    MOVING_OFF = "moving_off"
    DONE = "done"


class BehaviourEvent(enum.Enum):
    TARGET_REACHED = "target_reached"
    EVIDENCE_LOST = "evidence_lost"
    EVIDENCE_REGAINED = "evidence_regained"
    TURN_COMPLETE = "turn_complete"
    MOVE_OFF_COMPLETE = "move_off_complete"
    MISSION_COMPLETE = "mission_complete"


class MissionRequest(enum.Enum):
    """What the behaviour asks the service to do beyond streaming a setpoint."""

    NONE = "none"
    HOLD = "hold"
    LAND = "land"


@dataclass(frozen=True, slots=True)
class Decision:
    command: VelocityCommand
    state: BehaviourState
    events: tuple[BehaviourEvent, ...] = ()
    request: MissionRequest = MissionRequest.NONE
    reset_controller: bool = False


@dataclass(frozen=True, slots=True)
class SuppressedTarget:
    """A reached target, hidden until ``until_s``: its world bearing from where it was reached
    (degrees, clockwise from north) and its estimated world position (north, east metres, None
    without a position fix at arrival)."""

    bearing_deg: float
    position_ne_m: tuple[float, float] | None
    until_s: float


def wrap_deg(angle_deg: float) -> float:
    """Wrap an angle to [-180, 180) degrees."""
    return (angle_deg + 180.0) % 360.0 - 180.0


def column_bearings_deg(width: int, hfov_deg: float) -> np.ndarray:
    """Bearing of each image column's centre relative to the optical axis, degrees (right +).

    Pinhole model: column ``c`` of ``width`` is at normalised x = ((c + 0.5) / width * 2 - 1) *
    tan(hfov / 2). Returns shape (width,).
    """
    if width < 1 or not 0.0 < hfov_deg < 180.0:
        raise InputError(f"width={width}, hfov_deg={hfov_deg}: need width >= 1, 0 < hfov < 180")
    x = ((np.arange(width) + 0.5) / width * 2.0 - 1.0) * math.tan(math.radians(hfov_deg) / 2.0)
    return np.degrees(np.arctan(x))


def sector_column_mask(
    width: int,
    yaw_deg: float,
    hfov_deg: float,
    bearings_deg: list[float],
    half_width_deg: float | list[float],
) -> np.ndarray:
    """Boolean (width,) mask, True for columns whose world bearing is inside a sector.

    Sector ``i`` is ``bearings_deg[i]`` plus or minus ``half_width_deg`` (one value for all, or
    one per sector), degrees clockwise from north; ``yaw_deg`` is the heading.
    """
    halves = (
        [half_width_deg] * len(bearings_deg)
        if isinstance(half_width_deg, int | float)
        else list(half_width_deg)
    )
    if len(halves) != len(bearings_deg):
        raise InputError(f"{len(bearings_deg)} bearings but {len(halves)} half widths")
    world = yaw_deg + column_bearings_deg(width, hfov_deg)
    mask = np.zeros(width, dtype=bool)
    for bearing, half in zip(bearings_deg, halves, strict=True):
        diff = (world - bearing + 180.0) % 360.0 - 180.0
        mask |= np.abs(diff) <= half
    return mask


def _finite_ne(position_ne_m: tuple[float, float] | None) -> tuple[float, float] | None:
    if position_ne_m is None:
        return None
    north_m, east_m = (float(v) for v in position_ne_m)
    return (north_m, east_m) if math.isfinite(north_m) and math.isfinite(east_m) else None


def disc_sector(
    from_ne_m: tuple[float, float], centre_ne_m: tuple[float, float], radius_m: float
) -> tuple[float, float] | None:
    """The yaw sector a disc covers as seen from a point: (bearing_deg, half_width_deg).

    ``from_ne_m``, ``centre_ne_m``: (north, east) metres; ``radius_m`` > 0. The bearing is
    clockwise from north and the half width is ``asin(radius / distance)``. Returns None when the
    point is inside the disc (distance <= radius): every direction looks into it.
    """
    d_north_m = centre_ne_m[0] - from_ne_m[0]
    d_east_m = centre_ne_m[1] - from_ne_m[1]
    distance_m = math.hypot(d_north_m, d_east_m)
    if distance_m <= radius_m:
        return None
    bearing_deg = math.degrees(math.atan2(d_east_m, d_north_m))
    return bearing_deg, math.degrees(math.asin(radius_m / distance_m))


def suppression_column_mask(
    width: int,
    yaw_deg: float,
    hfov_deg: float,
    position_ne_m: tuple[float, float] | None,
    targets: list[SuppressedTarget],
    radius_m: float,
    fallback_half_width_deg: float,
) -> np.ndarray:
    """Boolean (width,) mask, True for the columns that look at a suppressed target.

    With the vehicle's position (north, east metres) and a target's estimated position: the
    columns within the disc of ``radius_m`` around it as seen from here (:func:`disc_sector`;
    every column from inside the disc). Otherwise: the yaw sector of ``fallback_half_width_deg``
    around the target's stored bearing. ``yaw_deg`` is the heading, ``hfov_deg`` the camera's
    horizontal field of view.
    """
    here = _finite_ne(position_ne_m)
    bearings: list[float] = []
    halves: list[float] = []
    for target in targets:
        if here is not None and target.position_ne_m is not None:
            sector = disc_sector(here, target.position_ne_m, radius_m)
            if sector is None:
                return np.ones(width, dtype=bool)
            bearings.append(sector[0])
            halves.append(sector[1])
        else:
            bearings.append(target.bearing_deg)
            halves.append(fallback_half_width_deg)
    return sector_column_mask(width, yaw_deg, hfov_deg, bearings, halves)


@dataclass
class _Memory:
    state: BehaviourState = BehaviourState.SEEKING
    state_since_s: float = 0.0
    lost_since_s: float | None = None
    turn_start_yaw_deg: float = math.nan
    turn_sign: float = 1.0
    suppressed: list[SuppressedTarget] = field(default_factory=list)
    last_reached: SuppressedTarget | None = None  # what the move-off moves away from
    targets_reached: int = 0


class Behaviour:
    """The behaviour state machine; one :meth:`step` per processed frame."""

    def __init__(self, cfg: BehaviourConfig, hfov_deg: float) -> None:
        self._cfg = cfg
        self._hfov_deg = hfov_deg
        self._m = _Memory()

    @property
    def state(self) -> BehaviourState:
        return self._m.state

    @property
    def targets_reached(self) -> int:
        return self._m.targets_reached

    def suppressed(self, now_s: float) -> list[SuppressedTarget]:
        """The reached targets still hidden at ``now_s``."""
        return [t for t in self._m.suppressed if t.until_s > now_s]

    def reset(self, now_s: float) -> None:
        """Start a new mission (keeps nothing, suppression included)."""
        self._m = _Memory(state_since_s=now_s)

    def mask_evidence(
        self,
        evidence_hw: np.ndarray,
        yaw_deg: float,
        now_s: float,
        position_ne_m: tuple[float, float] | None = None,
    ) -> np.ndarray:
        """Zero the columns of ``evidence_hw`` (H x W) that look at a suppressed target.

        ``yaw_deg``: heading; ``position_ne_m``: the vehicle's (north, east) metres, None or NaN
        when unknown (then the stored yaw sectors are used). Returns a copy when anything is
        masked; the input is never modified.
        """
        self._m.suppressed = self.suppressed(now_s)
        if not self._m.suppressed or not math.isfinite(yaw_deg):
            return evidence_hw
        sup = self._cfg.suppression
        mask = suppression_column_mask(
            evidence_hw.shape[1],
            yaw_deg,
            self._hfov_deg,
            position_ne_m,
            self._m.suppressed,
            sup.radius_m,
            sup.half_width_deg,
        )
        if not mask.any():
            return evidence_hw
        out = evidence_hw.copy()
        out[:, mask] = 0.0
        return out

    def _enter(self, state: BehaviourState, now_s: float) -> None:
        self._m.state = state
        self._m.state_since_s = now_s

    def step(
        self,
        out: ControllerOutput,
        yaw_deg: float,
        now_s: float,
        position_ne_m: tuple[float, float] | None = None,
    ) -> Decision:
        """One frame's decision. ``yaw_deg``: heading (NaN when unknown); ``now_s``: time, s;
        ``position_ne_m``: the vehicle's (north, east) metres (None or NaN when unknown: the
        reached target is then remembered by bearing only and the move-off is timed)."""
        cfg = self._cfg
        m = self._m
        if m.state is BehaviourState.DONE:
            return Decision(VelocityCommand.zero(), m.state)
        if m.state is BehaviourState.STOPPING:
            if now_s - m.state_since_s < cfg.stop_s:
                return Decision(VelocityCommand.zero(), m.state)
            m.turn_start_yaw_deg = yaw_deg
            self._enter(BehaviourState.TURNING_AWAY, now_s)
        if m.state is BehaviourState.TURNING_AWAY:
            return self._turn(yaw_deg, now_s)
        if m.state is BehaviourState.MOVING_OFF:
            moving = self._move_off(position_ne_m, now_s)
            if moving is not None:
                return moving
            self._enter(BehaviourState.SEEKING, now_s)
            return Decision(VelocityCommand.zero(), m.state, (BehaviourEvent.MOVE_OFF_COMPLETE,))

        if out.target_share >= cfg.reached_share:
            return self._reached(out, yaw_deg, now_s, position_ne_m)

        if out.phase is DecisionPhase.NO_EVIDENCE:
            if m.lost_since_s is None:
                m.lost_since_s = now_s
            if now_s - m.lost_since_s <= cfg.evidence_loss.memory_s:
                return Decision(out.command, m.state)  # the model's memory carries on
            events: tuple[BehaviourEvent, ...] = ()
            if m.state is not BehaviourState.EVIDENCE_LOST:
                self._enter(BehaviourState.EVIDENCE_LOST, now_s)
                events = (BehaviourEvent.EVIDENCE_LOST,)
            if cfg.evidence_loss.action == "search":
                cmd = VelocityCommand(0.0, 0.0, 0.0, cfg.evidence_loss.search_yaw_rate_deg_s)
            else:
                cmd = VelocityCommand.zero()
            return Decision(cmd, m.state, events)

        m.lost_since_s = None
        if m.state is BehaviourState.EVIDENCE_LOST:
            self._enter(BehaviourState.SEEKING, now_s)
            return Decision(out.command, m.state, (BehaviourEvent.EVIDENCE_REGAINED,))
        return Decision(out.command, m.state)

    def _reached(
        self,
        out: ControllerOutput,
        yaw_deg: float,
        now_s: float,
        position_ne_m: tuple[float, float] | None,
    ) -> Decision:
        cfg = self._cfg
        m = self._m
        m.targets_reached += 1
        offset_deg = 0.0
        if out.direction_body is not None:
            forward, right = out.direction_body[0], out.direction_body[1]
            if forward or right:
                offset_deg = math.degrees(math.atan2(right, forward))
        m.turn_sign = -1.0 if offset_deg > 0.0 else 1.0  # turn away from the target's side
        m.last_reached = None
        if math.isfinite(yaw_deg):
            bearing_deg = wrap_deg(yaw_deg + offset_deg)
            here = _finite_ne(position_ne_m)
            where = None
            if here is not None:
                ahead_m = cfg.suppression.ahead_m
                b = math.radians(bearing_deg)
                where = (here[0] + ahead_m * math.cos(b), here[1] + ahead_m * math.sin(b))
            m.last_reached = SuppressedTarget(
                bearing_deg, where, now_s + cfg.suppression.duration_s
            )
            if cfg.suppression.duration_s > 0.0:
                m.suppressed.append(m.last_reached)
        m.lost_since_s = None
        if cfg.on_reached == "next":
            self._enter(BehaviourState.STOPPING, now_s)
            return Decision(VelocityCommand.zero(), m.state, (BehaviourEvent.TARGET_REACHED,))
        self._enter(BehaviourState.DONE, now_s)
        request = MissionRequest.HOLD if cfg.on_reached == "hold" else MissionRequest.LAND
        return Decision(
            VelocityCommand.zero(),
            m.state,
            (BehaviourEvent.TARGET_REACHED, BehaviourEvent.MISSION_COMPLETE),
            request,
        )

    def _move_off(
        self, position_ne_m: tuple[float, float] | None, now_s: float
    ) -> Decision | None:
        """Fly forward until ``move_off_m`` from the reached target; None once done.

        Judged by distance when both the target's estimated position and the vehicle's are
        known, otherwise timed (after a 90 deg turn, from ``suppression.ahead_m`` away, the way
        out of ``move_off_m`` is ``sqrt(move_off^2 - ahead^2)`` at ``move_off_speed_m_s``). A
        move-off that takes far longer than that (held by a limit, position not tracking) ends
        anyway.
        """
        cfg = self._cfg
        m = self._m
        elapsed_s = now_s - m.state_since_s
        way_m = math.sqrt(max(cfg.move_off_m**2 - cfg.suppression.ahead_m**2, 0.0))
        expected_s = way_m / cfg.move_off_speed_m_s
        here = _finite_ne(position_ne_m)
        target = m.last_reached.position_ne_m if m.last_reached is not None else None
        if here is not None and target is not None:
            done = math.hypot(here[0] - target[0], here[1] - target[1]) >= cfg.move_off_m
        else:
            done = elapsed_s >= expected_s
        if done or elapsed_s > 2.0 * expected_s + 2.0:
            return None
        return Decision(VelocityCommand(cfg.move_off_speed_m_s, 0.0, 0.0, 0.0), m.state)

    def _turn(self, yaw_deg: float, now_s: float) -> Decision:
        cfg = self._cfg
        m = self._m
        elapsed_s = now_s - m.state_since_s
        if math.isfinite(yaw_deg) and math.isfinite(m.turn_start_yaw_deg):
            turned_deg = abs(wrap_deg(yaw_deg - m.turn_start_yaw_deg))
        else:
            turned_deg = elapsed_s * cfg.turn_rate_deg_s  # no heading: dead-reckon the turn
        # A turn that should have finished long ago ends anyway (heading not tracking).
        overdue = elapsed_s > 2.0 * cfg.turn_away_deg / cfg.turn_rate_deg_s + 2.0
        if turned_deg >= cfg.turn_away_deg or overdue:
            self._enter(BehaviourState.MOVING_OFF, now_s)
            return Decision(
                VelocityCommand.zero(), m.state, (BehaviourEvent.TURN_COMPLETE,),
                reset_controller=True,
            )
        return Decision(VelocityCommand(0.0, 0.0, 0.0, m.turn_sign * cfg.turn_rate_deg_s), m.state)
