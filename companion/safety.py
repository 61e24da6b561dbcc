"""The safety rules: the ONE place where limits are enforced.

- :class:`SafetyEnvelope` limits every setpoint from the newest telemetry: horizontal speed,
  vertical speed and yaw rate; altitude floor and ceiling (height above home); geofence radius
  from home; stale or missing telemetry gives zero velocity.
- :func:`age_within` is the one notion of "fresh" for time stamps (clock steps included).
- :func:`audit_failsafes` checks the autopilot's own failsafe parameters before arming.

The freshness deadline with its escalation, the pilot-always-wins guard and the flight-mode watch
are the flight state machine's (:mod:`companion.flight`). All functions are pure and take
explicit times (seconds), so tests drive them with a fake clock.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

from companion.config import FailsafeAuditConfig, SafetyConfig
from companion.errors import SafetyError
from companion.types import VelocityCommand
from companion.vehicle.base import Autopilot, TelemetrySnapshot

#: Time constant (s) of the braking bands near the altitude limits and the geofence: the allowed
#: speed toward a limit is the remaining distance divided by this.
BRAKING_TIME_S = 1.0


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
