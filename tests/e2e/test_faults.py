"""Faults survived, end to end (PX4 flavour; sym2 approach). Faults are injected at run time
through the SITL's control endpoint once the vehicle is flying the mission; outcomes are
judged from the SITL's ground truth."""

from __future__ import annotations

import numpy as np
import pytest

from companion.missions.mission import Flight
from companion.missions.truth import Truth
from tests.e2e.conftest import speed_m_s, wait_moving

pytestmark = [pytest.mark.sitl, pytest.mark.slow]

OFFBOARD = "OFFBOARD"


async def _flying(fly, scenario: str = "sym2", autopilot: str = "px4") -> Flight:
    flight = await fly(scenario, autopilot=autopilot)
    await flight.takeoff_and_start()
    await wait_moving(flight)
    return flight


async def _inject(flight: Flight, kind: str, duration_s: float = 0.0, **params) -> dict:
    """Inject a fault now and return its ``fault_begin`` truth record."""
    await flight.sitl.inject(kind, duration_s, params or None)
    ok = await flight.wait_until(
        lambda f: f.truth().first("fault_begin", kind=kind) is not None, 3.0, what="fault_begin"
    )
    assert ok, f"the SITL did not report the {kind} fault"
    return flight.truth().first("fault_begin", kind=kind)


async def _settle(flight: Flight, seconds: float) -> Truth:
    await flight.wait_until(lambda f: False, seconds, what=f"{seconds} s")
    return flight.truth()


def _modes_after(truth: Truth, wall_s: float) -> list[dict]:
    return [m for m in truth.mode_changes() if float(m["wall_time_s"]) > wall_s]


async def _land(flight: Flight) -> None:
    # 60 s: after PX4's offboard-loss Return (climbing toward RTL_RETURN_ALT, 30 m as on the
    # real PX4) the descent at MPC_LAND_SPEED takes longer than from the mission's 2.5 m.
    assert await flight.land(timeout_s=60.0), flight.failure


# stall: no frames at all; stuck: the last image keeps arriving at the frame rate with new
# sequence numbers but its old capture time (a service that judges freshness by arrival flies on)
@pytest.mark.parametrize("mode", ["stall", "stuck"])
async def test_camera_freeze_zero_velocity_within_deadline_then_hold(fly, mode):
    flight = await _flying(fly)
    fresh = flight.config.freshness
    begin = await _inject(flight, "camera_freeze", 3.0, mode=mode)
    t0 = float(begin["wall_time_s"])
    truth = await _settle(flight, 5.0)
    v0_m_s = speed_m_s(truth.state_at(t0))
    # hold: the service left offboard after hold_after_s of staleness, and stayed out
    # although the camera came back after 3 s
    changes = _modes_after(truth, t0)
    assert changes and changes[0]["mode"] == "HOLD" and changes[0]["source"] == "command"
    t_hold = float(changes[0]["wall_time_s"])
    assert t_hold - t0 < fresh.deadline_s + fresh.hold_after_s + 1.0
    # velocity: zero commanded once the newest frame is older than the deadline, i.e. while
    # still in OFFBOARD, BEFORE the hold (which would stop the vehicle by itself). The SITL's
    # velocity response (tau 0.35 s) halves the speed within 0.25 s of a zero command, so two
    # time constants after the deadline (and until the hold) the vehicle must be below half its
    # speed at the freeze; a service that flies on with the last command until the hold keeps
    # about all of it.
    tau_s = 0.35
    zeroed = truth.states_between(t0 + fresh.deadline_s + 2 * tau_s, t_hold - 1e-3)
    assert zeroed, (
        f"no truth state between the deadline + 2 tau and the hold ({t_hold - t0:.2f} s after "
        "the freeze): the hold came before the zero-velocity stage could be judged"
    )
    assert all(s["mode"] == OFFBOARD for s in zeroed)
    speeds = [round(speed_m_s(s), 3) for s in zeroed]
    assert max(speeds) < 0.5 * v0_m_s, (v0_m_s, speeds)
    # and at rest afterwards
    stopping = truth.states_between(t0 + fresh.deadline_s + 1.5, t0 + 5.0)
    assert stopping and max(speed_m_s(s) for s in stopping) < 0.25
    assert all(m["mode"] != OFFBOARD for m in changes)
    assert truth.last_state()["mode"] == "HOLD"
    await _land(flight)


async def test_corrupted_frames_mission_still_completes(fly):
    flight = await _flying(fly)
    await _inject(
        flight,
        "corrupt_frames",
        60.0,
        probability=0.5,
        modes=["noise_rows", "shift_rows", "swap_channels", "truncate_jpeg"],
    )
    ok = await flight.wait_until(lambda f: bool(f.truth().reached()), 60.0, what="a target")
    truth = flight.truth()
    assert ok, f"no target reached through corrupted frames: {flight.failure}"
    assert truth.reached_ids()[0] in ("left", "right")
    assert truth.first("fault_end", kind="corrupt_frames") is None  # still corrupting on arrival
    await _land(flight)


# PX4: COM_OF_LOSS_T 1 s, then COM_OBL_RC_ACT's mode (POSCTL). ArduCopter: GUID_TIMEOUT 3 s,
# after which the velocity target lapses and the vehicle stops and holds, staying in GUIDED
# (so the link must stay down longer than 3 s).
LINK_LOSS = {
    # COM_OBL_RC_ACT 0 (Position) needs RC: without it PX4 returns (seen on PX4 SIH).
    "px4": (2.0, "offboard_loss", "RTL"),
    "ardupilot": (4.0, "guided_timeout", "stop_and_hold"),
}
# The failsafe fires within 0.3 s of its timeout after the last setpoint (issue 3: PX4 1.0-1.3 s,
# ArduCopter 3.0-3.3 s); the SITL checks at its 100 Hz physics step.
FAILSAFE_LATE_S = 0.3
# Setpoints were streaming (20 Hz) when the link went down: the last one arrived at most this
# long before the loss (ten missed periods), so the failsafe is the link loss's doing.
STREAM_GAP_S = 0.5
# How long after the link is back the service's last ticks before its escalation may still land.
STREAM_END_S = 0.3


async def _link_loss(fly, autopilot: str) -> tuple[Flight, Truth, dict, dict]:
    """Fly, lose the link, wait 5 s after it is back; the truth, the failsafe and the
    fault_end record."""
    duration_s, kind, action = LINK_LOSS[autopilot]
    flight = await _flying(fly, autopilot=autopilot)
    begin = await _inject(flight, "link_loss", duration_s)
    t0 = float(begin["wall_time_s"])
    ok = await flight.wait_until(
        lambda f: f.truth().first("fault_end", kind="link_loss") is not None, 5.0, what="link up"
    )
    assert ok
    back = flight.truth().first("fault_end", kind="link_loss")
    truth = await _settle(flight, 5.0)
    failsafes = [f for f in truth.failsafes() if float(f["wall_time_s"]) >= t0]
    assert failsafes and failsafes[0]["kind"] == kind and failsafes[0]["action"] == action
    fs = failsafes[0]
    # the failsafe's own clock: it fired timeout_s after the last setpoint, and that last
    # setpoint is the one just before the link went down
    last_sp = float(fs["last_setpoint_t_s"])
    assert fs["timeout_s"] <= float(fs["t_s"]) - last_sp < fs["timeout_s"] + FAILSAFE_LATE_S
    assert 0.0 <= float(begin["t_s"]) - last_sp < STREAM_GAP_S, (begin["t_s"], last_sp)
    assert float(fs["t_s"]) < float(back["t_s"]), "the failsafe fired only after the link was back"
    return flight, truth, fs, back


# Modes the service may still select itself after the ArduCopter failsafe, which stops the
# vehicle but leaves it in GUIDED (the companion's own mode): only ones that keep it stopped.
ARDUPILOT_STOPPING_MODES = {"BRAKE", "LOITER"}


@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
async def test_link_loss_failsafe_takes_over_and_the_service_does_not_fight(fly, autopilot):
    flight, truth, fs, back = await _link_loss(fly, autopilot)
    t_fs, t_back = float(fs["wall_time_s"]), float(back["wall_time_s"])
    # no fight on return: the service does not take the vehicle back (no offboard/guided
    # flying, no setpoint stream resumed: the truth's setpoint counter) and it stays put
    changes = _modes_after(truth, t_fs)
    assert all(m["mode"] != OFFBOARD for m in changes), changes
    if autopilot == "ardupilot":
        commanded = {m["mode"] for m in changes if m["source"] == "command"}
        assert commanded <= ARDUPILOT_STOPPING_MODES, changes
    # The zero stream the service keeps up while telemetry is stale ends at its escalation
    # (hold_after_s after the staleness began: it coincides with the return in the PX4 case,
    # so a tick or two may land). Past that nothing: not MAVSDK re-sending the last setpoint
    # until the next heartbeat, not a hold's last setpoint (truth: the setpoint counter).
    counts = [int(s["setpoint_count"]) for s in truth.states_between(t_back + STREAM_END_S)]
    assert counts and counts[-1] == counts[0], (
        f"{counts[-1] - counts[0]} setpoints reached the vehicle later than {STREAM_END_S} s "
        "after the link came back"
    )
    settled = truth.states_between(t_back + 1.0)
    if autopilot == "ardupilot":  # stopped and holding in GUIDED
        assert settled and max(speed_m_s(s) for s in settled) < 0.2
    else:  # PX4 flies its own return (RTL), as the real one does without RC
        assert settled and {s["mode"] for s in settled} == {"RTL"}
    assert flight.status()["loop"]["mode"] == "idle"
    await _land(flight)


async def test_link_loss_px4_failsafe_mode_is_not_overridden_on_return(fly):
    # The escalation's hold (telemetry_deadline_s + hold_after_s = 2 s into the 2 s loss) falls
    # due as the link comes back, before a heartbeat says what the failsafe did: it must be
    # skipped (a hold sent into the dead link and retransmitted by MAVSDK on return would turn
    # the failsafe's POSCTL into HOLD), and the setpoint stream ended without a mode command.
    flight, truth, fs, _back = await _link_loss(fly, "px4")
    changes = _modes_after(truth, float(fs["wall_time_s"]))
    assert not [m for m in changes if m["source"] == "command"], changes
    assert truth.last_state()["mode"] == fs["action"]
    await _land(flight)


# The companion's own mode, per flavour (in the SITL's truth names).
COMPANION_MODE = {"px4": OFFBOARD, "ardupilot": "GUIDED"}


@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
async def test_pilot_mode_switch_service_yields_until_a_new_start(fly, autopilot):
    own = COMPANION_MODE[autopilot]
    flight = await _flying(fly, autopilot=autopilot)
    begin = await _inject(flight, "mode_switch")
    t0 = float(begin["wall_time_s"])
    truth = await _settle(flight, 4.0)
    pilot = [m for m in _modes_after(truth, t0 - 0.2) if m["source"] == "pilot"]
    assert pilot and pilot[0]["mode"] != own
    t_pilot = float(pilot[0]["wall_time_s"])
    later = _modes_after(truth, t_pilot)
    assert all(m["mode"] != own for m in later), "the service took control back"
    assert not [m for m in later if m["source"] == "command"], later  # nor changed the mode
    assert truth.last_state()["mode"] == pilot[0]["mode"]
    assert flight.status()["loop"]["mode"] == "idle"
    # a new explicit start gives the service the vehicle again, and it flies the mission
    t_start = flight.truth().last_state()["wall_time_s"]
    await flight.svc.start()
    ok = await flight.wait_until(
        lambda f: any(
            m["mode"] == own and m["source"] == "command" for m in _modes_after(f.truth(), t_start)
        ),
        5.0,
        what="offboard after the new start",
    )
    assert ok, flight.failure
    ok = await flight.wait_until(
        lambda f: any(
            s["mode"] == own and speed_m_s(s) > 0.5 for s in f.truth().states_between(t_start)
        ),
        10.0,
        what="flying after the new start",
    )
    assert ok, f"the service did not fly again after the new start: {flight.failure}"
    await _land(flight)


async def _battery_action(flight: Flight, autopilot: str, remaining_percent: float) -> str:
    """The mode the autopilot's parameters (read over MAVLink) say the battery failsafe picks
    at ``remaining_percent``: PX4 ``COM_LOW_BAT_ACT`` (1 return, 2 land, 3 return at critical /
    land at emergency); ArduCopter ``BATT_FS_CRT_ACT`` / ``BATT_FS_LOW_ACT`` by the remaining
    mAh against ``BATT_CRT_MAH`` (1 land, 2 RTL, 3 SmartRTL-or-RTL, 4 SmartRTL-or-land)."""
    link = flight.svc._link
    if autopilot == "px4":
        p = await link.read_params(("COM_LOW_BAT_ACT", "BAT_EMERGEN_THR"))
        action = int(p["COM_LOW_BAT_ACT"])
        if action == 3:
            return "LAND" if remaining_percent <= 100 * p["BAT_EMERGEN_THR"] else "RTL"
        return {1: "RTL", 2: "LAND"}[action]
    names = ("BATT_CAPACITY", "BATT_CRT_MAH", "BATT_FS_CRT_ACT", "BATT_FS_LOW_ACT")
    p = await link.read_params(names)
    critical = remaining_percent / 100 * p["BATT_CAPACITY"] <= p["BATT_CRT_MAH"]
    action = int(p["BATT_FS_CRT_ACT"] if critical else p["BATT_FS_LOW_ACT"])
    return {1: "LAND", 2: "RTL", 3: "RTL", 4: "LAND"}[action]


@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
async def test_low_battery_autopilot_returns_or_lands_as_configured(fly, autopilot):
    # defaults: PX4 returns (critical at 6 %), ArduCopter lands (6 % of 3300 mAh < 230 mAh)
    flight = await _flying(fly, autopilot=autopilot)
    remaining_percent = 6.0
    expected = await _battery_action(flight, autopilot, remaining_percent)
    begin = await _inject(flight, "low_battery", remaining_percent=remaining_percent)
    t0 = float(begin["wall_time_s"])
    ok = await flight.wait_until(
        lambda f: f.truth().touchdown_wall_s(t0) is not None, 60.0, what="touchdown"
    )
    truth = flight.truth()
    failsafes = [f for f in truth.failsafes() if float(f["wall_time_s"]) >= t0]
    assert failsafes and failsafes[0]["kind"] == "battery"
    assert failsafes[0]["action"] == expected
    assert ok, "no touchdown after the low-battery failsafe"
    # the failsafe flew it down: the service commanded no mode of its own after the fault
    # (no offboard/guided, no hold over the failsafe), and the failsafe's mode was not left
    # for anything but the autopilot's own landing
    changes = _modes_after(truth, t0)
    assert not [m for m in changes if m["source"] == "command"], changes
    assert all(m["mode"] in (expected, "LAND") for m in changes), changes
    touchdown = truth.position_at(truth.touchdown_wall_s(t0))
    home = np.asarray(truth.first("start")["home_ned_m"], dtype=float)
    at_failsafe = truth.position_at(float(failsafes[0]["wall_time_s"]))
    # where it came down: home after a return, under the failsafe point after a land (the
    # vehicle brakes from about 1 m/s with tau 0.35 s: well under 1.5 m)
    where = home if expected == "RTL" else at_failsafe
    assert np.linalg.norm(touchdown[:2] - where[:2]) < 1.5, (expected, touchdown, where)
