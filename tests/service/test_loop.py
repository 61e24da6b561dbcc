"""The control loop on fakes with a fake clock: freshness escalation, corrupt frames, the
pilot-override rule, pre-streaming, and the envelope applied to what is sent."""

from __future__ import annotations

import pytest

from companion.loop import Action, ControlLoop, LoopMode
from companion.safety import Escalation, GuardState
from companion.types import Frame
from companion.vehicle.base import FlightMode
from companion.vehicle.fake import FakeLink

from .conftest import (
    FakeClock,
    FakeController,
    FakeEvidence,
    ListRecorder,
    make_frame,
    service_config,
)

PERIOD = 0.05


class Rig:
    def __init__(self, clock: FakeClock, **sections: dict) -> None:
        self.clock = clock
        self.cfg = service_config(**sections)
        self.link = FakeLink(clock=clock)
        self.frame: Frame | None = None
        self.actions: list[Action] = []
        self.recorder = ListRecorder()
        self.ticks_healthy: list[bool] = []
        self.controller = FakeController()
        self.loop = ControlLoop(
            self.cfg,
            link=self.link,
            evidence=FakeEvidence(),
            controller=self.controller,
            latest_frame=lambda: self.frame,
            request_action=self.actions.append,
            recorder=self.recorder,
            on_tick=self.ticks_healthy.append,
            clock=clock,
        )
        self.seq = 0

    async def fly(self) -> None:
        """Connected, armed, airborne at 10 m, and engaged in offboard."""
        await self.link.connect()
        await self.link.arm()
        await self.link.takeoff(10.0)
        self.new_frame()
        self.loop.begin_prestream(self.clock())
        for _ in range(25):
            await self.step()
        await self.link.start_offboard()
        self.loop.engage(self.clock())
        await self.step()
        assert self.loop.guard.state is GuardState.ENGAGED

    def new_frame(self, **kw: object) -> None:
        self.seq += 1
        self.frame = make_frame(self.seq, self.clock(), **kw)

    async def step(self, *, frame: bool = True, **kw: object) -> None:
        """One tick after PERIOD; the vehicle keeps talking; optionally a new frame."""
        self.clock.advance(PERIOD)
        self.link.refresh()
        if frame:
            self.new_frame(**kw)
        await self.loop.tick()

    def last_sent(self):
        return self.link.setpoints[-1].command


async def test_prestream_sends_zero_setpoints_at_the_loop_rate(clock: FakeClock) -> None:
    rig = Rig(clock)
    await rig.link.connect()
    rig.new_frame()
    rig.loop.begin_prestream(clock())
    for _ in range(10):
        await rig.step()
    assert len(rig.link.setpoints) == 10
    assert all(s.command.is_zero() for s in rig.link.setpoints)
    times = [s.t_s for s in rig.link.setpoints]
    assert all(b - a == pytest.approx(PERIOD) for a, b in zip(times, times[1:], strict=False))


async def test_engaged_loop_streams_the_controller_command(clock: FakeClock) -> None:
    rig = Rig(clock)
    await rig.fly()
    await rig.step()
    cmd = rig.last_sent()
    assert cmd.forward_m_s == pytest.approx(2.0)
    assert cmd.yawspeed_deg_s > 0.0  # target columns 40-50 are right of centre
    assert rig.loop.status.mode is LoopMode.ACTIVE


async def test_setpoints_keep_their_rate_without_new_frames(clock: FakeClock) -> None:
    rig = Rig(clock)
    await rig.fly()
    n = len(rig.link.setpoints)
    for _ in range(4):  # 0.2 s without a frame: within the 0.3 s deadline
        await rig.step(frame=False)
    assert len(rig.link.setpoints) == n + 4
    assert rig.last_sent().forward_m_s == pytest.approx(2.0)


async def test_missed_freshness_deadline_zero_at_once_then_hold_then_land(clock: FakeClock) -> None:
    rig = Rig(clock, freshness={"deadline_s": 0.3, "hold_after_s": 1.0, "escalate_after_s": 2.0})
    await rig.fly()
    last_capture = rig.frame.t_capture_s
    # The camera freezes. Ticks until the frame is older than 0.3 s still fly...
    while clock() + PERIOD - last_capture <= 0.3:
        await rig.step(frame=False)
        assert not rig.last_sent().is_zero()
    # ...and the first tick past the deadline sends zero velocity.
    await rig.step(frame=False)
    stale_at = clock()
    assert rig.last_sent().is_zero()
    assert rig.loop.status.escalation is Escalation.ZERO_VELOCITY
    assert rig.loop.status.stale_reason == "frame_stale"
    while not rig.actions:
        await rig.step(frame=False)
        assert rig.last_sent().is_zero() or rig.actions
    assert rig.actions == [Action.HOLD]
    assert clock() - stale_at == pytest.approx(1.0, abs=PERIOD + 1e-9)
    assert rig.loop.mode is LoopMode.IDLE
    sent = len(rig.link.setpoints)
    await rig.link.hold()  # what the service's action runner does
    while len(rig.actions) < 2:
        await rig.step(frame=True)  # frames come back: the escalation still runs to the end
    assert rig.actions == [Action.HOLD, Action.LAND]
    assert clock() - stale_at == pytest.approx(1.0 + 2.0, abs=PERIOD + 1e-9)
    assert len(rig.link.setpoints) == sent  # nothing sent while holding


async def test_fresh_frames_after_a_short_gap_resume_flight(clock: FakeClock) -> None:
    rig = Rig(clock)
    await rig.fly()
    for _ in range(8):
        await rig.step(frame=False)
    assert rig.last_sent().is_zero()
    await rig.step()
    assert rig.last_sent().forward_m_s == pytest.approx(2.0)
    assert rig.actions == []


async def test_escalated_hold_yields_when_the_pilot_takes_over(clock: FakeClock) -> None:
    rig = Rig(clock, freshness={"hold_after_s": 0.5, "escalate_after_s": 1.0})
    await rig.fly()
    while not rig.actions:
        await rig.step(frame=False)
    await rig.link.hold()
    rig.link.pilot_sets_mode(FlightMode.POSCTL)
    for _ in range(40):
        await rig.step(frame=False)
    assert rig.actions == [Action.HOLD]  # no land: the pilot flies now
    assert "escalation_yielded_to_posctl" in rig.recorder.events()


async def test_corrupt_frames_never_reach_the_setpoint_stream(clock: FakeClock) -> None:
    rig = Rig(clock)
    await rig.fly()
    await rig.step(target_cols=slice(0, 10))  # target on the left: yaw left
    good = rig.last_sent()
    assert good.yawspeed_deg_s < 0.0
    updates = len(rig.controller.updates)
    for _ in range(3):
        await rig.step(corrupt=True, target_cols=slice(54, 64))
        assert rig.last_sent() == good  # the corrupt frame changed nothing
    assert len(rig.controller.updates) == updates
    assert rig.loop.status.corrupt_frames == 3
    # A run of corrupt frames is a stale stream: zero velocity once past the deadline.
    for _ in range(4):
        await rig.step(corrupt=True)
    assert rig.last_sent().is_zero()


async def test_pilot_mode_switch_stops_commanding_at_once_until_a_new_start(
    clock: FakeClock,
) -> None:
    rig = Rig(clock)
    await rig.fly()
    await rig.step()
    rig.link.pilot_sets_mode(FlightMode.POSCTL)
    await rig.step()
    assert rig.loop.mode is LoopMode.IDLE
    assert rig.loop.status.guard is GuardState.OVERRIDDEN
    assert rig.last_sent().is_zero()  # one zero setpoint so MAVSDK's re-send is harmless
    sent = len(rig.link.setpoints)
    rig.link.pilot_sets_mode(FlightMode.OFFBOARD)  # even back in offboard: we stay out
    for _ in range(20):
        await rig.step()
    assert len(rig.link.setpoints) == sent
    assert rig.actions == []  # and we do not fight the pilot with hold/land
    assert "pilot_override" in rig.recorder.events()
    # A new explicit start re-engages.
    rig.loop.begin_prestream(clock())
    await rig.step()
    rig.loop.engage(clock())
    await rig.step()
    assert rig.loop.guard.state is GuardState.ENGAGED
    assert rig.last_sent().forward_m_s == pytest.approx(2.0)


async def test_offboard_never_confirmed_falls_back_to_hold(clock: FakeClock) -> None:
    rig = Rig(clock)
    await rig.link.connect()
    rig.new_frame()
    rig.loop.engage(clock())  # the autopilot never switches (mode stays HOLD)
    for _ in range(25):
        await rig.step()
        assert rig.link.setpoints[-1].command.is_zero()
    assert rig.loop.status.guard is GuardState.FAILED
    assert rig.actions == [Action.HOLD]


async def test_envelope_limits_what_is_sent(clock: FakeClock) -> None:
    rig = Rig(clock, safety={"max_speed_m_s": 1.0, "max_yaw_rate_deg_s": 2.0})
    await rig.fly()
    await rig.step()
    cmd = rig.last_sent()
    assert cmd.forward_m_s == pytest.approx(1.0)
    assert abs(cmd.yawspeed_deg_s) == pytest.approx(2.0)
    assert set(rig.loop.status.limits) == {"speed", "yaw_rate"}


async def test_stale_telemetry_gives_zero_velocity(clock: FakeClock) -> None:
    rig = Rig(clock)
    await rig.fly()
    rig.link.lose_link()
    for _ in range(21):  # > 1 s without telemetry
        clock.advance(PERIOD)
        rig.new_frame()
        await rig.loop.tick()
    assert rig.loop.status.escalation >= Escalation.ZERO_VELOCITY
    assert rig.loop.status.stale_reason == "telemetry_stale"


async def test_reached_target_with_on_reached_land_requests_landing(clock: FakeClock) -> None:
    rig = Rig(clock, behaviour={"reached_share": 0.5, "on_reached": "land"})
    await rig.fly()
    await rig.step(target_cols=slice(0, 64))
    assert rig.actions == [Action.LAND]
    assert rig.loop.mode is LoopMode.IDLE
    assert "mission_complete" in rig.recorder.events()


async def test_watchdog_is_fed_only_by_healthy_ticks(clock: FakeClock) -> None:
    from companion.errors import VehicleTimeoutError

    rig = Rig(clock)
    await rig.fly()
    rig.ticks_healthy.clear()
    await rig.step()
    rig.link.inject("set_velocity_body", VehicleTimeoutError("set_velocity_body", "stuck"))
    await rig.step()
    await rig.step()
    assert rig.ticks_healthy == [True, False, True]


async def test_a_lost_hold_is_asked_again_while_the_vehicle_stays_in_offboard(
    clock: FakeClock,
) -> None:
    rig = Rig(clock, freshness={"hold_after_s": 0.5, "escalate_after_s": 20.0})
    await rig.fly()
    while not rig.actions:
        await rig.step(frame=False)
    assert rig.actions == [Action.HOLD]  # ...but it never arrives: the vehicle stays OFFBOARD
    for _ in range(45):  # 2.25 s
        await rig.step(frame=False)
    assert rig.actions == [Action.HOLD, Action.HOLD]
    await rig.link.hold()
    for _ in range(60):
        await rig.step(frame=False)
    assert rig.actions == [Action.HOLD, Action.HOLD]  # holding now: no more requests
