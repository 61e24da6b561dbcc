"""The flight state machine: the drawn diagram is the code's, the states it classifies, the command
rules, and that every change seen in flights on the fakes is one the table draws."""

from __future__ import annotations

import re
from dataclasses import replace
from pathlib import Path

import pytest

from companion.errors import SafetyError
from companion.flight import (
    COMMAND_ALLOWED_FROM,
    TRANSITIONS,
    Action,
    Command,
    Flight,
    FlightState,
    LoopMode,
    mermaid,
    refusal,
)
from companion.loop import ControlLoop
from companion.vehicle.base import Autopilot, FlightMode, TelemetrySnapshot
from companion.vehicle.fake import FakeLink

from .conftest import FakeClock, FakeController, FakeEvidence, make_frame, service_config

ARCHITECTURE = Path(__file__).resolve().parents[2] / "docs" / "architecture.md"


def test_the_architecture_page_shows_the_diagram_the_code_generates() -> None:
    text = ARCHITECTURE.read_text()
    found = re.search(
        r"<!-- state-diagram:begin -->\n```mermaid\n(.*?)```\n<!-- state-diagram:end -->",
        text,
        re.DOTALL,
    )
    assert found is not None, "docs/architecture.md lost its state-diagram markers"
    assert found.group(1) == mermaid(), (
        "docs/architecture.md's state diagram differs from companion.flight.mermaid(); "
        "paste the generated one"
    )


def test_every_state_is_drawn_reachable_and_left() -> None:
    targets = {t.target for t in TRANSITIONS}
    sources = {t.source for t in TRANSITIONS}
    for state in FlightState:
        assert state in sources, f"{state} has no way out"
        if state is not FlightState.DISCONNECTED:  # the initial state
            assert state in targets, f"{state} is never entered"
        assert f"{state.value} -->" in mermaid()


def tel(**fields: object) -> TelemetrySnapshot:
    base = TelemetrySnapshot(
        connected=True, autopilot=Autopilot.PX4, flight_mode=FlightMode.HOLD,
        relative_altitude_m=0.0, north_m=0.0, east_m=0.0, yaw_deg=0.0,
        t_connection_s=100.0, t_mode_s=100.0, t_position_s=100.0, t_attitude_s=100.0,
    )
    return replace(base, **fields)  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("fields", "expected"),
    [
        ({"connected": False}, FlightState.DISCONNECTED),
        ({"in_air": True, "armed": True, "t_mode_s": 90.0}, FlightState.DISCONNECTED),
        ({}, FlightState.ON_GROUND),
        ({"flight_mode": FlightMode.OFFBOARD}, FlightState.ON_GROUND),  # PX4 after landing
        ({"armed": True}, FlightState.ARMED),
        ({"armed": True, "in_air": True, "flight_mode": FlightMode.TAKEOFF},
         FlightState.TAKING_OFF),
        ({"armed": True, "in_air": True}, FlightState.AIRBORNE),
        ({"armed": True, "in_air": True, "flight_mode": FlightMode.POSCTL}, FlightState.PILOT),
        ({"armed": True, "in_air": True, "flight_mode": FlightMode.RETURN_TO_LAUNCH},
         FlightState.FAILSAFE),  # a return the service never asked for
        ({"armed": True, "in_air": True, "flight_mode": FlightMode.LAND}, FlightState.FAILSAFE),
    ],
)
def test_the_state_is_classified_from_telemetry(
    fields: dict[str, object], expected: FlightState
) -> None:
    flight = Flight(service_config(), request_action=lambda action: None)
    flight.watch(tel(**fields), 100.1)
    assert flight.state_now is expected


def test_a_landing_the_service_asked_for_is_landing_not_a_failsafe() -> None:
    flight = Flight(service_config(), request_action=lambda action: None)
    flight.asked(FlightMode.LAND)
    flight.watch(tel(armed=True, in_air=True, flight_mode=FlightMode.LAND), 100.1)
    assert flight.state_now is FlightState.LANDING
    flight.mode = LoopMode.IDLE
    flight.asked(FlightMode.RETURN_TO_LAUNCH)
    flight.watch(tel(armed=True, in_air=True, flight_mode=FlightMode.RETURN_TO_LAUNCH), 100.2)
    assert flight.state_now is FlightState.RETURNING


@pytest.mark.parametrize("command", list(Command))
@pytest.mark.parametrize("state", list(FlightState))
def test_every_refusal_says_why_and_what_to_do(command: Command, state: FlightState) -> None:
    if state in COMMAND_ALLOWED_FROM[command]:
        return
    verdict = refusal(command, state)
    assert not verdict.allowed and verdict.reason and verdict.todo
    with pytest.raises(SafetyError) as info:
        verdict.check(command.value)
    message = str(info.value)
    assert message.startswith(f"{command.value}: refused: ") and verdict.todo in message


def test_stop_and_the_emergency_commands_are_refused_only_on_the_ground() -> None:
    assert COMMAND_ALLOWED_FROM[Command.STOP] == frozenset(FlightState)
    for command in (Command.LAND, Command.RETURN):
        refused = set(FlightState) - COMMAND_ALLOWED_FROM[command]
        assert refused <= {FlightState.ON_GROUND, FlightState.ARMED}


async def test_flights_on_the_fakes_change_state_only_along_drawn_transitions() -> None:
    clock = FakeClock()
    cfg = service_config(freshness={"hold_after_s": 0.2, "escalate_after_s": 0.3})
    link = FakeLink(clock=clock)
    frames: list[object] = [None]
    actions: list[Action] = []
    loop = ControlLoop(
        cfg, link=link, evidence=FakeEvidence(), controller=FakeController(),
        latest_frame=lambda: frames[0],  # type: ignore[arg-type, return-value]
        request_action=actions.append, clock=clock,
    )
    flight = loop.flight
    seen: list[FlightState] = []

    async def tick(n: int = 1, *, frame: bool = True) -> None:
        for _ in range(n):
            clock.advance(0.05)
            link.refresh()
            if frame:
                frames[0] = make_frame(int(clock() * 100), clock())
            await loop.tick()
            if not seen or seen[-1] is not flight.state_now:
                seen.append(flight.state_now)

    await tick()  # not connected yet
    await link.connect()
    await tick()
    await link.arm()
    await tick()
    await link.takeoff(10.0)
    link.set_state(flight_mode=FlightMode.TAKEOFF)
    await tick()
    link.set_state(flight_mode=FlightMode.HOLD)
    await tick()
    loop.begin_prestream(clock())
    await tick(25)
    await link.start_offboard()
    flight.engage(clock())
    await tick(2)
    link.pilot_sets_mode(FlightMode.POSCTL)  # the pilot takes over
    await tick(2)
    loop.begin_prestream(clock())  # an explicit new start
    await tick(25)
    await link.start_offboard()
    flight.engage(clock())
    await tick(2)
    await tick(16, frame=False)  # the camera freezes: zero, hold (performed), then land
    assert actions[0] is Action.HOLD
    await link.hold()
    flight.action_outcome(Action.HOLD, performed=True)
    await tick(10, frame=False)
    assert Action.LAND in actions
    flight.asked(FlightMode.LAND)
    await link.land()
    await tick()
    link.set_state(in_air=False)  # touchdown, then disarmed
    await tick()
    link.set_state(armed=False)
    await tick()
    link.lose_link()
    await tick()
    assert seen == [
        FlightState.DISCONNECTED, FlightState.ON_GROUND, FlightState.ARMED,
        FlightState.TAKING_OFF, FlightState.AIRBORNE, FlightState.STARTING,
        FlightState.COMMANDING, FlightState.PILOT, FlightState.STARTING, FlightState.COMMANDING,
        FlightState.HOLDING, FlightState.LANDING, FlightState.ON_GROUND,
        FlightState.DISCONNECTED,
    ]
    assert flight.undrawn == []
