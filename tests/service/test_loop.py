"""The control loop on fakes with a fake clock: freshness escalation, corrupt frames, the
pilot-override rule, pre-streaming, and the envelope applied to what is sent."""

from __future__ import annotations

import pytest

from companion.flight import Action, Escalation, GuardState, LoopMode
from companion.loop import ControlLoop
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
        self.loop.flight.engage(self.clock())
        await self.step()
        assert self.loop.flight.guard.state is GuardState.ENGAGED

    def new_frame(self, **kw: object) -> None:
        self.seq += 1
        self.frame = make_frame(self.seq, self.clock(), **kw)

    async def step(self, *, frame: bool = True, telemetry: bool = True, **kw: object) -> None:
        """One tick after PERIOD; the vehicle keeps talking (unless ``telemetry=False``: it
        still receives setpoints but sends nothing); optionally a new frame."""
        self.clock.advance(PERIOD)
        if telemetry:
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
    assert rig.loop.flight.mode is LoopMode.IDLE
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
    assert rig.loop.flight.mode is LoopMode.IDLE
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
    rig.loop.flight.engage(clock())
    await rig.step()
    assert rig.loop.flight.guard.state is GuardState.ENGAGED
    assert rig.last_sent().forward_m_s == pytest.approx(2.0)


async def test_offboard_never_confirmed_falls_back_to_hold(clock: FakeClock) -> None:
    rig = Rig(clock)
    await rig.link.connect()
    rig.new_frame()
    rig.loop.flight.engage(clock())  # the autopilot never switches (mode stays HOLD)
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
    await rig.step()
    assert not rig.last_sent().is_zero()
    await rig.step(target_cols=slice(0, 64))
    assert rig.actions == [Action.LAND]
    assert rig.loop.flight.mode is LoopMode.IDLE
    assert "mission_complete" in rig.recorder.events()
    # The loop stopped commanding: what MAVSDK keeps re-sending until the landing is under way
    # (or forever, if the land is refused or skipped) is zero, not the last flying command.
    assert rig.last_sent().is_zero()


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
    assert rig.last_sent().is_zero()
    sent = len(rig.link.setpoints)
    for _ in range(45):  # 2.25 s, frames back (ArduPilot after GUID_TIMEOUT: GUIDED, stopped)
        await rig.step()
    assert rig.actions == [Action.HOLD, Action.HOLD]
    assert len(rig.link.setpoints) == sent  # it never takes control back by itself
    await rig.link.hold()
    for _ in range(60):
        await rig.step(frame=False)
    assert rig.actions == [Action.HOLD, Action.HOLD]  # holding now: no more requests


async def test_one_way_telemetry_loss_zeroes_at_once_then_holds(clock: FakeClock) -> None:
    # The vehicle stops transmitting but still receives (a one-way radio loss): frames stay fresh,
    # setpoints still arrive, only telemetry ages.
    rig = Rig(clock, freshness={"telemetry_deadline_s": 0.5, "hold_after_s": 0.5})
    await rig.fly()
    last_tel = rig.link.telemetry().t_position_s
    while clock() + PERIOD - last_tel <= 0.5:
        await rig.step(telemetry=False)
        assert not rig.last_sent().is_zero()
    await rig.step(telemetry=False)  # the first tick past the telemetry deadline: zero at once
    stale_at = clock()
    assert rig.last_sent().is_zero()
    assert rig.loop.status.stale_reason == "telemetry_stale"
    assert rig.actions == []
    while not rig.actions:
        await rig.step(telemetry=False)
        assert rig.last_sent().is_zero()
    assert rig.actions == [Action.HOLD]
    assert clock() - stale_at == pytest.approx(0.5, abs=PERIOD + 1e-9)


async def test_escalating_without_a_grace_period_still_zeroes_in_the_same_tick(
    clock: FakeClock,
) -> None:
    rig = Rig(clock, freshness={"hold_after_s": 0.0})
    await rig.fly()
    await rig.step()
    assert not rig.last_sent().is_zero()
    while not rig.actions:
        await rig.step(frame=False)
    # The first stale tick is the escalating one: its zero must still go out.
    assert rig.actions == [Action.HOLD]
    assert rig.last_sent().is_zero()


async def test_a_frame_from_the_future_is_stale(clock: FakeClock) -> None:
    # The wall clock is stepped back (NTP at boot; a Pi has no RTC) while the camera freezes: the
    # last frame now looks younger than it is. It must not stay "fresh" for the size of the step.
    rig = Rig(clock)
    await rig.fly()
    await rig.step()
    assert not rig.last_sent().is_zero()
    clock.advance(-60.0)
    await rig.step(frame=False)
    assert rig.last_sent().is_zero()
    assert rig.loop.status.stale_reason == "frame_stale"


async def test_pilot_override_during_a_link_loss_is_seen_on_return_and_sticks(
    clock: FakeClock,
) -> None:
    rig = Rig(clock, freshness={"hold_after_s": 5.0})
    await rig.fly()
    rig.link.lose_link()
    for _ in range(4):
        await rig.step(telemetry=False)
    rig.link.pilot_sets_mode(FlightMode.POSCTL)  # the autopilot's offboard-loss failsafe
    rig.link.restore_link()
    await rig.step()
    assert rig.loop.status.guard is GuardState.OVERRIDDEN
    assert rig.last_sent().is_zero()
    sent = len(rig.link.setpoints)
    rig.link.pilot_sets_mode(FlightMode.OFFBOARD)
    for _ in range(40):
        await rig.step()
    assert len(rig.link.setpoints) == sent
    assert rig.actions == []


async def test_setpoint_watchdog_zeroes_what_mavsdk_resends_when_the_loop_hangs(
    clock: FakeClock,
) -> None:
    rig = Rig(clock)  # deadline 0.3 s, grace 2 periods
    await rig.fly()
    await rig.step()
    assert not rig.last_sent().is_zero()
    captured = rig.frame.t_capture_s
    # The loop hangs right after a non-zero setpoint: no more ticks, MAVSDK re-sends it.
    clock.t_s = captured + 0.3 + 2 * PERIOD - 0.01  # just before the deadline + grace
    assert not rig.loop.watchdog.check(clock())
    assert not rig.last_sent().is_zero()
    clock.advance(0.02)
    assert rig.loop.watchdog.check(clock())
    assert rig.last_sent().is_zero()
    assert rig.link.calls[-1] == "zero_velocity_threadsafe"
    assert not rig.loop.watchdog.check(clock() + 10.0)  # once per stall
    # When the loop wakes up it says so, and its own deadline keeps the vehicle stopped.
    await rig.step(frame=False)
    assert "setpoint_watchdog_zeroed" in rig.recorder.events()
    assert rig.last_sent().is_zero()


async def test_setpoint_watchdog_never_fires_on_a_healthy_loop(clock: FakeClock) -> None:
    rig = Rig(clock, freshness={"hold_after_s": 1.0})
    await rig.fly()
    for i in range(60):  # fresh frames, then a frozen camera through to the escalation
        await rig.step(frame=i < 20)
        assert not rig.loop.watchdog.check(clock() + PERIOD)  # even just before the next tick
    assert rig.actions == [Action.HOLD]
    assert rig.loop.watchdog.fired == 0
    assert "zero_velocity_threadsafe" not in rig.link.calls


async def test_corrupt_evidence_of_any_kind_never_reaches_the_setpoint_stream(
    clock: FakeClock,
) -> None:
    import numpy as np

    from .conftest import H, W

    bad_maps = [
        np.full((H, W), np.nan, dtype=np.float32),
        -np.ones((H, W), dtype=np.float32),
        np.ones((H, W), dtype=np.complex64),
        np.ones(W, dtype=np.float32),
        "not an array",
    ]
    rig = Rig(clock)
    await rig.fly()
    await rig.step(target_cols=slice(0, 10))
    good = rig.last_sent()
    updates = len(rig.controller.updates)
    real_process = rig.loop._evidence.process
    for bad in bad_maps:
        rig.loop._evidence.process = lambda frame, bad=bad: bad
        await rig.step()
        assert rig.last_sent() == good
    rig.loop._evidence.process = real_process
    assert len(rig.controller.updates) == updates
    assert rig.loop.status.corrupt_frames == len(bad_maps)


async def test_after_a_link_loss_commanding_waits_for_a_new_heartbeat(clock: FakeClock) -> None:
    # Positions (20 Hz) come back before the next heartbeat (1 Hz): the mode the loop still holds
    # (OFFBOARD) dates from before the loss, when the autopilot's failsafe may have acted since.
    rig = Rig(clock, freshness={"hold_after_s": 5.0})
    await rig.fly()
    rig.link.lose_link()
    for _ in range(30):  # 1.5 s: past the telemetry deadline
        await rig.step(telemetry=False)
    rig.link.restore_link(heartbeat=False)
    for _ in range(10):  # positions fresh, fresh frames, no heartbeat yet
        clock.advance(PERIOD)
        rig.link.refresh(heartbeat=False)
        rig.new_frame()
        await rig.loop.tick()
        assert rig.last_sent().is_zero()
    assert rig.loop.status.stale_reason == "telemetry_stale"
    await rig.step()  # the heartbeat: still OFFBOARD, nobody took over; flying resumes
    assert rig.last_sent().forward_m_s == pytest.approx(2.0)
    assert rig.actions == []


async def test_commanding_stops_when_heartbeats_stop_although_positions_come(
    clock: FakeClock,
) -> None:
    rig = Rig(clock)  # telemetry deadline 1 s: the mode may be 1 s + 2 heartbeat periods old
    await rig.fly()
    last_heartbeat = rig.link.telemetry().t_mode_s
    while clock() + PERIOD - last_heartbeat <= 3.0:
        clock.advance(PERIOD)
        rig.link.refresh(heartbeat=False)
        rig.new_frame()
        await rig.loop.tick()
        assert not rig.last_sent().is_zero()  # one or two lost heartbeats are normal
    clock.advance(PERIOD)
    rig.link.refresh(heartbeat=False)
    rig.new_frame()
    await rig.loop.tick()
    assert rig.last_sent().is_zero()


async def test_a_land_skipped_while_the_link_was_down_is_asked_again_when_it_returns(
    clock: FakeClock,
) -> None:
    rig = Rig(clock, freshness={"hold_after_s": 0.5, "escalate_after_s": 1.0})
    await rig.fly()
    rig.link.lose_link()
    for _ in range(60):  # 3 s: stale, hold, land: all skipped by the runner (link down)
        await rig.step(telemetry=False)
    assert rig.actions == [Action.HOLD, Action.LAND]
    # ArduPilot after GUID_TIMEOUT: the link returns, the vehicle still in GUIDED, stopped.
    rig.link.restore_link()
    sent = len(rig.link.setpoints)
    for _ in range(45):  # retried at most every 2 s
        await rig.step()
    assert rig.actions == [Action.HOLD, Action.LAND, Action.LAND]
    assert len(rig.link.setpoints) == sent  # and it never streams again on its own
    await rig.link.land()  # now it lands
    for _ in range(60):
        await rig.step()
    assert rig.actions == [Action.HOLD, Action.LAND, Action.LAND]  # landing: left alone


async def test_an_escalated_land_is_not_repeated_to_a_pilot_who_took_over(
    clock: FakeClock,
) -> None:
    rig = Rig(clock, freshness={"hold_after_s": 0.5, "escalate_after_s": 1.0})
    await rig.fly()
    rig.link.lose_link()
    for _ in range(60):
        await rig.step(telemetry=False)
    rig.link.pilot_sets_mode(FlightMode.POSCTL)
    rig.link.restore_link()
    for _ in range(60):
        await rig.step()
    assert rig.actions == [Action.HOLD, Action.LAND]


async def test_the_evidence_map_is_validated_once_per_frame(
    clock: FakeClock, monkeypatch: pytest.MonkeyPatch
) -> None:
    # The loop validates each frame's map (it must: the behaviour masks it before the controller
    # sees it); the neural controller then only checks its shape, not the values a second time.
    from companion.controller import NeuralController

    checks: list[int] = []
    full_check = NeuralController._check_evidence

    def counting(self: NeuralController, evidence_hw):  # type: ignore[no-untyped-def]
        checks.append(1)
        return full_check(self, evidence_hw)

    monkeypatch.setattr(NeuralController, "_check_evidence", counting)
    rig = Rig(clock)
    rig.loop._controller = NeuralController.from_config(rig.cfg.controller)
    await rig.fly()
    for _ in range(3):
        await rig.step()
    assert rig.loop.status.frames_processed >= 3 and rig.loop.status.corrupt_frames == 0
    assert checks == []


async def test_the_neural_state_is_logged_on_neural_activity(clock: FakeClock) -> None:
    import numpy as np

    from companion.controller import NeuralController
    from companion.recorder import channels

    rig = Rig(clock, recorder={"image_every_n": 1})
    logged: list[tuple[str, np.ndarray, dict]] = []
    rig.recorder.log_array = (  # type: ignore[method-assign]
        lambda channel, t_s, array, **kw: logged.append((channel, array, kw))
    )
    controller = NeuralController.from_config(rig.cfg.controller)
    rig.loop._controller = controller
    await rig.fly()
    for _ in range(4):
        await rig.step()
    activity = [(array, kw) for channel, array, kw in logged if channel == channels.ACTIVITY]
    evidence = [array for channel, array, _kw in logged if channel == channels.EVIDENCE]
    assert activity and len(activity) == len(evidence)  # with every logged evidence map
    array, kw = activity[-1]
    assert kw["encoding"] == "raw" and array.dtype == np.float32
    assert array.shape == (rig.cfg.controller.rows, rig.cfg.controller.cols)
    np.testing.assert_array_equal(array.reshape(-1), controller.state.astype(np.float32))


async def test_a_frame_computed_across_a_restart_is_dropped_and_the_reset_waits_for_it(
    clock: FakeClock,
) -> None:
    import asyncio
    import threading

    release = threading.Event()
    started = threading.Event()

    class SlowEvidence(FakeEvidence):
        def process(self, frame):  # type: ignore[no-untyped-def]
            started.set()
            release.wait(5.0)
            return super().process(frame)

    rig = Rig(clock)
    evidence = SlowEvidence()
    rig.loop._evidence = evidence
    await rig.link.connect()
    rig.new_frame(target_cols=slice(0, 64))
    running = asyncio.create_task(rig.loop.run())
    try:
        await asyncio.to_thread(started.wait, 5.0)  # the worker is inside process()
        rig.loop.begin_prestream(clock())  # a restart while the frame is computed
        assert evidence.resets == 0 and rig.controller.resets == 0  # not under the worker
        release.set()
        async with asyncio.timeout(5.0):
            while evidence.resets == 0:
                await asyncio.sleep(0.01)
        await asyncio.sleep(0.1)
        assert rig.controller.resets == 1
        assert rig.loop.status.frames_processed == 0  # its result belonged to the old run
    finally:
        running.cancel()
        with pytest.raises(asyncio.CancelledError):
            await running
