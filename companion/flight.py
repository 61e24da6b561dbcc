"""The flight state machine: the one owner of what the vehicle and the service are doing.

Everything that decides *whether* the service may act lives here; the control loop
(:mod:`companion.loop`) only runs the per-frame pipeline and the setpoint stream, and the service
(:mod:`companion.service`) wires the parts together and performs what this module allows.

- :class:`FlightState` and :data:`TRANSITIONS`: the states of a flight and the transitions between
  them, as data (:func:`mermaid` draws them; ``docs/architecture.md`` holds the drawing, checked
  by a test). The state is classified from the newest telemetry and what the service does
  (:meth:`Flight.state`), so it can never drift from the vehicle; :meth:`Flight.watch` follows it
  every control tick and logs each change (a change the table does not know is logged as
  ``undrawn``: the table is then wrong, and a test fails).
- :data:`COMMAND_ALLOWED_FROM`: in which states each operator command is allowed;
  :meth:`Flight.may` answers a :class:`Verdict` (allowed, or refused with the reason and what to
  do). :data:`ACTION_ALLOWED_FROM`: from which flight modes the service's own slow actions
  (escalation, mission end, security hold) may act; :meth:`Flight.judge_action` answers them.
- The escalation machine: :class:`FreshnessMonitor` (the end-to-end freshness deadline: zero
  velocity at once, then hold, then land or return), :class:`ModeGuard` (the pilot always wins),
  :class:`ModeWatch` (is the flight mode known?) and the escalation retries while idle.

All times are explicit wall-clock seconds, so tests drive it with a fake clock.
"""

from __future__ import annotations

import asyncio
import collections
import enum
import logging
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

from companion.config import EscalationAction, FailsafeAuditConfig, FreshnessConfig, ServiceConfig
from companion.errors import SafetyError
from companion.recorder import channels
from companion.safety import age_within
from companion.vehicle.base import Autopilot, FlightMode, TelemetrySnapshot

log = logging.getLogger(__name__)

#: While escalated to hold but the heartbeat still shows offboard, ask for hold again this often.
HOLD_RETRY_S = 2.0

#: MAVLink heartbeats (which carry the flight mode) come at 1 Hz: MAVSDK's flight-mode stream is
#: up to one period old in normal flight (measured against the SITL: max 1.0 s, median 0.55 s).
HEARTBEAT_PERIOD_S = 1.0

#: The autopilot checks its stream-loss timeout at its own rate, and the heartbeat reporting the
#: switch takes time to arrive: a mode counts only this long past the timeout.
FAILSAFE_MARGIN_S = 0.5


class EventSink(Protocol):
    def log(self, channel: str, t_s: float, message: dict[str, Any]) -> Any: ...


# --------------------------------------------------------------------------------------------
# States and transitions (data)
# --------------------------------------------------------------------------------------------


class FlightState(enum.Enum):
    """What the vehicle and the service are doing, as one state."""

    DISCONNECTED = "disconnected"  # link down, or the flight mode not known since a gap
    ON_GROUND = "on_ground"  # disarmed on the ground
    ARMED = "armed"  # armed on the ground
    TAKING_OFF = "taking_off"
    AIRBORNE = "airborne"  # airborne, nobody of ours commanding (after takeoff, after stop)
    STARTING = "starting"  # pre-streaming, or offboard asked for and not yet confirmed
    COMMANDING = "commanding"  # the service flies the vehicle (OFFBOARD/GUIDED confirmed)
    HOLDING = "holding"  # the escalation held the vehicle; land/return may follow
    LANDING = "landing"  # landing, as the service or the operator asked
    RETURNING = "returning"  # returning to launch, as the service or the operator asked
    PILOT = "pilot"  # overridden: the pilot (RC, ground station) flies in a mode of theirs
    FAILSAFE = "failsafe"  # the autopilot lands or returns on its own (battery, link loss, ...)


class Trigger(enum.Enum):
    """What moves the state (the labels of the drawing)."""

    LINK_UP = "link up"
    LINK_LOST = "link lost"
    ARM = "arm"
    DISARMED = "disarmed"
    TAKEOFF = "takeoff"
    AIRBORNE = "airborne"
    START = "start"
    OFFBOARD_CONFIRMED = "offboard confirmed"
    OFFBOARD_NOT_CONFIRMED = "offboard not confirmed: hold"
    STOP = "stop: hold"
    YIELD = "someone else's hold: yield"
    STALE_HOLD = "stale: hold"
    ESCALATE_LAND = "stale: land"
    ESCALATE_RETURN = "stale: return"
    MISSION_END = "mission end"
    LAND = "land"
    RETURN = "return"
    PILOT_MODE = "pilot mode"
    AUTOPILOT_FAILSAFE = "autopilot failsafe"
    TOUCHDOWN = "touchdown"


@dataclass(frozen=True, slots=True)
class Transition:
    source: FlightState
    trigger: Trigger
    target: FlightState


def _table() -> tuple[Transition, ...]:
    S, T = FlightState, Trigger
    rows: list[tuple[FlightState, Trigger, FlightState]] = [
        (S.DISCONNECTED, T.LINK_UP, S.ON_GROUND),
        (S.DISCONNECTED, T.LINK_UP, S.ARMED),
        (S.DISCONNECTED, T.LINK_UP, S.AIRBORNE),
        (S.DISCONNECTED, T.LINK_UP, S.HOLDING),
        (S.DISCONNECTED, T.LINK_UP, S.LANDING),
        (S.DISCONNECTED, T.LINK_UP, S.RETURNING),
        (S.DISCONNECTED, T.LINK_UP, S.PILOT),
        (S.DISCONNECTED, T.LINK_UP, S.FAILSAFE),
        (S.DISCONNECTED, T.LINK_UP, S.COMMANDING),
        (S.DISCONNECTED, T.LINK_UP, S.STARTING),
        (S.DISCONNECTED, T.LINK_UP, S.TAKING_OFF),
        (S.ON_GROUND, T.ARM, S.ARMED),
        (S.ARMED, T.DISARMED, S.ON_GROUND),
        (S.ARMED, T.TAKEOFF, S.TAKING_OFF),
        (S.ARMED, T.TAKEOFF, S.AIRBORNE),  # the takeoff mode came and went between two looks
        (S.ARMED, T.PILOT_MODE, S.PILOT),  # the pilot takes off (or takes over in the climb)
        (S.TAKING_OFF, T.AIRBORNE, S.AIRBORNE),
        (S.TAKING_OFF, T.DISARMED, S.ON_GROUND),
        (S.TAKING_OFF, T.TOUCHDOWN, S.ARMED),
        (S.TAKING_OFF, T.START, S.STARTING),
        (S.AIRBORNE, T.START, S.STARTING),
        (S.HOLDING, T.START, S.STARTING),
        (S.PILOT, T.START, S.STARTING),
        (S.STARTING, T.OFFBOARD_CONFIRMED, S.COMMANDING),
        (S.STARTING, T.OFFBOARD_NOT_CONFIRMED, S.AIRBORNE),
        (S.STARTING, T.OFFBOARD_NOT_CONFIRMED, S.HOLDING),
        (S.STARTING, T.STOP, S.AIRBORNE),
        (S.COMMANDING, T.STOP, S.AIRBORNE),
        (S.COMMANDING, T.MISSION_END, S.AIRBORNE),
        (S.COMMANDING, T.MISSION_END, S.LANDING),
        (S.COMMANDING, T.STALE_HOLD, S.HOLDING),
        (S.HOLDING, T.ESCALATE_LAND, S.LANDING),
        (S.HOLDING, T.ESCALATE_RETURN, S.RETURNING),
        (S.ARMED, T.LAND, S.LANDING),
        (S.TAKING_OFF, T.LAND, S.LANDING),
        (S.TAKING_OFF, T.RETURN, S.RETURNING),
    ]
    for source in (S.AIRBORNE, S.STARTING, S.COMMANDING, S.HOLDING, S.PILOT, S.FAILSAFE):
        rows.append((source, T.LAND, S.LANDING))
        rows.append((source, T.RETURN, S.RETURNING))
    rows += [(S.LANDING, T.RETURN, S.RETURNING), (S.RETURNING, T.LAND, S.LANDING)]
    for source in (S.TAKING_OFF, S.AIRBORNE, S.STARTING, S.COMMANDING, S.HOLDING, S.LANDING,
                   S.RETURNING, S.FAILSAFE):
        rows.append((source, T.PILOT_MODE, S.PILOT))
    for source in (S.TAKING_OFF, S.AIRBORNE, S.STARTING, S.COMMANDING, S.HOLDING, S.PILOT):
        rows.append((source, T.AUTOPILOT_FAILSAFE, S.FAILSAFE))
    rows += [(S.PILOT, T.STOP, S.AIRBORNE), (S.FAILSAFE, T.STOP, S.AIRBORNE),
             (S.HOLDING, T.STOP, S.AIRBORNE), (S.HOLDING, T.YIELD, S.AIRBORNE)]
    for source in (S.LANDING, S.RETURNING, S.FAILSAFE, S.PILOT, S.AIRBORNE):
        rows.append((source, T.TOUCHDOWN, S.ARMED))
        rows.append((source, T.TOUCHDOWN, S.ON_GROUND))
    for source in S:
        if source is not S.DISCONNECTED:
            rows.append((source, T.LINK_LOST, S.DISCONNECTED))
    return tuple(Transition(a, t, b) for a, t, b in rows)


#: Every transition the machine knows (several triggers may join the same two states).
TRANSITIONS: tuple[Transition, ...] = _table()

_EDGES = frozenset((t.source, t.target) for t in TRANSITIONS)


def mermaid() -> str:
    """The state diagram (Mermaid ``stateDiagram-v2``), generated from :data:`TRANSITIONS`.

    Transitions into DISCONNECTED (possible from every state) are drawn once, as a note.
    """
    lines = ["stateDiagram-v2", "    [*] --> disconnected"]
    joined: dict[tuple[FlightState, FlightState], list[str]] = {}
    for t in TRANSITIONS:
        if t.target is FlightState.DISCONNECTED:
            continue
        labels = joined.setdefault((t.source, t.target), [])
        if t.trigger.value not in labels:
            labels.append(t.trigger.value)
    for (source, target), labels in joined.items():
        lines.append(f"    {source.value} --> {target.value}: {' / '.join(labels)}")
    lines.append("    note right of disconnected: every state --> disconnected on link lost")
    return "\n".join(lines) + "\n"


# --------------------------------------------------------------------------------------------
# Operator commands and automatic actions: allowed or refused with a reason
# --------------------------------------------------------------------------------------------


class Command(enum.Enum):
    """Operator commands (in process or over the control socket)."""

    ARM = "arm"
    TAKEOFF = "takeoff"
    START = "start"
    STOP = "stop"
    LAND = "land"
    RETURN = "return"


class Action(enum.Enum):
    """Slow actions the service performs on its own (escalation, mission end, security)."""

    HOLD = "hold"
    LAND = "land"
    RETURN = "return"
    SECURITY_HOLD = "security_hold"


_S = FlightState
_AIR = frozenset({_S.TAKING_OFF, _S.AIRBORNE, _S.STARTING, _S.COMMANDING, _S.HOLDING,
                  _S.LANDING, _S.RETURNING, _S.PILOT, _S.FAILSAFE})

#: In which states each operator command is allowed. ``stop`` is always accepted (it stops
#: commanding; it holds only a vehicle the service flew). ``land`` and ``return`` are the
#: operator's emergency commands: allowed whenever the vehicle flies (``land`` also armed on the
#: ground), refused only on the ground where they would just change its mode.
COMMAND_ALLOWED_FROM: dict[Command, frozenset[FlightState]] = {
    Command.ARM: frozenset({_S.ON_GROUND, _S.ARMED}),
    Command.TAKEOFF: frozenset({_S.ARMED}),
    Command.START: frozenset({_S.TAKING_OFF, _S.AIRBORNE, _S.HOLDING, _S.PILOT, _S.STARTING,
                              _S.COMMANDING}),
    Command.STOP: frozenset(FlightState),
    Command.LAND: _AIR | {_S.ARMED, _S.DISCONNECTED},
    Command.RETURN: _AIR | {_S.DISCONNECTED},
}

#: The service's own slow actions only act on a vehicle it controls (the security hold also on one
#: holding); never on one landing, returning or flown by someone else.
ACTION_ALLOWED_FROM: dict[Action, frozenset[FlightMode]] = {
    Action.HOLD: frozenset({FlightMode.OFFBOARD}),
    Action.LAND: frozenset({FlightMode.OFFBOARD, FlightMode.HOLD}),
    Action.RETURN: frozenset({FlightMode.OFFBOARD, FlightMode.HOLD}),
    Action.SECURITY_HOLD: frozenset({FlightMode.OFFBOARD, FlightMode.HOLD}),
}

#: What each state means for an operator, and what to do instead, per refused command.
_DESCRIBE: dict[FlightState, str] = {
    _S.DISCONNECTED: "the link to the autopilot is down (or no heartbeat since it came back)",
    _S.ON_GROUND: "the vehicle is on the ground, disarmed",
    _S.ARMED: "the vehicle is armed on the ground",
    _S.TAKING_OFF: "the vehicle is taking off (airborne, in the autopilot's takeoff mode)",
    _S.AIRBORNE: "the vehicle is airborne and nobody of ours commands it",
    _S.STARTING: "the service is starting to command (pre-stream, offboard requested)",
    _S.COMMANDING: "the service is commanding the vehicle",
    _S.HOLDING: "the vehicle holds after the freshness escalation",
    _S.LANDING: "the vehicle is landing",
    _S.RETURNING: "the vehicle is returning to launch",
    _S.PILOT: "the pilot flies the vehicle",
    _S.FAILSAFE: "the autopilot's failsafe (or another ground station) is landing or returning "
    "the vehicle",
}

_TODO: dict[tuple[Command, FlightState], str] = {
    (Command.ARM, _S.DISCONNECTED): "check the link (`companion status`), then arm",
    (Command.TAKEOFF, _S.DISCONNECTED): "check the link (`companion status`)",
    (Command.TAKEOFF, _S.ON_GROUND): "run `companion arm` first",
    (Command.START, _S.DISCONNECTED): "wait for the link and a heartbeat (`companion status`)",
    (Command.START, _S.ON_GROUND): "start needs the vehicle armed and airborne: run "
    "`companion arm`, then `companion takeoff`",
    (Command.START, _S.ARMED): "start needs the vehicle armed and airborne: run "
    "`companion takeoff` first",
    (Command.START, _S.LANDING): "let it land; to fly again: `companion arm`, "
    "`companion takeoff`, `companion start`",
    (Command.START, _S.RETURNING): "let it return (or take over with the RC); then fly again "
    "from the ground",
    (Command.START, _S.FAILSAFE): "the autopilot's failsafe wins: find its cause (battery, link; "
    "`companion status`) and let it finish",
    (Command.LAND, _S.ON_GROUND): "nothing to land; to fly: `companion arm`, `companion takeoff`",
    (Command.RETURN, _S.ON_GROUND): "nothing to return; to fly: `companion arm`, "
    "`companion takeoff`",
    (Command.RETURN, _S.ARMED): "it has not taken off; `companion land` disarms it, or take off",
}

#: What to do after a ``stop`` that found nothing to stop, per state.
_STOP_TODO: dict[FlightState, str] = {
    _S.DISCONNECTED: "the autopilot's failsafe decides; check the link (`companion status`)",
    _S.ON_GROUND: "to fly: `companion arm`, `companion takeoff`, `companion start`",
    _S.ARMED: "to fly: `companion takeoff`, `companion start`; `companion land` to disarm",
    _S.TAKING_OFF: "`companion start` once airborne, or `companion land`",
    _S.AIRBORNE: "`companion start` flies the mission; `companion land` or `companion return`",
    _S.HOLDING: "`companion start` flies again; `companion land` or `companion return`",
    _S.LANDING: "let it land (or take over with the RC)",
    _S.RETURNING: "let it return (or take over with the RC); `companion land` lands here",
    _S.PILOT: "the pilot keeps it; `companion start` takes control back",
    _S.FAILSAFE: "the autopilot's failsafe wins; find its cause (`companion status`)",
}

_TODO_DEFAULT: dict[Command, str] = {
    Command.ARM: "it is flying or busy; land first (`companion land`)",
    Command.TAKEOFF: "takeoff only from the ground, armed; to change height while flying, let "
    "the mission fly, or land first (`companion land`)",
    Command.START: "see `companion status`",
    Command.STOP: "",
    Command.LAND: "see `companion status`",
    Command.RETURN: "see `companion status`",
}


@dataclass(frozen=True, slots=True)
class Verdict:
    """The answer: allowed (maybe with a note), or refused with the reason and what to do."""

    allowed: bool
    state: FlightState
    reason: str = ""
    todo: str = ""
    note: str | None = None

    def message(self, what: str) -> str:
        text = f"{what}: refused: {self.reason}" if not self.allowed else f"{what}: {self.note}"
        return f"{text}; {self.todo}" if self.todo else text

    def check(self, what: str) -> None:
        """Raise :class:`SafetyError` (naming the reason and what to do) when refused."""
        if not self.allowed:
            raise SafetyError(self.message(what))


def refusal(command: Command, state: FlightState) -> Verdict:
    todo = _TODO.get((command, state), _TODO_DEFAULT[command])
    return Verdict(False, state, _DESCRIBE[state], todo)


# --------------------------------------------------------------------------------------------
# Freshness deadline and escalation
# --------------------------------------------------------------------------------------------


class Escalation(enum.IntEnum):
    """Escalation stages, in order; a higher stage never goes back without a reset."""

    FRESH = 0
    ZERO_VELOCITY = 1
    HOLD = 2
    LAND = 3
    RETURN = 4


class StaleReason(enum.Enum):
    """Why a setpoint was not fresh."""

    NO_FRAME = "no_frame"
    FRAME_STALE = "frame_stale"
    TELEMETRY_STALE = "telemetry_stale"


class FreshnessMonitor:
    """The end-to-end freshness deadline with its escalation.

    ``update(now_s, frame_capture_s, telemetry_age_s)``: the setpoint about to be sent is fresh when
    its frame was captured at most ``deadline_s`` ago and the telemetry is at most
    ``telemetry_deadline_s`` old. While stale: ``ZERO_VELOCITY`` at once, ``HOLD`` after
    ``hold_after_s``, then ``LAND``/``RETURN`` ``escalate_after_s`` later. ZERO_VELOCITY recovers
    by itself when freshness returns; HOLD and beyond are latched until :meth:`reset` (a new
    explicit start).
    """

    def __init__(self, cfg: FreshnessConfig) -> None:
        self._cfg = cfg
        self._stale_since_s: float | None = None
        self._stage = Escalation.FRESH
        self.reason: StaleReason | None = None

    @property
    def stage(self) -> Escalation:
        return self._stage

    def reset(self) -> None:
        self._stale_since_s = None
        self._stage = Escalation.FRESH
        self.reason = None

    def update(
        self, now_s: float, frame_capture_s: float | None, telemetry_age_s: float
    ) -> Escalation:
        cfg = self._cfg
        reason: StaleReason | None = None
        if frame_capture_s is None:
            reason = StaleReason.NO_FRAME
        elif not age_within(now_s - frame_capture_s, cfg.deadline_s):
            reason = StaleReason.FRAME_STALE
        elif not age_within(telemetry_age_s, cfg.telemetry_deadline_s):
            reason = StaleReason.TELEMETRY_STALE
        if reason is None and self._stage <= Escalation.ZERO_VELOCITY:
            self._stale_since_s = None
            self._stage = Escalation.FRESH
            self.reason = None
            return self._stage
        if reason is not None:
            self.reason = reason
            if self._stale_since_s is None:
                self._stale_since_s = now_s
        if self._stale_since_s is None:  # latched stage, fresh again: keep the stage
            return self._stage
        stale_for_s = now_s - self._stale_since_s
        stage = Escalation.ZERO_VELOCITY
        if stale_for_s >= cfg.hold_after_s:
            stage = Escalation.HOLD
        if stale_for_s >= cfg.hold_after_s + cfg.escalate_after_s:
            stage = (
                Escalation.LAND if cfg.escalate_to is EscalationAction.LAND else Escalation.RETURN
            )
        self._stage = max(self._stage, stage)
        return self._stage


# --------------------------------------------------------------------------------------------
# Pilot always wins; is the flight mode known?
# --------------------------------------------------------------------------------------------


class GuardState(enum.Enum):
    IDLE = "idle"  # not commanding
    AWAITING_MODE = "awaiting_mode"  # offboard requested, heartbeat not yet OFFBOARD
    ENGAGED = "engaged"  # heartbeat shows OFFBOARD/GUIDED: we may command
    OVERRIDDEN = "overridden"  # the vehicle left OFFBOARD/GUIDED: we stopped; needs a new start
    FAILED = "failed"  # the mode never became OFFBOARD/GUIDED within the deadline


class ModeGuard:
    """Judges from the heartbeat's flight mode whether the service may command.

    :meth:`request` when the service asks for offboard; :meth:`observe` on every tick. Once
    ENGAGED, any other mode makes it OVERRIDDEN, which only :meth:`request` (a new explicit start)
    leaves. :meth:`release` when the service itself leaves offboard (stop, hold, land).
    """

    def __init__(self, confirm_timeout_s: float) -> None:
        self._confirm_timeout_s = confirm_timeout_s
        self._state = GuardState.IDLE
        self._requested_s = 0.0
        self.override_mode: FlightMode | None = None

    @property
    def state(self) -> GuardState:
        return self._state

    def request(self, now_s: float) -> None:
        self._state = GuardState.AWAITING_MODE
        self._requested_s = now_s
        self.override_mode = None

    def release(self) -> None:
        if self._state in (GuardState.AWAITING_MODE, GuardState.ENGAGED):
            self._state = GuardState.IDLE

    def observe(self, mode: FlightMode, now_s: float) -> GuardState:
        if self._state is GuardState.AWAITING_MODE:
            if mode is FlightMode.OFFBOARD:
                self._state = GuardState.ENGAGED
            elif now_s - self._requested_s > self._confirm_timeout_s:
                self._state = GuardState.FAILED
        elif self._state is GuardState.ENGAGED and mode is not FlightMode.OFFBOARD:
            self._state = GuardState.OVERRIDDEN
            self.override_mode = mode
        return self._state

    @property
    def may_command(self) -> bool:
        return self._state is GuardState.ENGAGED


def mode_is_fresh(tel: TelemetrySnapshot, now_s: float, telemetry_deadline_s: float) -> bool:
    """Whether the heartbeat's flight mode in ``tel`` is recent enough to act on: at most
    ``telemetry_deadline_s`` plus two heartbeat periods old (one lost heartbeat on a radio link is
    normal), and not from the future."""
    return age_within(now_s - tel.t_mode_s, telemetry_deadline_s + 2.0 * HEARTBEAT_PERIOD_S)


class ModeWatch:
    """The one notion of "the flight mode is known", for commanding and for mode commands alike.

    The heartbeat's flight mode may be acted on when the link is up, positions are fresh (within
    ``telemetry_deadline_s``), the mode itself is fresh (:func:`mode_is_fresh`), and the heartbeat
    that carried it arrived after the last telemetry gap. Positions (20 Hz) come back from a link
    loss before the next heartbeat (1 Hz): until that heartbeat, the mode held dates from before
    the loss, when the pilot or the autopilot's failsafe may have changed it.

    After the service ended the setpoint stream itself (:meth:`stream_ended`), the autopilot's
    stream-loss failsafe may still switch modes up to its timeout later: until then a heartbeat
    showing OFFBOARD/GUIDED may be one the failsafe is about to overrule, so only heartbeats from
    after that count.

    :meth:`known` both answers and watches: call it every control tick (in every loop mode), so
    that a gap is seen even while nobody needs the answer. Times are wall-clock seconds.
    """

    def __init__(self, telemetry_deadline_s: float) -> None:
        self._deadline_s = telemetry_deadline_s
        self._gap_s = -math.inf  # the last time telemetry was seen stale or the link down
        self._settle_s = 0.0
        self._settled_s = -math.inf  # heartbeats count from here after a stream the service ended

    def stream_ended(self, now_s: float, failsafe_timeout_s: float) -> None:
        """The service ended the setpoint stream; the autopilot reacts within the timeout."""
        self._settle_s = failsafe_timeout_s + FAILSAFE_MARGIN_S
        self._settled_s = now_s + self._settle_s

    def known(self, tel: TelemetrySnapshot, now_s: float) -> bool:
        # A clock stepped back (NTP at boot) must not leave these in the future: no heartbeat
        # could ever be newer. (A heartbeat stamped before the step fails mode_is_fresh.)
        self._gap_s = min(self._gap_s, now_s)
        self._settled_s = min(self._settled_s, now_s + self._settle_s)
        if not tel.connected or not age_within(tel.position_age_s(now_s), self._deadline_s):
            self._gap_s = now_s
            return False
        after_s = max(self._gap_s, self._settled_s)
        return tel.t_mode_s >= after_s and mode_is_fresh(tel, now_s, self._deadline_s)


def stream_loss_timeout_s(autopilot: Autopilot, audit: FailsafeAuditConfig) -> float:
    """The longest time the autopilot may take to act on a setpoint stream that stopped: the
    bound the failsafe audit enforces (PX4 ``COM_OF_LOSS_T``, ArduCopter ``GUID_TIMEOUT``)."""
    if autopilot is Autopilot.PX4:
        return audit.px4_max_offboard_loss_s
    if autopilot is Autopilot.ARDUPILOT:
        return audit.ardupilot_max_guided_timeout_s
    return max(audit.px4_max_offboard_loss_s, audit.ardupilot_max_guided_timeout_s)


# --------------------------------------------------------------------------------------------
# The machine
# --------------------------------------------------------------------------------------------


class LoopMode(enum.Enum):
    """Whether the service commands the vehicle (what the setpoint stream does)."""

    IDLE = "idle"  # not commanding (on the ground, stopped, overridden, escalated)
    PRESTREAM = "prestream"  # streaming zero setpoints before the switch to offboard
    ACTIVE = "active"  # commanding


@dataclass(frozen=True, slots=True)
class LoopEvent:
    """Something that happened: ``name`` (e.g. ``committed``, ``target_reached``,
    ``pilot_override``, ``escalate_hold``, ``corrupt_frame``), wall time, and details.
    Decision and target events carry ``position_ned_m`` (from telemetry, relative to home)."""

    t_s: float
    name: str
    fields: dict[str, Any]


class ModeChange(enum.Enum):
    """What :meth:`Flight.observe_mode` saw while commanding."""

    NONE = "none"
    OVERRIDDEN = "overridden"
    NOT_CONFIRMED = "not_confirmed"


#: Modes in which the pilot (RC or a ground station) flies.
PILOT_MODES = frozenset({
    FlightMode.MANUAL, FlightMode.ALTCTL, FlightMode.POSCTL, FlightMode.ACRO,
    FlightMode.STABILIZED, FlightMode.RATTITUDE, FlightMode.MISSION, FlightMode.FOLLOW_ME,
    FlightMode.OTHER,
})

_ESCALATION_ACTION = {
    Escalation.HOLD: Action.HOLD,
    Escalation.LAND: Action.LAND,
    Escalation.RETURN: Action.RETURN,
}


class Flight:
    """The flight state machine (see the module docstring): one instance per service.

    It holds the commanding mode, the pilot guard, the mode watch, the freshness escalation, the
    operator epoch and the event log; :meth:`watch` follows the :class:`FlightState` every tick.
    Slow actions it asks for go to :attr:`actions` (the service's action runner performs them),
    or to ``request_action`` when given (unit tests of the loop).
    """

    def __init__(
        self,
        config: ServiceConfig,
        *,
        request_action: Callable[[Action], None] | None = None,
        recorder: EventSink | None = None,
    ) -> None:
        self._cfg = config
        #: The slow actions asked for, each with the operator epoch it was asked in (the
        #: service's action runner performs them), unless ``request_action`` takes them.
        self.actions: asyncio.Queue[tuple[Action, int]] = asyncio.Queue(maxsize=64)
        self._request_action = request_action if request_action is not None else self._enqueue
        self._recorder = recorder
        self.freshness = FreshnessMonitor(config.freshness)
        self.guard = ModeGuard(config.link.mode_confirm_timeout_s)
        self.mode_watch = ModeWatch(config.freshness.telemetry_deadline_s)
        self.mode = LoopMode.IDLE
        #: Bumped by every operator command: an action asked for before it is stale.
        self.epoch = 0
        self.escalated_to = Escalation.FRESH
        self._hold_requested_s = -math.inf
        #: Whether the escalation's hold was performed: None pending, False skipped or failed.
        #: A HOLD seen after a skipped hold is someone else's (a failsafe's, a pilot's LOITER).
        self._hold_ours: bool | None = None
        #: The last landing/return mode the service (operator or automatic) asked for; a LAND or
        #: RETURN it did not ask for is the autopilot's failsafe (or another ground station).
        self._asked_mode: FlightMode | None = None
        self.state_now = FlightState.DISCONNECTED
        self.undrawn: list[tuple[FlightState, FlightState]] = []
        self.events: collections.deque[LoopEvent] = collections.deque(maxlen=500)
        self.event_added = asyncio.Event()
        self.last_event: str | None = None
        self.last_t_s = 0.0  # the time of the newest event or state change

    # --- events -------------------------------------------------------------------------------

    def emit(self, now_s: float, name: str, **fields: Any) -> None:
        self.last_event = name
        self.last_t_s = now_s
        self.events.append(LoopEvent(now_s, name, fields))
        if self._recorder is not None:
            self._recorder.log(channels.DECISION, now_s, {"event": name, **fields})
        self.event_added.set()
        self.event_added.clear()

    # --- the state ----------------------------------------------------------------------------

    def state(self, tel: TelemetrySnapshot, mode_known: bool) -> FlightState:
        """Classify the flight from telemetry and what the service does."""
        if not tel.connected or (tel.in_air and not mode_known):
            return FlightState.DISCONNECTED
        if not tel.in_air:
            if tel.armed and tel.flight_mode is FlightMode.LAND:
                return FlightState.LANDING if self._asked_mode is FlightMode.LAND else (
                    FlightState.ARMED)
            return FlightState.ARMED if tel.armed else FlightState.ON_GROUND
        if self.mode is not LoopMode.IDLE:
            return (FlightState.COMMANDING if self.guard.state is GuardState.ENGAGED
                    else FlightState.STARTING)
        mode = tel.flight_mode
        if mode in (FlightMode.LAND, FlightMode.RETURN_TO_LAUNCH):
            if mode is not self._asked_mode:
                return FlightState.FAILSAFE
            return FlightState.LANDING if mode is FlightMode.LAND else FlightState.RETURNING
        if mode is FlightMode.TAKEOFF:
            return FlightState.TAKING_OFF
        if mode in PILOT_MODES:
            return FlightState.PILOT
        if self.escalated_to >= Escalation.HOLD and mode in (FlightMode.HOLD, FlightMode.OFFBOARD):
            return FlightState.HOLDING  # (OFFBOARD: the escalation's hold not yet performed)
        return FlightState.AIRBORNE

    def watch(self, tel: TelemetrySnapshot, now_s: float) -> bool:
        """Every control tick: whether the flight mode is known; follows the state."""
        mode_known = self.mode_watch.known(tel, now_s)
        self._follow(tel, mode_known, now_s)
        return mode_known

    def _follow(self, tel: TelemetrySnapshot, mode_known: bool, now_s: float) -> FlightState:
        self.last_t_s = now_s
        state = self.state(tel, mode_known)
        if state is not self.state_now:
            drawn = (self.state_now, state) in _EDGES
            if not drawn:
                self.undrawn.append((self.state_now, state))
                log.warning("flight state %s -> %s is not in the drawn table",
                            self.state_now.value, state.value)
            if self._recorder is not None:
                self._recorder.log(channels.DECISION, now_s, {
                    "event": "flight_state", "from": self.state_now.value, "to": state.value,
                    **({} if drawn else {"undrawn": True}),
                })
            self.state_now = state
        return state

    # --- operator commands --------------------------------------------------------------------

    def operator_acts(self) -> None:
        """An operator command arrived: actions asked for before it are stale."""
        self.epoch += 1

    def may(self, command: Command, tel: TelemetrySnapshot, now_s: float) -> Verdict:
        """Whether ``command`` is allowed now; refused verdicts say why and what to do."""
        mode_known = self.mode_watch.known(tel, now_s)
        state = self._follow(tel, mode_known, now_s)
        if command is Command.ARM and tel.armed:
            return Verdict(True, state, note="already armed")
        if state not in COMMAND_ALLOWED_FROM[command]:
            return refusal(command, state)
        note: str | None = None
        if command is Command.START and self.mode is LoopMode.ACTIVE and self.guard.may_command:
            note = "already started"
        elif command is Command.STOP and self.mode is LoopMode.IDLE:
            note = (f"was not commanding; {_DESCRIBE[state]} (mode {tel.flight_mode.value}); "
                    f"{_STOP_TODO.get(state, 'see `companion status`')}")
        return Verdict(True, state, note=note)

    def check_altitude(self, what: str, altitude_m: float) -> None:
        """Any altitude the service asks the autopilot for lies between floor and ceiling."""
        safety = self._cfg.safety
        if not safety.altitude_floor_m < altitude_m < safety.altitude_ceiling_m:
            raise SafetyError(
                f"{what}: altitude {altitude_m:g} m; allowed: between safety.altitude_floor_m "
                f"({safety.altitude_floor_m:g}) and safety.altitude_ceiling_m "
                f"({safety.altitude_ceiling_m:g})"
            )

    def asked(self, mode: FlightMode | None) -> None:
        """The service (operator or automatic) asked the vehicle for LAND / RETURN / nothing."""
        self._asked_mode = mode

    # --- commanding ---------------------------------------------------------------------------

    def begin_prestream(self, now_s: float) -> None:
        self.freshness.reset()
        self.escalated_to = Escalation.FRESH
        self.mode = LoopMode.PRESTREAM
        self._asked_mode = None
        self.emit(now_s, "prestream")

    def engage(self, now_s: float) -> None:
        """Offboard was requested: command once the heartbeat confirms the mode."""
        self.guard.request(now_s)
        self.mode = LoopMode.ACTIVE
        self.emit(now_s, "offboard_requested")

    def disengage(self, now_s: float, why: str) -> None:
        """Stop commanding at once (the caller then leaves offboard or lets the pilot have it)."""
        self.guard.release()
        self.mode = LoopMode.IDLE
        self.emit(now_s, why)

    def cancel_escalation(self, now_s: float, why: str = "escalation_cancelled") -> None:
        """Forget a pending hold -> land/return escalation (an operator or the pilot acted)."""
        pending = self.escalated_to, self.freshness.stage
        if any(stage is not Escalation.FRESH for stage in pending):
            self.emit(now_s, why)
        self.escalated_to = Escalation.FRESH
        self.freshness.reset()

    def observe_mode(self, tel: TelemetrySnapshot, now_s: float) -> ModeChange:
        """While commanding: the pilot always wins, and offboard must be confirmed in time."""
        if self.mode is not LoopMode.ACTIVE:
            return ModeChange.NONE
        state = self.guard.observe(tel.flight_mode, now_s)
        if state is GuardState.OVERRIDDEN:
            self.mode = LoopMode.IDLE
            self.emit(now_s, "pilot_override", mode=tel.flight_mode.value)
            return ModeChange.OVERRIDDEN
        if state is GuardState.FAILED:
            self.mode = LoopMode.IDLE
            self.emit(now_s, "offboard_not_confirmed", mode=tel.flight_mode.value)
            return ModeChange.NOT_CONFIRMED
        return ModeChange.NONE

    def request(self, action: Action) -> None:
        self._request_action(action)

    def _enqueue(self, action: Action) -> None:
        try:
            self.actions.put_nowait((action, self.epoch))
        except asyncio.QueueFull:  # the runner is stuck on the link: a repeat adds nothing
            if self._recorder is not None:
                self._recorder.log(channels.DECISION, self.last_t_s, {
                    "event": f"action_{action.value}_dropped", "why": "action queue full"})

    def freshness_update(
        self, now_s: float, frame_capture_s: float | None, telemetry_age_s: float
    ) -> Escalation:
        """While commanding: the escalation stage of the setpoint about to be sent."""
        return self.freshness.update(now_s, frame_capture_s, telemetry_age_s)

    def may_command(self, stage: Escalation) -> bool:
        return stage is Escalation.FRESH and self.guard.may_command

    def mission_end(self, action: Action) -> None:
        """The behaviour finished the mission: stop commanding, hold or land."""
        if self.mode is LoopMode.ACTIVE:
            self.guard.release()
            self.mode = LoopMode.IDLE
            self._request_action(action)

    def escalate(self, stage: Escalation, now_s: float) -> None:
        if stage <= self.escalated_to:
            return
        self.escalated_to = stage
        self._hold_requested_s = now_s
        if stage is Escalation.HOLD:
            self._hold_ours = None
        reason = self.freshness.reason.value if self.freshness.reason else None
        if self.mode is LoopMode.ACTIVE:
            self.guard.release()
            self.mode = LoopMode.IDLE
        action = _ESCALATION_ACTION[stage]
        self.emit(now_s, f"escalate_{action.value}", reason=reason)
        self._request_action(action)

    def idle_tick(self, tel: TelemetrySnapshot, now_s: float, mode_known: bool) -> Escalation:
        """While not commanding: run an escalation on toward land/return, yield it, or retry."""
        if self.escalated_to is Escalation.HOLD:
            # Escalated earlier (hold): keep the clock running toward land / return, unless the
            # vehicle is no longer holding (pilot, ground station or failsafe took over: it wins).
            # MAVSDK reports PX4 HOLD and ArduCopter BRAKE/LOITER alike as HOLD (checked in SITL).
            # (Any HOLD reading will do: before the escalation the vehicle was in OFFBOARD.)
            someone_elses_hold = tel.flight_mode is FlightMode.HOLD and self._hold_ours is False
            if tel.flight_mode not in (FlightMode.HOLD, FlightMode.OFFBOARD) or someone_elses_hold:
                self.cancel_escalation(now_s, f"escalation_yielded_to_{tel.flight_mode.value}")
                return self.freshness.stage
            stage = self.freshness.update(now_s, None, math.inf)
            if stage > self.escalated_to:
                self.escalate(stage, now_s)
            elif (
                tel.flight_mode is FlightMode.OFFBOARD
                and mode_known
                and now_s - self._hold_requested_s >= HOLD_RETRY_S
            ):
                # Still in offboard with nobody streaming (the hold was lost or skipped while
                # the link was down): ask again.
                self._hold_requested_s = now_s
                self._hold_ours = None
                self.emit(now_s, "escalate_hold_retry")
                self._request_action(Action.HOLD)
            return stage
        if (
            # Escalated to land / return: if that was skipped (link down at the time) and the
            # link is back with the vehicle still ours (OFFBOARD, or the HOLD we asked for), ask
            # again. Any other mode (landing, returning, the pilot's) is left alone.
            self.escalated_to in (Escalation.LAND, Escalation.RETURN)
            and (
                tel.flight_mode is FlightMode.OFFBOARD
                or (tel.flight_mode is FlightMode.HOLD and self._hold_ours is not False)
            )
            and mode_known
            and now_s - self._hold_requested_s >= HOLD_RETRY_S
        ):
            action = Action.LAND if self.escalated_to is Escalation.LAND else Action.RETURN
            self._hold_requested_s = now_s
            self.emit(now_s, f"escalate_{action.value}_retry")
            self._request_action(action)
        return self.freshness.stage

    # --- automatic actions --------------------------------------------------------------------

    def judge_action(
        self, action: Action, epoch: int, tel: TelemetrySnapshot, now_s: float
    ) -> Verdict:
        """Whether a slow action asked for in operator epoch ``epoch`` may be performed now."""
        state = self.state_now
        if epoch != self.epoch:
            return Verdict(False, state, "operator acted since")
        if not self.mode_watch.known(tel, now_s):
            # Link down, or back without a heartbeat since: the autopilot's own failsafe acts,
            # and a command sent now (or retransmitted by MAVSDK once the link is back) could
            # override it.
            return Verdict(False, state, "link down or flight mode not known since the "
                           "telemetry gap")
        if tel.flight_mode not in ACTION_ALLOWED_FROM[action]:
            # Someone else (pilot, ground station, failsafe) flies now: they win.
            return Verdict(False, state, f"vehicle in {tel.flight_mode.value}")
        return Verdict(True, state)

    def action_outcome(self, action: Action, *, performed: bool) -> None:
        """The word on an action this machine asked for: performed, or skipped/failed."""
        if action is Action.HOLD:
            self._hold_ours = performed
        if performed and action is Action.LAND:
            self._asked_mode = FlightMode.LAND
        elif performed and action is Action.RETURN:
            self._asked_mode = FlightMode.RETURN_TO_LAUNCH
