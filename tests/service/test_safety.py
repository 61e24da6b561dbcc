"""Every rule of the safety envelope, the freshness escalation, the pilot guard, the audit."""

from __future__ import annotations

import math
from dataclasses import replace

import pytest
from hypothesis import given
from hypothesis import strategies as st

from companion.config import FailsafeAuditConfig, FreshnessConfig, SafetyConfig, ServiceConfig
from companion.errors import SafetyError
from companion.flight import (
    Escalation,
    FreshnessMonitor,
    GuardState,
    ModeGuard,
    ModeWatch,
    StaleReason,
)
from companion.safety import (
    LimitReason,
    SafetyEnvelope,
    audit_failsafes,
    body_to_ned,
    check_failsafes,
    ned_to_body,
)
from companion.types import VelocityCommand
from companion.vehicle.base import Autopilot, FlightMode, TelemetrySnapshot

NOW = 500.0
SAFETY = SafetyConfig(
    max_speed_m_s=3.0,
    max_vertical_speed_m_s=1.0,
    max_yaw_rate_deg_s=45.0,
    altitude_floor_m=2.0,
    altitude_ceiling_m=30.0,
    geofence_radius_m=50.0,
    recovery_speed_m_s=0.5,
)


def tel(**fields: object) -> TelemetrySnapshot:
    base = TelemetrySnapshot(
        connected=True,
        relative_altitude_m=10.0,
        north_m=0.0,
        east_m=0.0,
        yaw_deg=0.0,
        t_position_s=NOW,
        t_attitude_s=NOW,
    )
    return replace(base, **fields)  # type: ignore[arg-type]


def limit(cmd: VelocityCommand, t: TelemetrySnapshot | None = None):
    return SafetyEnvelope(SAFETY, telemetry_deadline_s=1.0).limit(cmd, t or tel(), NOW)


def test_command_inside_the_envelope_passes_unchanged() -> None:
    cmd = VelocityCommand(1.0, -0.5, 0.2, 10.0)
    out = limit(cmd)
    assert out.command == cmd
    assert out.reasons == frozenset()


def test_horizontal_speed_is_scaled_keeping_direction() -> None:
    out = limit(VelocityCommand(6.0, 8.0, 0.0, 0.0))
    assert math.hypot(out.command.forward_m_s, out.command.right_m_s) == pytest.approx(3.0)
    assert out.command.right_m_s / out.command.forward_m_s == pytest.approx(8.0 / 6.0)
    assert LimitReason.SPEED in out.reasons


def test_vertical_speed_and_yaw_rate_are_clamped_both_signs() -> None:
    up = limit(VelocityCommand(0.0, 0.0, -4.0, -200.0))
    assert up.command.down_m_s == -1.0 and up.command.yawspeed_deg_s == -45.0
    down = limit(VelocityCommand(0.0, 0.0, 4.0, 200.0))
    assert down.command.down_m_s == 1.0 and down.command.yawspeed_deg_s == 45.0
    assert {LimitReason.VERTICAL_SPEED, LimitReason.YAW_RATE} <= down.reasons


def test_below_the_floor_the_vehicle_climbs_whatever_was_asked() -> None:
    out = limit(VelocityCommand(1.0, 0.0, 1.0, 0.0), tel(relative_altitude_m=1.0))
    assert out.command.down_m_s == pytest.approx(-0.5)
    assert LimitReason.ALTITUDE_FLOOR in out.reasons


def test_descent_brakes_toward_the_floor() -> None:
    out = limit(VelocityCommand(0.0, 0.0, 1.0, 0.0), tel(relative_altitude_m=2.4))
    assert out.command.down_m_s == pytest.approx(0.4)  # (2.4 - 2.0) m / 1 s
    at_floor = limit(VelocityCommand(0.0, 0.0, 1.0, 0.0), tel(relative_altitude_m=2.0))
    assert at_floor.command.down_m_s == 0.0


def test_above_the_ceiling_the_vehicle_descends_and_climb_brakes_below_it() -> None:
    out = limit(VelocityCommand(0.0, 0.0, -1.0, 0.0), tel(relative_altitude_m=31.0))
    assert out.command.down_m_s == pytest.approx(0.5)
    assert LimitReason.ALTITUDE_CEILING in out.reasons
    near = limit(VelocityCommand(0.0, 0.0, -1.0, 0.0), tel(relative_altitude_m=29.7))
    assert near.command.down_m_s == pytest.approx(-0.3)


def test_geofence_removes_outward_motion_and_pulls_back_inside() -> None:
    # 60 m north of home (outside the 50 m fence), heading north, asked to fly on north.
    out = limit(VelocityCommand(2.0, 1.0, 0.0, 0.0), tel(north_m=60.0))
    vn, ve = body_to_ned(out.command.forward_m_s, out.command.right_m_s, 0.0)
    assert vn == pytest.approx(-0.5)  # only the recovery speed, inward
    assert ve == pytest.approx(1.0)  # tangential motion is allowed
    assert LimitReason.GEOFENCE in out.reasons


def test_geofence_uses_the_heading_to_judge_outward() -> None:
    # 49.5 m east of home, heading east (90 deg): forward is outward and must brake to 0.5 m/s.
    out = limit(VelocityCommand(3.0, 0.0, 0.0, 0.0), tel(east_m=49.5, yaw_deg=90.0))
    vn, ve = body_to_ned(out.command.forward_m_s, out.command.right_m_s, 90.0)
    assert ve == pytest.approx(0.5)
    assert vn == pytest.approx(0.0, abs=1e-9)
    # Heading west at the same place: flying home is not limited.
    home = limit(VelocityCommand(3.0, 0.0, 0.0, 0.0), tel(east_m=49.5, yaw_deg=270.0))
    assert LimitReason.GEOFENCE not in home.reasons


@pytest.mark.parametrize(
    "fields",
    [
        {"t_position_s": NOW - 1.5},
        {"t_attitude_s": NOW - 1.5},
        {"connected": False},
        {"relative_altitude_m": math.nan},
        {"yaw_deg": math.nan},
        {"north_m": math.nan},
    ],
)
def test_stale_or_missing_telemetry_gives_zero_velocity(fields: dict) -> None:
    out = limit(VelocityCommand(1.0, 0.0, 0.0, 5.0), tel(**fields))
    assert out.command.is_zero()
    assert out.reasons == frozenset({LimitReason.TELEMETRY_STALE})


def test_non_finite_command_gives_zero_velocity() -> None:
    out = limit(VelocityCommand(math.nan, 0.0, 0.0, 0.0))
    assert out.command.is_zero() and LimitReason.INVALID_COMMAND in out.reasons


finite = st.floats(-100.0, 100.0)


@given(finite, finite, finite, st.floats(-1000.0, 1000.0), st.floats(-20.0, 60.0),
       st.floats(-80.0, 80.0), st.floats(-80.0, 80.0), st.floats(0.0, 360.0))
def test_envelope_limits_always_hold(f, r, d, y, alt, north, east, yaw) -> None:
    out = limit(
        VelocityCommand(f, r, d, y),
        tel(relative_altitude_m=alt, north_m=north, east_m=east, yaw_deg=yaw),
    )
    c = out.command
    assert math.hypot(c.forward_m_s, c.right_m_s) <= SAFETY.max_speed_m_s + 1e-9
    assert abs(c.down_m_s) <= SAFETY.max_vertical_speed_m_s + 1e-9
    assert abs(c.yawspeed_deg_s) <= SAFETY.max_yaw_rate_deg_s + 1e-9
    if alt <= SAFETY.altitude_floor_m:
        assert c.down_m_s <= 0.0
    if alt >= SAFETY.altitude_ceiling_m:
        assert c.down_m_s >= 0.0
    distance = math.hypot(north, east)
    if distance >= SAFETY.geofence_radius_m:
        vn, ve = body_to_ned(c.forward_m_s, c.right_m_s, yaw)
        assert (vn * north + ve * east) / distance <= 1e-9


@given(st.floats(-5, 5), st.floats(-5, 5), st.floats(-720, 720))
def test_body_ned_rotation_round_trips(f, r, yaw) -> None:
    back = ned_to_body(*body_to_ned(f, r, yaw), yaw)
    assert back == pytest.approx((f, r), abs=1e-9)


# --- freshness deadline and escalation ---

FRESH_CFG = FreshnessConfig(
    deadline_s=0.3, telemetry_deadline_s=1.0, hold_after_s=1.0, escalate_after_s=5.0
)


def test_a_stale_frame_is_zero_velocity_at_once_then_hold_then_land() -> None:
    mon = FreshnessMonitor(FRESH_CFG)
    assert mon.update(10.0, 9.9, 0.0) is Escalation.FRESH
    # The last frame was captured at 9.9; at 10.21 it is 0.31 s old: stale immediately.
    assert mon.update(10.21, 9.9, 0.0) is Escalation.ZERO_VELOCITY
    assert mon.reason is StaleReason.FRAME_STALE
    assert mon.update(11.0, 9.9, 0.0) is Escalation.ZERO_VELOCITY
    assert mon.update(11.21, 9.9, 0.0) is Escalation.HOLD
    assert mon.update(16.0, 9.9, 0.0) is Escalation.HOLD
    assert mon.update(16.21, 9.9, 0.0) is Escalation.LAND


def test_return_instead_of_land_when_configured() -> None:
    mon = FreshnessMonitor(FRESH_CFG.model_copy(update={"escalate_to": "return"}))
    mon.update(0.0, None, 0.0)
    assert mon.reason is StaleReason.NO_FRAME
    assert mon.update(6.0, None, 0.0) is Escalation.RETURN


def test_zero_velocity_recovers_but_hold_is_latched_until_reset() -> None:
    mon = FreshnessMonitor(FRESH_CFG)
    mon.update(10.0, 9.0, 0.0)
    assert mon.update(10.5, 10.45, 0.0) is Escalation.FRESH  # a new frame: recovered
    mon.update(11.0, 10.45, 0.0)
    assert mon.update(12.0, 10.45, 0.0) is Escalation.HOLD
    assert mon.update(12.05, 12.04, 0.0) is Escalation.HOLD  # frames back: still holding
    mon.reset()
    assert mon.update(12.1, 12.08, 0.0) is Escalation.FRESH


def test_stale_telemetry_counts_as_stale() -> None:
    mon = FreshnessMonitor(FRESH_CFG)
    assert mon.update(10.0, 9.95, 1.5) is Escalation.ZERO_VELOCITY
    assert mon.reason is StaleReason.TELEMETRY_STALE


# --- pilot always wins ---


def test_guard_engages_only_when_the_heartbeat_shows_offboard() -> None:
    guard = ModeGuard(confirm_timeout_s=3.0)
    assert not guard.may_command
    guard.request(0.0)
    assert guard.observe(FlightMode.HOLD, 0.5) is GuardState.AWAITING_MODE
    assert not guard.may_command
    assert guard.observe(FlightMode.OFFBOARD, 0.6) is GuardState.ENGAGED
    assert guard.may_command


@pytest.mark.parametrize(
    "mode", [FlightMode.POSCTL, FlightMode.HOLD, FlightMode.RETURN_TO_LAUNCH, FlightMode.LAND]
)
def test_any_mode_change_after_engaging_is_an_override_that_sticks(mode: FlightMode) -> None:
    guard = ModeGuard(confirm_timeout_s=3.0)
    guard.request(0.0)
    guard.observe(FlightMode.OFFBOARD, 0.1)
    assert guard.observe(mode, 0.2) is GuardState.OVERRIDDEN
    assert guard.override_mode is mode
    # Even if the mode comes back to OFFBOARD, only a new request re-engages.
    assert guard.observe(FlightMode.OFFBOARD, 0.3) is GuardState.OVERRIDDEN
    assert not guard.may_command
    guard.request(1.0)
    assert guard.observe(FlightMode.OFFBOARD, 1.1) is GuardState.ENGAGED


def test_guard_fails_when_the_mode_never_comes() -> None:
    guard = ModeGuard(confirm_timeout_s=3.0)
    guard.request(0.0)
    assert guard.observe(FlightMode.HOLD, 3.1) is GuardState.FAILED


# --- whether the flight mode is known ---


def link_at(t_s: float, *, t_mode_s: float, connected: bool = True) -> TelemetrySnapshot:
    return tel(connected=connected, t_position_s=t_s, t_attitude_s=t_s, t_mode_s=t_mode_s)


def test_mode_is_known_with_fresh_telemetry_and_a_heartbeat_up_to_two_periods_late() -> None:
    watch = ModeWatch(telemetry_deadline_s=1.0)
    assert watch.known(link_at(NOW, t_mode_s=NOW - 2.9), NOW)
    assert not watch.known(link_at(NOW, t_mode_s=NOW - 3.1), NOW)  # heartbeats stopped
    assert not watch.known(link_at(NOW - 1.1, t_mode_s=NOW), NOW)  # positions stopped
    assert not watch.known(link_at(NOW, t_mode_s=NOW, connected=False), NOW)


def test_after_a_telemetry_gap_the_mode_counts_only_from_a_later_heartbeat() -> None:
    watch = ModeWatch(telemetry_deadline_s=1.0)
    heartbeat_s = NOW - 0.5  # the last heartbeat before the link went down at NOW
    assert watch.known(link_at(NOW, t_mode_s=heartbeat_s), NOW)
    assert not watch.known(link_at(NOW, t_mode_s=heartbeat_s), NOW + 1.5)  # the gap, seen
    # Positions are back, the heartbeat held is still the one from before the loss (and only
    # 2.5 s old: mode_is_fresh alone would accept it).
    back = link_at(NOW + 2.0, t_mode_s=heartbeat_s)
    assert not watch.known(back, NOW + 2.0)
    assert not watch.known(back, NOW + 2.05)
    assert watch.known(replace(back, t_mode_s=NOW + 2.1), NOW + 2.1)


def test_after_the_service_ends_the_stream_only_heartbeats_past_the_failsafe_count() -> None:
    # PX4 downlink-only loss: the link is up, the service ended its stream; COM_OF_LOSS_T (up to
    # 2 s as audited) later the failsafe switches modes. An OFFBOARD heartbeat before that may be
    # about to be overruled: a hold sent on it would fight the failsafe.
    from companion.flight import FAILSAFE_MARGIN_S

    watch = ModeWatch(telemetry_deadline_s=1.0)
    watch.stream_ended(NOW, failsafe_timeout_s=2.0)
    settled_s = NOW + 2.0 + FAILSAFE_MARGIN_S
    assert not watch.known(link_at(NOW + 1.9, t_mode_s=NOW + 1.9), NOW + 1.9)
    assert not watch.known(link_at(settled_s, t_mode_s=settled_s - 0.01), settled_s)
    assert watch.known(link_at(settled_s + 0.1, t_mode_s=settled_s + 0.1), settled_s + 0.1)


def test_a_clock_stepped_back_does_not_leave_the_mode_unknown_for_the_size_of_the_step() -> None:
    watch = ModeWatch(telemetry_deadline_s=1.0)
    assert not watch.known(link_at(NOW - 2.0, t_mode_s=NOW - 2.0), NOW)  # a gap at NOW
    later = NOW - 60.0  # NTP steps the clock back a minute
    assert not watch.known(link_at(later, t_mode_s=NOW - 2.0), later)  # pre-step heartbeat
    assert watch.known(link_at(later + 1.0, t_mode_s=later + 1.0), later + 1.0)  # the next one


# --- failsafe audit ---

AUDIT = FailsafeAuditConfig()


def test_px4_defaults_pass_the_audit() -> None:
    params = {"COM_OF_LOSS_T": 1.0, "COM_OBL_RC_ACT": 0.0, "COM_RC_OVERRIDE": 1.0,
              "RTL_RETURN_ALT": 30.0}
    assert audit_failsafes(Autopilot.PX4, params, AUDIT, 50.0) == []


def test_px4_audit_names_each_bad_parameter_and_the_allowed_values() -> None:
    params = {"COM_OF_LOSS_T": 5.0, "COM_OBL_RC_ACT": 7.0, "COM_RC_OVERRIDE": None}
    strict = AUDIT.model_copy(update={"px4_require_stick_override": True})
    problems = audit_failsafes(Autopilot.PX4, params, strict, 50.0)
    text = "\n".join(problems)
    assert "COM_OF_LOSS_T = 5 s; allowed: > 0 and <= 2" in text
    assert "COM_OBL_RC_ACT = 7; allowed: [0, 1, 2, 3, 4, 5]" in text
    assert "COM_RC_OVERRIDE: could not be read" in text
    with pytest.raises(SafetyError, match="refusing to arm"):
        check_failsafes(Autopilot.PX4, params, strict, 50.0)


def test_px4_stick_override_bit_required_when_configured() -> None:
    strict = AUDIT.model_copy(update={"px4_require_stick_override": True})
    params = {"COM_OF_LOSS_T": 1.0, "COM_OBL_RC_ACT": 0.0, "COM_RC_OVERRIDE": 1.0,
              "RTL_RETURN_ALT": 30.0}
    assert any("bit 1" in p for p in audit_failsafes(Autopilot.PX4, params, strict, 50.0))
    params["COM_RC_OVERRIDE"] = 3.0
    assert audit_failsafes(Autopilot.PX4, params, strict, 50.0) == []


def test_ardupilot_guided_timeout_and_fence() -> None:
    ok = {"GUID_TIMEOUT": 3.0, "FENCE_ENABLE": 1.0, "FENCE_RADIUS": 100.0, "FENCE_TYPE": 7.0,
          "FENCE_ACTION": 1.0, "FS_GCS_ENABLE": 0.0, "RTL_ALT": 1500.0}
    fence = AUDIT.model_copy(update={"ardupilot_require_fence": True})
    assert audit_failsafes(Autopilot.ARDUPILOT, ok, fence, 50.0) == []
    bad = {"GUID_TIMEOUT": 10.0, "FENCE_ENABLE": 0.0, "FENCE_RADIUS": 30.0, "FENCE_TYPE": 7.0,
           "FENCE_ACTION": 1.0, "FS_GCS_ENABLE": 0.0, "RTL_ALT": 1500.0}
    text = "\n".join(audit_failsafes(Autopilot.ARDUPILOT, bad, fence, 50.0))
    assert "GUID_TIMEOUT = 10 s" in text
    assert "FENCE_ENABLE = 0" in text
    assert "FENCE_RADIUS = 30 m is inside the service's geofence" in text


def test_unknown_autopilot_fails_the_audit_unless_disabled() -> None:
    with pytest.raises(SafetyError, match="cannot audit"):
        check_failsafes(Autopilot.UNKNOWN, {}, AUDIT, 50.0)
    check_failsafes(Autopilot.UNKNOWN, {}, AUDIT.model_copy(update={"enabled": False}), 50.0)


@pytest.mark.parametrize("bad", [math.inf, -math.inf, math.nan])
@pytest.mark.parametrize("index", range(4))
def test_any_non_finite_component_never_reaches_the_link(bad: float, index: int) -> None:
    values = [1.0, 0.5, 0.2, 5.0]
    values[index] = bad
    out = limit(VelocityCommand(*values))
    assert out.command.is_zero() and out.reasons == frozenset({LimitReason.INVALID_COMMAND})


def test_telemetry_stamped_in_the_future_is_stale() -> None:
    # The wall clock was stepped back after the last telemetry arrived (NTP): it is not fresh.
    out = limit(VelocityCommand(1.0, 0.0, 0.0, 0.0), tel(t_position_s=NOW + 30.0,
                                                       t_attitude_s=NOW + 30.0))
    assert out.command.is_zero() and out.reasons == frozenset({LimitReason.TELEMETRY_STALE})


def test_a_frame_captured_in_the_future_is_stale() -> None:
    mon = FreshnessMonitor(FRESH_CFG)
    assert mon.update(10.0, 10.2, 0.0) is Escalation.FRESH  # small skew, within the deadline
    assert mon.update(10.0, 40.0, 0.0) is Escalation.ZERO_VELOCITY
    assert mon.reason is StaleReason.FRAME_STALE
    assert mon.update(10.0, 9.95, -30.0) is Escalation.ZERO_VELOCITY
    assert mon.reason is StaleReason.TELEMETRY_STALE


@pytest.mark.parametrize("bad", [math.nan, math.inf])
def test_a_non_finite_failsafe_parameter_fails_the_audit_cleanly(bad: float) -> None:
    params = {"COM_OF_LOSS_T": 1.0, "COM_OBL_RC_ACT": bad, "COM_RC_OVERRIDE": bad}
    with pytest.raises(SafetyError, match="COM_OBL_RC_ACT = .*not a finite number"):
        check_failsafes(Autopilot.PX4, params, AUDIT, 50.0)
    ardu = {"GUID_TIMEOUT": bad, "FENCE_ENABLE": bad, "FENCE_RADIUS": bad, "FENCE_TYPE": bad,
            "FENCE_ACTION": bad, "FS_GCS_ENABLE": bad, "RTL_ALT": bad}
    fence = AUDIT.model_copy(update={"ardupilot_require_fence": True})
    problems = audit_failsafes(Autopilot.ARDUPILOT, ardu, fence, 50.0)
    assert len(problems) == 7 and all("not a finite number" in p for p in problems)


# --- what decides the real firmware's failsafe (issue 12) ---

CEILING_AUDIT = AUDIT.model_copy(update={"max_return_altitude_m": 30.0})
PX4_OK = {"COM_OF_LOSS_T": 1.0, "COM_OBL_RC_ACT": 0.0, "COM_RC_OVERRIDE": 1.0,
          "RTL_RETURN_ALT": 30.0}
ARDU_OK = {"GUID_TIMEOUT": 3.0, "FENCE_ENABLE": 1.0, "FENCE_RADIUS": 100.0, "FENCE_TYPE": 7.0,
           "FENCE_ACTION": 1.0, "FS_GCS_ENABLE": 0.0, "RTL_ALT": 1500.0}


def test_px4_return_altitude_above_the_ceiling_fails_the_audit_naming_the_loss_action() -> None:
    assert audit_failsafes(Autopilot.PX4, PX4_OK, CEILING_AUDIT, 50.0) == []
    (problem,) = audit_failsafes(
        Autopilot.PX4, {**PX4_OK, "RTL_RETURN_ALT": 60.0}, CEILING_AUDIT, 50.0
    )
    assert "RTL_RETURN_ALT = 60 m" in problem and "allowed: <= 30" in problem
    assert "COM_OBL_RC_ACT = 0 (Position) is Return when no RC is connected" in problem


def test_the_service_config_audits_the_return_altitude_against_its_ceiling() -> None:
    cfg = ServiceConfig()
    assert cfg.link.audit.max_return_altitude_m == cfg.safety.altitude_ceiling_m
    with pytest.raises(ValueError, match="max_return_altitude_m"):
        ServiceConfig.model_validate({"safety": {"altitude_ceiling_m": 20.0}})


def test_ardupilot_fence_type_action_gcs_failsafe_and_rtl_alt() -> None:
    fence = CEILING_AUDIT.model_copy(update={"ardupilot_require_fence": True})
    assert audit_failsafes(Autopilot.ARDUPILOT, ARDU_OK, fence, 50.0) == []
    bad = {**ARDU_OK, "FENCE_TYPE": 5.0, "FENCE_ACTION": 0.0, "FS_GCS_ENABLE": 2.0,
           "RTL_ALT": 4000.0}
    text = "\n".join(audit_failsafes(Autopilot.ARDUPILOT, bad, fence, 50.0))
    assert "FENCE_TYPE = 5: the circle fence (bit 1, value 2) is off" in text
    assert "FENCE_ACTION = 0: a breach is only reported" in text
    assert "FS_GCS_ENABLE = 2; allowed: [0, 1, 3, 4, 5, 6, 7]" in text
    assert "RTL_ALT = 4000 cm" in text and "allowed: <= 3000 cm" in text
