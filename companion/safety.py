"""The safety rules: the ONE place where limits are enforced.

- :class:`SafetyEnvelope` limits every setpoint from the newest telemetry: horizontal speed,
  vertical speed and yaw rate; altitude floor and ceiling (height above home); geofence radius
  from home; stale or missing telemetry gives zero velocity.
- :class:`FreshnessMonitor` owns the end-to-end freshness deadline (frame capture to setpoint):
  stale means zero velocity at once, then hold, then land or return.
- :class:`ModeGuard` is the pilot-always-wins rule: once the heartbeat shows the vehicle left
  OFFBOARD/GUIDED, the service stops commanding until a new explicit start.
- :func:`audit_failsafes` checks the autopilot's own failsafe parameters before arming.

All functions are pure or small state machines driven by explicit times (seconds), so tests
drive them with a fake clock.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

from companion.config import (
    EscalationAction,
    FailsafeAuditConfig,
    FreshnessConfig,
    SafetyConfig,
)
from companion.errors import SafetyError
from companion.types import VelocityCommand
from companion.vehicle.base import Autopilot, FlightMode, TelemetrySnapshot

#: Time constant (s) of the braking bands near the altitude limits and the geofence: the allowed
#: speed toward a limit is the remaining distance divided by this.
BRAKING_TIME_S = 1.0


#: MAVLink heartbeats (which carry the flight mode) come at 1 Hz: MAVSDK's flight-mode stream is
#: up to one period old in normal flight (measured against the SITL: max 1.0 s, median 0.55 s).
HEARTBEAT_PERIOD_S = 1.0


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


#: The autopilot checks its stream-loss timeout at its own rate, and the heartbeat reporting the
#: switch takes time to arrive: a mode counts only this long past the timeout.
FAILSAFE_MARGIN_S = 0.5


def stream_loss_timeout_s(autopilot: Autopilot, audit: FailsafeAuditConfig) -> float:
    """The longest time the autopilot may take to act on a setpoint stream that stopped: the
    bound the failsafe audit enforces (PX4 ``COM_OF_LOSS_T``, ArduCopter ``GUID_TIMEOUT``)."""
    if autopilot is Autopilot.PX4:
        return audit.px4_max_offboard_loss_s
    if autopilot is Autopilot.ARDUPILOT:
        return audit.ardupilot_max_guided_timeout_s
    return max(audit.px4_max_offboard_loss_s, audit.ardupilot_max_guided_timeout_s)


def age_within(age_s: float, deadline_s: float) -> bool:
    """True when ``age_s`` (now minus a wall-clock time stamp) counts as fresh for ``deadline_s``.

    Time stamps are wall-clock (``time.time()``: the camera's capture time crosses processes), so a
    clock stepped backwards (NTP at boot on a Raspberry Pi, which has no RTC) makes old data look
    younger than it is, even "from the future". A stamp more than ``deadline_s`` in the future is
    therefore stale too: a frozen camera can never stay fresh by a clock step. NaN is stale.
    """
    return -deadline_s <= age_s <= deadline_s


class LimitReason(enum.Enum):
    """Why the envelope changed a setpoint."""

    INVALID_COMMAND = "invalid_command"
    TELEMETRY_STALE = "telemetry_stale"
    SPEED = "speed"
    VERTICAL_SPEED = "vertical_speed"
    YAW_RATE = "yaw_rate"
    ALTITUDE_FLOOR = "altitude_floor"
    ALTITUDE_CEILING = "altitude_ceiling"
    GEOFENCE = "geofence"


@dataclass(frozen=True, slots=True)
class Limited:
    """A setpoint after the envelope, and the rules that changed it."""

    command: VelocityCommand
    reasons: frozenset[LimitReason]


def body_to_ned(forward_m_s: float, right_m_s: float, yaw_deg: float) -> tuple[float, float]:
    """Rotate a horizontal body (FRD) velocity into NED (north, east) by the heading."""
    yaw = math.radians(yaw_deg)
    c, s = math.cos(yaw), math.sin(yaw)
    return forward_m_s * c - right_m_s * s, forward_m_s * s + right_m_s * c


def ned_to_body(north_m_s: float, east_m_s: float, yaw_deg: float) -> tuple[float, float]:
    """Inverse of :func:`body_to_ned`."""
    yaw = math.radians(yaw_deg)
    c, s = math.cos(yaw), math.sin(yaw)
    return north_m_s * c + east_m_s * s, -north_m_s * s + east_m_s * c


class SafetyEnvelope:
    """Limits setpoints from telemetry (see the module docstring)."""

    def __init__(self, safety: SafetyConfig, telemetry_deadline_s: float) -> None:
        self._cfg = safety
        self._telemetry_deadline_s = telemetry_deadline_s

    def limit(self, command: VelocityCommand, tel: TelemetrySnapshot, now_s: float) -> Limited:
        cfg = self._cfg
        values = (command.forward_m_s, command.right_m_s, command.down_m_s, command.yawspeed_deg_s)
        if not all(math.isfinite(v) for v in values):
            return Limited(VelocityCommand.zero(), frozenset({LimitReason.INVALID_COMMAND}))
        needed = (tel.relative_altitude_m, tel.north_m, tel.east_m, tel.yaw_deg)
        if (
            not tel.connected
            or not all(math.isfinite(v) for v in needed)
            or not age_within(tel.position_age_s(now_s), self._telemetry_deadline_s)
        ):
            return Limited(VelocityCommand.zero(), frozenset({LimitReason.TELEMETRY_STALE}))

        reasons: set[LimitReason] = set()
        forward, right, down, yaw_rate = values

        # Altitude floor and ceiling (height above home, up positive; "down" is FRD).
        alt = tel.relative_altitude_m
        if alt < cfg.altitude_floor_m:
            down = -cfg.recovery_speed_m_s
            reasons.add(LimitReason.ALTITUDE_FLOOR)
        elif down > 0.0:
            allowed_down = (alt - cfg.altitude_floor_m) / BRAKING_TIME_S
            if down > allowed_down:
                down = allowed_down
                reasons.add(LimitReason.ALTITUDE_FLOOR)
        if alt > cfg.altitude_ceiling_m:
            down = cfg.recovery_speed_m_s
            reasons.add(LimitReason.ALTITUDE_CEILING)
        elif down < 0.0:
            allowed_up = (cfg.altitude_ceiling_m - alt) / BRAKING_TIME_S
            if -down > allowed_up:
                down = -allowed_up
                reasons.add(LimitReason.ALTITUDE_CEILING)

        # Geofence: a horizontal radius around home.
        distance = math.hypot(tel.north_m, tel.east_m)
        if distance > 0.0:
            un, ue = tel.north_m / distance, tel.east_m / distance
            vn, ve = body_to_ned(forward, right, tel.yaw_deg)
            outward = vn * un + ve * ue
            allowed_out = (cfg.geofence_radius_m - distance) / BRAKING_TIME_S
            if distance > cfg.geofence_radius_m:
                vn, ve = vn - outward * un, ve - outward * ue  # no motion along the radius...
                vn, ve = vn - cfg.recovery_speed_m_s * un, ve - cfg.recovery_speed_m_s * ue
                reasons.add(LimitReason.GEOFENCE)  # ...except back inside
            elif outward > allowed_out:
                vn, ve = vn - (outward - allowed_out) * un, ve - (outward - allowed_out) * ue
                reasons.add(LimitReason.GEOFENCE)
            forward, right = ned_to_body(vn, ve, tel.yaw_deg)

        # Rate limits last, so they always hold.
        speed = math.hypot(forward, right)
        if speed > cfg.max_speed_m_s:
            scale = cfg.max_speed_m_s / speed
            forward, right = forward * scale, right * scale
            reasons.add(LimitReason.SPEED)
        if abs(down) > cfg.max_vertical_speed_m_s:
            down = math.copysign(cfg.max_vertical_speed_m_s, down)
            reasons.add(LimitReason.VERTICAL_SPEED)
        if abs(yaw_rate) > cfg.max_yaw_rate_deg_s:
            yaw_rate = math.copysign(cfg.max_yaw_rate_deg_s, yaw_rate)
            reasons.add(LimitReason.YAW_RATE)
        return Limited(VelocityCommand(forward, right, down, yaw_rate), frozenset(reasons))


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
# Pilot always wins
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


# --------------------------------------------------------------------------------------------
# Failsafe parameter audit
# --------------------------------------------------------------------------------------------

PX4_PARAMS = ("COM_OF_LOSS_T", "COM_OBL_RC_ACT", "COM_RC_OVERRIDE", "RTL_RETURN_ALT")
ARDUPILOT_PARAMS = (
    "GUID_TIMEOUT",
    "FENCE_ENABLE",
    "FENCE_RADIUS",
    "FENCE_TYPE",
    "FENCE_ACTION",
    "FS_GCS_ENABLE",
    "RTL_ALT",
)
#: COM_OBL_RC_ACT values that need RC (Position, Altitude, Stabilized): with no RC, PX4's
#: failsafe falls back to Return (seen on PX4 SIH: RTL, climbing to RTL_RETURN_ALT).
_PX4_OBL_NEEDS_RC = {0: "Position", 1: "Altitude", 2: "Stabilized"}


def audit_params(autopilot: Autopilot) -> tuple[str, ...]:
    """The parameters :func:`audit_failsafes` needs for ``autopilot``."""
    if autopilot is Autopilot.PX4:
        return PX4_PARAMS
    if autopilot is Autopilot.ARDUPILOT:
        return ARDUPILOT_PARAMS
    return ()


def audit_failsafes(
    autopilot: Autopilot,
    params: dict[str, float | None],
    cfg: FailsafeAuditConfig,
    geofence_radius_m: float,
) -> list[str]:
    """Problems with the autopilot's failsafe parameters (empty list: audit passed)."""
    problems: list[str] = []

    def need(name: str) -> float | None:
        value = params.get(name)
        if value is None:
            problems.append(f"{name}: could not be read from the autopilot")
        elif not math.isfinite(value):
            problems.append(f"{name} = {value}: not a finite number")
            return None
        return value

    if autopilot is Autopilot.PX4:
        loss_t = need("COM_OF_LOSS_T")
        if loss_t is not None and not 0.0 < loss_t <= cfg.px4_max_offboard_loss_s:
            problems.append(
                f"COM_OF_LOSS_T = {loss_t:g} s; allowed: > 0 and <= {cfg.px4_max_offboard_loss_s:g}"
                " (link.audit.px4_max_offboard_loss_s)"
            )
        action = need("COM_OBL_RC_ACT")
        if action is not None and int(action) not in cfg.px4_allowed_offboard_loss_actions:
            problems.append(
                f"COM_OBL_RC_ACT = {int(action)}; allowed: "
                f"{list(cfg.px4_allowed_offboard_loss_actions)} "
                "(link.audit.px4_allowed_offboard_loss_actions)"
            )
        return_alt = need("RTL_RETURN_ALT")
        ceiling = cfg.max_return_altitude_m
        if return_alt is not None and ceiling is not None and return_alt > ceiling:
            why = "the return (`companion return`, battery failsafe"
            if action is not None and int(action) in _PX4_OBL_NEEDS_RC:
                why += (
                    f", and the offboard-loss failsafe: COM_OBL_RC_ACT = {int(action)} "
                    f"({_PX4_OBL_NEEDS_RC[int(action)]}) is Return when no RC is connected"
                )
            elif action is not None and int(action) == 3:
                why += ", and the offboard-loss failsafe (COM_OBL_RC_ACT = 3)"
            problems.append(
                f"RTL_RETURN_ALT = {return_alt:g} m: {why}) climbs there, above the service's "
                f"ceiling ({ceiling:g} m, link.audit.max_return_altitude_m / "
                f"safety.altitude_ceiling_m); allowed: <= {ceiling:g}"
            )
        override = need("COM_RC_OVERRIDE")
        if override is not None and cfg.px4_require_stick_override and not int(override) & 2:
            problems.append(
                f"COM_RC_OVERRIDE = {int(override)}; bit 1 (sticks override offboard) must be set "
                "(link.audit.px4_require_stick_override)"
            )
    elif autopilot is Autopilot.ARDUPILOT:
        timeout = need("GUID_TIMEOUT")
        if timeout is not None and not 0.0 < timeout <= cfg.ardupilot_max_guided_timeout_s:
            problems.append(
                f"GUID_TIMEOUT = {timeout:g} s; allowed: > 0 and <= "
                f"{cfg.ardupilot_max_guided_timeout_s:g} "
                "(link.audit.ardupilot_max_guided_timeout_s)"
            )
        rtl_alt_cm = need("RTL_ALT")
        ceiling = cfg.max_return_altitude_m
        if rtl_alt_cm is not None and ceiling is not None and rtl_alt_cm / 100.0 > ceiling:
            problems.append(
                f"RTL_ALT = {rtl_alt_cm:g} cm: the return (`companion return`, fence, battery and "
                f"ground-station failsafes) climbs to {rtl_alt_cm / 100.0:g} m, above the "
                f"service's ceiling ({ceiling:g} m, link.audit.max_return_altitude_m / "
                f"safety.altitude_ceiling_m); allowed: <= {ceiling * 100.0:g} cm"
            )
        gcs = need("FS_GCS_ENABLE")
        if gcs is not None and int(gcs) not in cfg.ardupilot_allowed_gcs_failsafe:
            problems.append(
                f"FS_GCS_ENABLE = {int(gcs)}; allowed: {list(cfg.ardupilot_allowed_gcs_failsafe)}"
                " (link.audit.ardupilot_allowed_gcs_failsafe)"
            )
        if cfg.ardupilot_require_fence:
            enable = need("FENCE_ENABLE")
            radius = need("FENCE_RADIUS")
            fence_type = need("FENCE_TYPE")
            fence_action = need("FENCE_ACTION")
            if enable is not None and int(enable) != 1:
                problems.append(
                    f"FENCE_ENABLE = {int(enable)}; must be 1 (link.audit.ardupilot_require_fence)"
                )
            if fence_type is not None and not int(fence_type) & 2:
                problems.append(
                    f"FENCE_TYPE = {int(fence_type)}: the circle fence (bit 1, value 2) is off, so "
                    "FENCE_RADIUS is not enforced; allowed: a value with bit 1 set, e.g. 7 "
                    "(link.audit.ardupilot_require_fence)"
                )
            if fence_action is not None and int(fence_action) == 0:
                problems.append(
                    "FENCE_ACTION = 0: a breach is only reported, the vehicle keeps flying; "
                    "allowed: 1 (RTL or land), 2 (land) or another action that stops it "
                    "(link.audit.ardupilot_require_fence)"
                )
            if radius is not None and radius < geofence_radius_m:
                problems.append(
                    f"FENCE_RADIUS = {radius:g} m is inside the service's geofence "
                    f"({geofence_radius_m:g} m, safety.geofence_radius_m); allowed: >= "
                    f"{geofence_radius_m:g}"
                )
    else:
        problems.append(f"autopilot type {autopilot.value!r}: cannot audit failsafes")
    return problems


def check_failsafes(
    autopilot: Autopilot,
    params: dict[str, float | None],
    cfg: FailsafeAuditConfig,
    geofence_radius_m: float,
) -> None:
    """Raise :class:`SafetyError` listing every problem when the audit fails."""
    if not cfg.enabled:
        return
    problems = audit_failsafes(autopilot, params, cfg, geofence_radius_m)
    if problems:
        raise SafetyError(
            "refusing to arm: the autopilot's failsafe parameters failed the audit:\n  "
            + "\n  ".join(problems)
        )
