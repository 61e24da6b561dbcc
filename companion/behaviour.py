"""Behaviours on top of the neural controller: target reached, local avoidance, sequential
navigation, and the evidence-loss policy.

Target reached / local avoidance (the paper's rule): when the share of the view that is target
reaches ``reached_share``, the vehicle stops (``stop_s``), turns away (``turn_away_deg`` at
``turn_rate_deg_s``, away from the side the target was on) and then, with ``on_reached: next``,
seeks the next target while the reached one is suppressed.

Suppression is done in image space by *yaw sector*: at the moment a target is reached its world
bearing (vehicle heading + bearing of the commanded direction in the image) is stored; for
``suppression.duration_s`` every evidence column whose world bearing (heading + pinhole bearing of
the column) lies within ``suppression.half_width_deg`` of a stored bearing is zeroed before the
controller sees the map. A sector is tied to the world, not the image, so it stays on the reached
target while the vehicle turns. (It also hides any other target behind it in that sector: the
price of needing no target identity.)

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
    DONE = "done"


class BehaviourEvent(enum.Enum):
    TARGET_REACHED = "target_reached"
    EVIDENCE_LOST = "evidence_lost"
    EVIDENCE_REGAINED = "evidence_regained"
    TURN_COMPLETE = "turn_complete"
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
class SuppressedSector:
    bearing_deg: float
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
    half_width_deg: float,
) -> np.ndarray:
    """Boolean (width,) mask, True for columns whose world bearing is inside a sector."""
    world = yaw_deg + column_bearings_deg(width, hfov_deg)
    mask = np.zeros(width, dtype=bool)
    for bearing in bearings_deg:
        diff = (world - bearing + 180.0) % 360.0 - 180.0
        mask |= np.abs(diff) <= half_width_deg
    return mask


@dataclass
class _Memory:
    state: BehaviourState = BehaviourState.SEEKING
    state_since_s: float = 0.0
    lost_since_s: float | None = None
    turn_start_yaw_deg: float = math.nan
    turn_sign: float = 1.0
    sectors: list[SuppressedSector] = field(default_factory=list)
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

    def suppressed_bearings_deg(self, now_s: float) -> list[float]:
        return [s.bearing_deg for s in self._m.sectors if s.until_s > now_s]

    def reset(self, now_s: float) -> None:
        """Start a new mission (keeps nothing, suppression included)."""
        self._m = _Memory(state_since_s=now_s)

    def mask_evidence(self, evidence_hw: np.ndarray, yaw_deg: float, now_s: float) -> np.ndarray:
        """Zero the columns of ``evidence_hw`` (H x W) that look into a suppressed sector."""
        self._m.sectors = [s for s in self._m.sectors if s.until_s > now_s]
        if not self._m.sectors or not math.isfinite(yaw_deg):
            return evidence_hw
        mask = sector_column_mask(
            evidence_hw.shape[1],
            yaw_deg,
            self._hfov_deg,
            [s.bearing_deg for s in self._m.sectors],
            self._cfg.suppression.half_width_deg,
        )
        if not mask.any():
            return evidence_hw
        out = evidence_hw.copy()
        out[:, mask] = 0.0
        return out

    def _enter(self, state: BehaviourState, now_s: float) -> None:
        self._m.state = state
        self._m.state_since_s = now_s

    def step(self, out: ControllerOutput, yaw_deg: float, now_s: float) -> Decision:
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

        if out.target_share >= cfg.reached_share:
            return self._reached(out, yaw_deg, now_s)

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

    def _reached(self, out: ControllerOutput, yaw_deg: float, now_s: float) -> Decision:
        cfg = self._cfg
        m = self._m
        m.targets_reached += 1
        offset_deg = 0.0
        if out.direction_body is not None:
            forward, right = out.direction_body[0], out.direction_body[1]
            if forward or right:
                offset_deg = math.degrees(math.atan2(right, forward))
        m.turn_sign = -1.0 if offset_deg > 0.0 else 1.0  # turn away from the target's side
        if math.isfinite(yaw_deg) and cfg.suppression.duration_s > 0.0:
            m.sectors.append(
                SuppressedSector(wrap_deg(yaw_deg + offset_deg), now_s + cfg.suppression.duration_s)
            )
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
            self._enter(BehaviourState.SEEKING, now_s)
            return Decision(
                VelocityCommand.zero(), m.state, (BehaviourEvent.TURN_COMPLETE,),
                reset_controller=True,
            )
        return Decision(VelocityCommand(0.0, 0.0, 0.0, m.turn_sign * cfg.turn_rate_deg_s), m.state)
