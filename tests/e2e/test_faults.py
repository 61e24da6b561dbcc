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
    assert await flight.land(), flight.failure


async def test_camera_freeze_zero_velocity_within_deadline_then_hold(fly):
    flight = await _flying(fly)
    fresh = flight.config.freshness
    begin = await _inject(flight, "camera_freeze", 3.0, mode="stall")
    t0 = float(begin["wall_time_s"])
    truth = await _settle(flight, 5.0)
    # velocity: zero commanded once the newest frame is older than the deadline; the vehicle's
    # velocity response (tau 0.35 s) brings it to rest within about 1.5 s after that
    stopping = truth.states_between(t0 + fresh.deadline_s + 1.5, t0 + 5.0)
    assert stopping and max(speed_m_s(s) for s in stopping) < 0.25
    # hold: the service left offboard after hold_after_s of staleness, and stayed out
    # although the camera came back after 3 s
    changes = _modes_after(truth, t0)
    assert changes and changes[0]["mode"] == "HOLD" and changes[0]["source"] == "command"
    assert float(changes[0]["wall_time_s"]) - t0 < fresh.deadline_s + fresh.hold_after_s + 1.0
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
    "px4": (2.0, "offboard_loss", "POSCTL", (0.9, 1.6)),
    "ardupilot": (4.0, "guided_timeout", "stop_and_hold", (2.9, 3.6)),
}


@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
async def test_link_loss_failsafe_takes_over_and_the_service_does_not_fight(fly, autopilot):
    duration_s, kind, action, (lo, hi) = LINK_LOSS[autopilot]
    flight = await _flying(fly, autopilot=autopilot)
    begin = await _inject(flight, "link_loss", duration_s)
    t0 = float(begin["wall_time_s"])
    ok = await flight.wait_until(
        lambda f: f.truth().first("fault_end", kind="link_loss") is not None, 5.0, what="link up"
    )
    assert ok
    t_back = float(flight.truth().first("fault_end", kind="link_loss")["wall_time_s"])
    truth = await _settle(flight, 5.0)
    failsafes = [f for f in truth.failsafes() if float(f["wall_time_s"]) >= t0]
    assert failsafes and failsafes[0]["kind"] == kind and failsafes[0]["action"] == action
    t_fs = float(failsafes[0]["wall_time_s"])
    assert lo < t_fs - t0 < hi
    # the failsafe holds after the link is back: no return to offboard (PX4), no motion
    if autopilot == "px4":
        assert all(m["mode"] != OFFBOARD for m in _modes_after(truth, t_fs))
        assert truth.last_state()["mode"] != OFFBOARD
    after = truth.states_between(t_back + 1.0)
    assert after and max(speed_m_s(s) for s in after) < 0.2
    assert flight.status()["loop"]["mode"] == "idle"
    await _land(flight)


async def test_pilot_mode_switch_service_yields_until_a_new_start(fly):
    flight = await _flying(fly)
    begin = await _inject(flight, "mode_switch")
    t0 = float(begin["wall_time_s"])
    truth = await _settle(flight, 4.0)
    pilot = [m for m in _modes_after(truth, t0 - 0.2) if m["source"] == "pilot"]
    assert pilot and pilot[0]["mode"] != OFFBOARD
    later = _modes_after(truth, float(pilot[0]["wall_time_s"]))
    assert all(m["mode"] != OFFBOARD for m in later), "the service took control back"
    assert truth.last_state()["mode"] == pilot[0]["mode"]
    assert flight.status()["loop"]["mode"] == "idle"
    # a new explicit start gives the service the vehicle again
    t_start = flight.truth().last_state()["wall_time_s"]
    await flight.svc.start()
    ok = await flight.wait_until(
        lambda f: any(
            m["mode"] == OFFBOARD and m["source"] == "command"
            for m in _modes_after(f.truth(), t_start)
        ),
        5.0,
        what="offboard after the new start",
    )
    assert ok
    await _land(flight)


async def test_low_battery_autopilot_returns_or_lands_as_configured(fly):
    flight = await _flying(fly)
    params = await flight.svc._link.read_params(("COM_LOW_BAT_ACT",))
    action = int(params["COM_LOW_BAT_ACT"])
    expected = {2: "LAND", 3: "RTL", 1: "RTL"}[action]
    begin = await _inject(flight, "low_battery")
    t0 = float(begin["wall_time_s"])
    ok = await flight.wait_until(
        lambda f: f.truth().touchdown_wall_s(t0) is not None, 60.0, what="touchdown"
    )
    truth = flight.truth()
    failsafes = [f for f in truth.failsafes() if float(f["wall_time_s"]) >= t0]
    assert failsafes and failsafes[0]["kind"] == "battery"
    assert failsafes[0]["action"] == expected
    assert ok, "no touchdown after the low-battery failsafe"
    assert all(m["mode"] != OFFBOARD for m in _modes_after(truth, t0))
    touchdown = truth.position_at(truth.touchdown_wall_s(t0))
    home = np.asarray(truth.first("start")["home_ned_m"], dtype=float)
    if expected == "RTL":
        assert np.linalg.norm(touchdown[:2] - home[:2]) < 1.5
