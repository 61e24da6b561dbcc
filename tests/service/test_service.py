"""The service in process on fakes: arm audit, start, pilot override, shutdown phases, SIGTERM."""

from __future__ import annotations

import asyncio
import contextlib
import os
import signal
import time
from collections.abc import AsyncIterator, Callable
from typing import Any

import pytest

from companion.config import ServiceConfig
from companion.errors import SafetyError, VehicleRejectedError
from companion.flight import GuardState, LoopMode
from companion.service import CompanionService, Phase
from companion.service import run_service as _run_service
from companion.vehicle.base import FlightMode
from companion.vehicle.fake import FakeLink

from .conftest import (
    FakeCamera,
    FakeController,
    FakeEvidence,
    ListRecorder,
    make_frame,
    service_config,
)


@contextlib.asynccontextmanager
async def run_service(config: ServiceConfig, **components: Any) -> AsyncIterator[CompanionService]:
    """``run_service``, and afterwards: every state change seen was one the drawn table knows."""
    async with _run_service(config, **components) as svc:
        yield svc
    assert svc.flight is not None and svc.flight.undrawn == []


async def wait_until(predicate: Callable[[], bool], timeout_s: float = 5.0) -> None:
    async with asyncio.timeout(timeout_s):
        while not predicate():
            await asyncio.sleep(0.01)


async def frames_flowing(svc: CompanionService) -> None:
    await wait_until(lambda: svc.loop is not None and svc.loop.status.frame_seq is not None)


async def flying(svc: CompanionService) -> None:
    """Armed, airborne at 5 m, frames flowing, mission started."""
    await svc.arm()
    await svc.takeoff(5.0)
    await frames_flowing(svc)
    await svc.start()


class SkewClock:
    """Wall-clock seconds plus an offset the test moves forward: waits of seconds of flight time
    take a fraction of that in wall time (:meth:`Parts.pass_time`)."""

    def __init__(self) -> None:
        self.offset_s = 0.0

    def __call__(self) -> float:
        return time.time() + self.offset_s


class Parts:
    def __init__(self, **link_kw: object) -> None:
        self.clock = SkewClock()
        self.link = FakeLink(clock=self.clock, **link_kw)  # type: ignore[arg-type]
        self.camera = FakeCamera()
        self.recorder = ListRecorder()
        self.seq = 0
        self.heartbeat = True  # False: positions keep coming, heartbeats (flight mode) do not
        self._feeding: asyncio.Task[None] | None = None

    def kwargs(self) -> dict[str, object]:
        return {
            "link": self.link,
            "camera": self.camera,
            "evidence": FakeEvidence(),
            "controller": FakeController(),
            "recorder": self.recorder,
            "clock": self.clock,
        }

    def _inputs(self) -> None:
        self.seq += 1
        self.camera.push(make_frame(self.seq, self.clock()))
        self.link.refresh(heartbeat=self.heartbeat)

    async def feed(self) -> None:
        """A live camera at 30 Hz; the vehicle keeps sending telemetry."""
        while True:
            self._inputs()
            await asyncio.sleep(1 / 30)

    async def pass_time(self, seconds: float, *, until: Callable[[], bool] | None = None) -> None:
        """Let ``seconds`` of the service's clock pass (or until ``until()``) at about four times
        wall speed: in 0.1 s steps, each with a new frame and telemetry (as the camera and the
        vehicle keep talking) and about half a control tick of wall time."""
        end_s = self.clock.offset_s + seconds
        while self.clock.offset_s < end_s - 1e-9 and not (until is not None and until()):
            self.clock.offset_s = min(end_s, self.clock.offset_s + 0.1)
            self._inputs()
            await asyncio.sleep(0.025)
        if until is not None:
            assert until(), f"not within {seconds:g} s of flight time"


@pytest.fixture
async def parts():
    p = Parts()
    task = asyncio.create_task(p.feed())
    yield p
    task.cancel()
    with pytest.raises(asyncio.CancelledError):
        await task


async def test_arm_refuses_when_the_failsafe_audit_fails(parts: Parts) -> None:
    parts.link.params["COM_OF_LOSS_T"] = 30.0
    async with run_service(service_config(), **parts.kwargs()) as svc:
        with pytest.raises(SafetyError, match="COM_OF_LOSS_T = 30 s"):
            await svc.arm()
        assert not parts.link.telemetry().armed
        assert "arm" not in parts.link.calls


async def test_arm_takeoff_start_and_fly(parts: Parts) -> None:
    async with run_service(service_config(), **parts.kwargs()) as svc:
        assert svc.phase is Phase.RUNNING
        assert (await svc.arm())["autopilot"] == "px4"
        await svc.takeoff(5.0)
        await frames_flowing(svc)
        await svc.start()
        assert svc.flight is not None and svc.flight.guard.state is GuardState.ENGAGED
        # Pre-streamed for longer than a second before the switch (the fake enforces it).
        first = parts.link.setpoints[0].t_s
        switch = next(s.t_s for s in parts.link.setpoints if s.mode is FlightMode.OFFBOARD)
        assert switch - first > 1.0
        await wait_until(lambda: parts.link.setpoints[-1].command.forward_m_s > 0.0)
        status = svc.status()
        assert status["loop"]["mode"] == "active"
        assert status["link"]["armed"] is True
        assert status["loop"]["frame_age_s"] is not None
    assert svc.phase is Phase.STOPPED


async def test_start_is_refused_on_the_ground_and_without_frames() -> None:
    parts = Parts()
    async with run_service(service_config(), **parts.kwargs()) as svc:
        with pytest.raises(SafetyError, match="armed and airborne"):
            await svc.start()
        await svc.arm()
        await svc.takeoff(5.0)
        with pytest.raises(SafetyError, match="camera is not delivering fresh frames"):
            await svc.start()
        assert all(s.command.is_zero() for s in parts.link.setpoints)


async def test_takeoff_outside_the_altitude_limits_is_refused(parts: Parts) -> None:
    async with run_service(service_config(), **parts.kwargs()) as svc:
        await svc.arm()
        with pytest.raises(SafetyError, match="allowed: between"):
            await svc.takeoff(100.0)


async def test_rejected_offboard_start_leaves_the_service_idle(parts: Parts) -> None:
    async with run_service(service_config(), **parts.kwargs()) as svc:
        await svc.arm()
        await svc.takeoff(5.0)
        parts.link.inject(
            "start_offboard", VehicleRejectedError("offboard.start", "denied", "COMMAND_DENIED")
        )
        with pytest.raises(VehicleRejectedError) as info:
            await svc.start()
        assert info.value.result == "COMMAND_DENIED"
        assert svc.flight is not None and svc.flight.mode is LoopMode.IDLE
        n = len(parts.link.setpoints)
        await asyncio.sleep(0.2)
        assert len(parts.link.setpoints) == n


async def test_pilot_override_stops_commanding_until_a_new_start(parts: Parts) -> None:
    async with run_service(service_config(), **parts.kwargs()) as svc:
        await flying(svc)
        parts.link.pilot_sets_mode(FlightMode.POSCTL)
        assert svc.loop is not None
        await wait_until(lambda: svc.flight.mode is LoopMode.IDLE)
        sent = len(parts.link.setpoints)
        await asyncio.sleep(0.3)
        assert len(parts.link.setpoints) == sent
        assert "hold" not in parts.link.calls and "land" not in parts.link.calls
        assert svc.status()["loop"]["guard"] == "overridden"
        await svc.start()  # explicit: takes control again
        await wait_until(lambda: len(parts.link.setpoints) > sent + 3)
        assert svc.flight.guard.state is GuardState.ENGAGED


async def test_camera_freeze_in_flight_holds_then_lands(parts: Parts) -> None:
    cfg = service_config(freshness={"hold_after_s": 0.2, "escalate_after_s": 0.3})
    async with run_service(cfg, **parts.kwargs()) as svc:
        await flying(svc)
        parts.camera.push = lambda frame: None  # the camera freezes
        await wait_until(lambda: "land" in parts.link.calls)
        assert parts.link.calls.index("hold") < parts.link.calls.index("land")
        assert parts.link.telemetry().flight_mode is FlightMode.LAND


async def test_stop_zeroes_and_holds(parts: Parts) -> None:
    async with run_service(service_config(), **parts.kwargs()) as svc:
        await flying(svc)
        await wait_until(lambda: svc.loop.watchdog.armed)  # flying: a non-zero setpoint out
        result = await svc.stop()
        assert result["held"] is True
        assert parts.link.setpoints[-1].command.is_zero()
        assert parts.link.telemetry().flight_mode is FlightMode.HOLD
        assert not svc.loop.watchdog.armed  # its zero counts: no late zero into a held vehicle


async def test_leaving_the_block_shuts_down_in_phases(parts: Parts) -> None:
    async with run_service(service_config(), **parts.kwargs()) as svc:
        await flying(svc)
        parts.link.calls.clear()
    # zero velocity, leave offboard (hold), flush/close the log (owned: not here), close link.
    assert parts.link.calls[-3:] == ["set_velocity_body", "hold", "close"]
    assert parts.link.setpoints[-1].command.is_zero()
    assert parts.camera.closed
    assert "shutdown" in parts.recorder.events()


async def test_startup_error_propagates_and_nothing_is_armed() -> None:
    from companion.errors import VehicleTimeoutError

    parts = Parts()
    parts.link.inject("connect", VehicleTimeoutError("connect", "no heartbeat"))
    with pytest.raises(VehicleTimeoutError):
        async with run_service(service_config(), **parts.kwargs()):
            pytest.fail("must not get here")
    assert "arm" not in parts.link.calls


async def test_sigterm_shuts_down_in_phases_and_restores_handlers(parts: Parts) -> None:
    def previous(sig: int, frame: object) -> None:  # pragma: no cover - must not be called
        raise AssertionError("old handler called while the service ran")

    old = signal.signal(signal.SIGTERM, previous)
    try:
        svc = CompanionService(service_config(), **parts.kwargs())
        serving = asyncio.create_task(svc.serve(install_signal_handlers=True))
        await svc.wait_started()
        await flying(svc)
        parts.link.calls.clear()
        os.kill(os.getpid(), signal.SIGTERM)
        await asyncio.wait_for(serving, 10.0)
        assert svc.exit_signal == signal.SIGTERM
        assert parts.link.calls[-3:] == ["set_velocity_body", "hold", "close"]
        assert parts.link.setpoints[-1].command.is_zero()
        assert svc.phase is Phase.STOPPED
        assert signal.getsignal(signal.SIGTERM) is previous
    finally:
        signal.signal(signal.SIGTERM, old)


async def test_link_loss_leaves_it_to_the_autopilot_and_does_not_fight_on_return(
    parts: Parts,
) -> None:
    cfg = service_config(freshness={"hold_after_s": 0.3, "escalate_after_s": 0.5})
    async with run_service(cfg, **parts.kwargs()) as svc:
        await flying(svc)
        parts.link.lose_link()
        await parts.pass_time(5.0, until=lambda: "action_hold_skipped" in parts.recorder.events())
        # The autopilot's offboard-loss failsafe switched modes while the link was down.
        parts.link.pilot_sets_mode(FlightMode.POSCTL)
        parts.link.restore_link()
        await parts.pass_time(1.5)  # well past hold_after_s + escalate_after_s
        assert "hold" not in parts.link.calls
        assert "land" not in parts.link.calls
        # The skipped hold ended MAVSDK's re-sending locally instead (else it reaches the
        # vehicle on return).
        assert "stop_setpoints" in parts.link.calls
        assert parts.link.telemetry().flight_mode is FlightMode.POSCTL
        assert svc.flight is not None and svc.flight.mode is LoopMode.IDLE


async def test_a_hold_due_as_the_link_returns_waits_for_a_heartbeat(parts: Parts) -> None:
    # The link is back (positions, 20 Hz) when the escalation's hold falls due, but no heartbeat
    # (1 Hz) has come since: the mode held (OFFBOARD, 2 s old) dates from before the loss. The
    # hold is skipped, else it would override whatever the failsafe chose meanwhile.
    cfg = service_config(freshness={"hold_after_s": 1.0, "escalate_after_s": 30.0})
    async with run_service(cfg, **parts.kwargs()) as svc:
        await flying(svc)
        parts.link.lose_link()
        await parts.pass_time(1.6)  # telemetry stale at 1 s; the hold falls due at 2 s
        parts.heartbeat = False
        parts.link.restore_link(heartbeat=False)
        await wait_until(lambda: "action_hold_skipped" in parts.recorder.events())
        assert parts.link.telemetry().flight_mode is FlightMode.OFFBOARD  # (the stale reading)
        assert "stop_setpoints" in parts.link.calls
        assert svc.loop is not None and not svc.loop.watchdog.armed
        # The next heartbeat tells: the failsafe's mode. The service yields to it.
        parts.link.pilot_sets_mode(FlightMode.POSCTL)
        parts.heartbeat = True
        await wait_until(lambda: any(
            e.startswith("escalation_yielded") for e in parts.recorder.events()
        ))
        await parts.pass_time(2.5)  # past a hold retry
        assert not {"hold", "land", "return_to_launch"} & set(parts.link.calls)
        assert parts.link.telemetry().flight_mode is FlightMode.POSCTL


async def test_single_target_mission_lands_and_reports_where(parts: Parts) -> None:
    cfg = service_config(behaviour={"reached_share": 0.5, "on_reached": "land"})
    async with run_service(cfg, **parts.kwargs()) as svc:
        await svc.arm()
        await svc.takeoff(5.0)
        parts.link.set_state(north_m=3.0, east_m=4.0)
        await frames_flowing(svc)
        await svc.start()
        started = time.time()
        parts.camera.push = lambda frame: parts.camera.frames.put_nowait(  # type: ignore[method-assign]
            make_frame(frame.seq, frame.t_capture_s, target_cols=slice(0, 64))
        )
        event = await svc.wait_for_event("target_reached", 5.0, since_s=started)
        assert event.fields["position_ned_m"] == [3.0, 4.0, -5.0]
        await wait_until(lambda: "land" in parts.link.calls)
        assert svc.status()["loop"]["targets_reached"] == 1


async def test_an_action_asked_for_before_an_operator_command_is_never_performed_late(
    parts: Parts,
) -> None:
    from companion.flight import Action

    async with run_service(service_config(), **parts.kwargs()) as svc:
        await svc.arm()
        await svc.takeoff(5.0)  # the fake holds after takeoff: LAND would be allowed from there
        await frames_flowing(svc)
        assert svc.loop is not None
        before_start = svc.flight.epoch
        starting = asyncio.create_task(svc.start())
        await wait_until(lambda: svc.flight.mode is LoopMode.PRESTREAM)
        # An escalation's LAND, asked for just before the operator's start, reaches the action
        # runner while start holds the command lock (the runner was busy with a slow command).
        svc.flight.actions.put_nowait((Action.LAND, before_start))
        await starting
        await asyncio.sleep(0.3)  # the action runner has had its turn
        assert "land" not in parts.link.calls
        assert parts.link.telemetry().flight_mode is FlightMode.OFFBOARD
        assert svc.flight.guard.state is GuardState.ENGAGED
        assert "action_land_skipped" in parts.recorder.events()


async def test_land_and_return_from_offboard_zero_the_setpoint_first(parts: Parts) -> None:
    async with run_service(service_config(), **parts.kwargs()) as svc:
        await svc.arm()
        await svc.takeoff(5.0)
        await frames_flowing(svc)
        for command, call in ((svc.land, "land"), (svc.return_to_launch, "return_to_launch")):
            await svc.start()
            await wait_until(lambda: parts.link.setpoints[-1].command.forward_m_s > 0.0)
            # The mode change is refused: MAVSDK keeps re-sending the last setpoint.
            parts.link.inject(call, VehicleRejectedError(call, "denied", "COMMAND_DENIED"))
            with pytest.raises(VehicleRejectedError):
                await command()
            assert parts.link.setpoints[-1].command.is_zero()
            assert parts.link.telemetry().flight_mode is FlightMode.OFFBOARD


async def test_a_cancelled_shutdown_still_closes_the_log_camera_and_link(
    parts: Parts, tmp_path
) -> None:
    from companion.recorder.reader import read_log

    cfg = service_config(recorder={"enabled": True, "directory": str(tmp_path)})
    kwargs = parts.kwargs()
    del kwargs["recorder"]  # the service opens (and owns) a real flight recorder
    svc = CompanionService(cfg, **kwargs)
    serving = asyncio.create_task(svc.serve(install_signal_handlers=False))
    await svc.wait_started()
    await svc.arm()
    await svc.takeoff(5.0)
    await frames_flowing(svc)
    await svc.start()
    holding = asyncio.Event()

    async def stuck_hold() -> None:  # the autopilot never acknowledges
        holding.set()
        await asyncio.sleep(3600)

    parts.link.hold = stuck_hold  # type: ignore[method-assign]
    svc.request_exit()
    await asyncio.wait_for(holding.wait(), 5.0)
    serving.cancel()  # e.g. a second Ctrl-C, or `companion demo` cancelled
    with pytest.raises(asyncio.CancelledError):
        await serving
    assert svc.phase is Phase.STOPPED
    assert parts.camera.closed
    assert parts.link.calls[-1] == "close"
    assert svc.log_path is not None
    records = list(read_log(svc.log_path))
    assert any(r.channel == "/setpoint" or "setpoint" in r.channel for r in records)


async def test_a_hung_event_loop_gets_its_setpoint_zeroed_by_the_watchdog_thread(
    parts: Parts,
) -> None:
    hang = asyncio.Event()
    log = parts.recorder.log

    def hanging_log(channel: str, t_s: float, message: dict) -> None:
        # (Frames are processed in the frame worker, off the event loop: the stuck call is one
        # the event loop makes itself, here the recorder's, as a stuck native call would be.)
        if hang.is_set() and channel == "/control/step":
            hang.clear()
            time.sleep(1.0)  # blocks the whole event loop
        log(channel, t_s, message)

    parts.recorder.log = hanging_log  # type: ignore[method-assign]
    kwargs = parts.kwargs()
    async with run_service(service_config(), **kwargs) as svc:
        await flying(svc)
        await wait_until(lambda: parts.link.setpoints[-1].command.forward_m_s > 0.0)
        hang.set()
        await wait_until(lambda: not hang.is_set())
        await asyncio.sleep(0)  # the loop is back
        # While the event loop was blocked, the watchdog thread replaced the flying setpoint
        # (which MAVSDK would have kept re-sending) with zero.
        assert "zero_velocity_threadsafe" in parts.link.calls
        index = parts.link.calls.index("zero_velocity_threadsafe")
        assert parts.link.calls[index - 1] == "set_velocity_body"
        await wait_until(lambda: "setpoint_watchdog_zeroed" in parts.recorder.events())


async def test_escalation_hold_is_performed_when_a_heartbeat_is_late(parts: Parts) -> None:
    # Heartbeats come at 1 Hz, so MAVSDK's flight mode is routinely ~1 s old (measured against the
    # SITL); one lost on a radio link makes it 2 s. That is not "link down": the hold must happen.
    cfg = service_config(freshness={"hold_after_s": 0.2, "escalate_after_s": 30.0})
    async with run_service(cfg, **parts.kwargs()) as svc:
        await flying(svc)
        parts.heartbeat = False
        await parts.pass_time(1.0)
        parts.camera.push = lambda frame: None  # the camera freezes: hold ~0.5 s later
        await wait_until(lambda: "action_hold_done" in parts.recorder.events()
                         or "action_hold_skipped" in parts.recorder.events())
        assert "action_hold_done" in parts.recorder.events()
        assert parts.link.telemetry().flight_mode is FlightMode.HOLD


async def test_after_a_skipped_hold_a_hold_seen_on_return_is_the_failsafes_and_wins(
    parts: Parts,
) -> None:
    # PX4 with COM_OBL_RC_ACT 5 (Hold) or a pilot's LOITER (MAVSDK: HOLD): the service never
    # held (the link was down), so the escalation must not go on to land over that hold.
    cfg = service_config(freshness={"hold_after_s": 1.0, "escalate_after_s": 2.0})
    async with run_service(cfg, **parts.kwargs()) as svc:
        await flying(svc)
        parts.link.lose_link()
        await parts.pass_time(5.0, until=lambda: "action_hold_skipped" in parts.recorder.events())
        parts.link.pilot_sets_mode(FlightMode.HOLD)  # the failsafe, while the link is down
        parts.link.restore_link()
        await wait_until(lambda: any(
            e.startswith("escalation_yielded") for e in parts.recorder.events()
        ))
        await parts.pass_time(2.5)  # past escalate_after_s and a retry
        assert not {"hold", "land", "return_to_launch"} & set(parts.link.calls)


async def test_guided_after_the_loss_is_still_ours_and_is_held_once_the_link_returns(
    parts: Parts,
) -> None:
    # ArduCopter after GUID_TIMEOUT: stopped, but still in GUIDED (MAVSDK: OFFBOARD) when the
    # link returns. Nobody streams to it: the skipped hold is asked again and performed.
    cfg = service_config(freshness={"hold_after_s": 1.0, "escalate_after_s": 30.0})
    async with run_service(cfg, **parts.kwargs()) as svc:
        await flying(svc)
        parts.link.lose_link()
        await parts.pass_time(5.0, until=lambda: "action_hold_skipped" in parts.recorder.events())
        assert "hold" not in parts.link.calls
        parts.link.restore_link()
        await parts.pass_time(8.0, until=lambda: "hold" in parts.link.calls)
        assert parts.link.telemetry().flight_mode is FlightMode.HOLD


async def test_a_skipped_action_leaves_the_stream_alone_while_the_loop_commands(
    parts: Parts,
) -> None:
    from companion.flight import Action

    # Heartbeats stop (positions come): the loop still streams (zero) until its own escalation;
    # an action skipped meanwhile must not end that stream under it.
    cfg = service_config(freshness={"hold_after_s": 30.0})
    async with run_service(cfg, **parts.kwargs()) as svc:
        await flying(svc)
        parts.heartbeat = False
        await parts.pass_time(3.3)  # the mode older than telemetry deadline + 2 heartbeat periods
        assert svc.flight is not None and svc.flight.mode is LoopMode.ACTIVE
        svc.flight.request(Action.HOLD)
        await wait_until(lambda: "action_hold_skipped" in parts.recorder.events())
        assert "stop_setpoints" not in parts.link.calls
        sent = len(parts.link.setpoints)
        await asyncio.sleep(0.2)
        assert len(parts.link.setpoints) > sent  # still streaming


@pytest.mark.parametrize("action", ["hold", "land", "return"])
async def test_the_action_runner_never_acts_on_a_vehicle_someone_else_flies(
    parts: Parts, action: str
) -> None:
    from companion.flight import Action

    async with run_service(service_config(), **parts.kwargs()) as svc:
        await svc.arm()
        await svc.takeoff(5.0)
        parts.link.pilot_sets_mode(FlightMode.POSCTL)
        await asyncio.sleep(0.05)
        svc.flight.request(Action(action))  # what an escalation or mission end asks for
        await wait_until(lambda: f"action_{action}_skipped" in parts.recorder.events())
        assert parts.link.telemetry().flight_mode is FlightMode.POSCTL
        assert not {"hold", "land", "return_to_launch"} & set(parts.link.calls)


class RecordingNotifier:
    def __init__(self) -> None:
        self.pings = 0

    def ready(self, status: str = "") -> None: ...

    def watchdog(self) -> None:
        self.pings += 1

    def stopping(self) -> None: ...

    def status(self, text: str) -> None: ...

    def close(self) -> None: ...


async def test_systemd_watchdog_is_not_fed_while_setpoints_cannot_be_sent(parts: Parts) -> None:
    from companion.errors import VehicleTimeoutError

    notifier = RecordingNotifier()
    async with run_service(service_config(), notifier=notifier, **parts.kwargs()) as svc:
        await flying(svc)
        await wait_until(lambda: notifier.pings > 3)
        stuck = VehicleTimeoutError("set_velocity_body", "stuck")
        parts.link.inject("set_velocity_body", stuck, always=True)
        await asyncio.sleep(0.1)
        notifier.pings = 0
        await asyncio.sleep(0.3)  # six ticks that could not send
        assert notifier.pings == 0
        parts.link.clear_injections()
        await wait_until(lambda: notifier.pings > 0)


# --- operator commands ask the flight state machine (issue 13 items 2 and 7, issue 12) ---------


async def test_takeoff_is_refused_unless_armed_on_the_ground(parts: Parts) -> None:
    # Two `takeoff --altitude 25` used to stack to 52.6 m under a 30 m ceiling: a takeoff in the
    # air, while the service flies OFFBOARD, or while landing is refused with what to do.
    async with run_service(service_config(), **parts.kwargs()) as svc:
        with pytest.raises(SafetyError, match="refused: the vehicle is on the ground, disarmed; "
                           "run `companion arm` first"):
            await svc.takeoff(5.0)
        await svc.arm()
        await svc.takeoff(5.0)
        with pytest.raises(SafetyError, match="takeoff: refused: the vehicle is airborne.*"
                           "takeoff only from the ground, armed"):
            await svc.takeoff(5.0)
        await frames_flowing(svc)
        await svc.start()
        with pytest.raises(SafetyError, match="refused: the service is commanding"):
            await svc.takeoff(5.0)
        await svc.land()
        with pytest.raises(SafetyError, match="refused: the vehicle is landing"):
            await svc.takeoff(5.0)
        assert parts.link.calls.count("takeoff") == 1
        assert parts.link.telemetry().relative_altitude_m == 5.0


async def test_land_and_return_on_a_disarmed_vehicle_on_the_ground_are_refused(
    parts: Parts,
) -> None:
    async with run_service(service_config(), **parts.kwargs()) as svc:
        for command, word in ((svc.land, "land"), (svc.return_to_launch, "return")):
            with pytest.raises(SafetyError, match=f"{word}: refused: the vehicle is on the "
                               f"ground, disarmed; nothing to {word}"):
                await command()
        assert not {"land", "return_to_launch"} & set(parts.link.calls)
        assert parts.link.telemetry().flight_mode is FlightMode.HOLD


async def test_start_is_refused_during_a_landing(parts: Parts) -> None:
    async with run_service(service_config(), **parts.kwargs()) as svc:
        await flying(svc)
        await svc.land()
        with pytest.raises(SafetyError, match="start: refused: the vehicle is landing; let it "
                           "land"):
            await svc.start()
        await asyncio.sleep(0.1)
        assert parts.link.telemetry().flight_mode is FlightMode.LAND
        assert parts.link.calls.count("start_offboard") == 1
        assert svc.flight is not None and svc.flight.mode is LoopMode.IDLE


async def test_start_is_refused_during_the_autopilots_low_battery_return(parts: Parts) -> None:
    async with run_service(service_config(), **parts.kwargs()) as svc:
        await flying(svc)
        # The autopilot's low-battery failsafe (6 %) returns the vehicle: the pilot guard stops
        # commanding; a `start` would take the vehicle back from the failsafe.
        parts.link.set_state(battery_remaining=0.06)
        parts.link.pilot_sets_mode(FlightMode.RETURN_TO_LAUNCH)
        await wait_until(lambda: svc.flight is not None and svc.flight.mode is LoopMode.IDLE)
        with pytest.raises(SafetyError, match="start: refused: the autopilot's failsafe .*"
                           "the autopilot's failsafe wins"):
            await svc.start()
        await asyncio.sleep(0.1)
        assert parts.link.telemetry().flight_mode is FlightMode.RETURN_TO_LAUNCH
        assert parts.link.calls.count("start_offboard") == 1
        assert svc.status()["state"] == "failsafe"


async def test_stop_with_nothing_to_stop_says_what_the_vehicle_does(parts: Parts) -> None:
    async with run_service(service_config(), **parts.kwargs()) as svc:
        result = await svc.stop()
        assert result["held"] is False
        assert result["note"] == (
            "was not commanding; the vehicle is on the ground, disarmed (mode hold); to fly: "
            "`companion arm`, `companion takeoff`, `companion start`"
        )
        await svc.arm()
        await svc.takeoff(5.0)
        parts.link.pilot_sets_mode(FlightMode.POSCTL)
        await asyncio.sleep(0.05)
        result = await svc.stop()
        assert "the pilot flies the vehicle (mode posctl)" in result["note"]
        assert "hold" not in parts.link.calls  # the pilot's vehicle is left alone


async def test_stop_holds_a_vehicle_left_in_offboard_with_nobody_streaming(parts: Parts) -> None:
    # PX4 after `land` issued while flying OFFBOARD and aborted, ArduCopter stopped in GUIDED
    # after GUID_TIMEOUT: in OFFBOARD/GUIDED, airborne, and nobody streams to it.
    async with run_service(service_config(), **parts.kwargs()) as svc:
        await svc.arm()
        await svc.takeoff(5.0)
        parts.link.pilot_sets_mode(FlightMode.OFFBOARD)
        await asyncio.sleep(0.05)
        result = await svc.stop()
        assert result["held"] is True
        assert parts.link.calls[-2:] == ["set_velocity_body", "hold"]
        assert parts.link.setpoints[-1].command.is_zero()
        assert parts.link.telemetry().flight_mode is FlightMode.HOLD


async def test_a_security_event_stops_commanding_and_holds(parts: Parts) -> None:
    async with run_service(service_config(), **parts.kwargs()) as svc:
        await flying(svc)
        svc.security_event("a second source claims system 1")
        await wait_until(lambda: "action_security_hold_done" in parts.recorder.events())
        assert parts.link.telemetry().flight_mode is FlightMode.HOLD
        assert parts.link.setpoints[-1].command.is_zero()
        assert svc.flight is not None and svc.flight.mode is LoopMode.IDLE
        assert svc.status()["security"] == "a second source claims system 1"


# --- frame-triggered control (issue 14 item 4) ------------------------------------------------


async def test_each_new_frame_is_processed_off_the_event_loop_and_its_setpoint_sent_at_once(
    parts: Parts,
) -> None:
    import threading

    threads: set[str] = set()

    class WhereEvidence(FakeEvidence):
        def process(self, frame):  # type: ignore[no-untyped-def]
            threads.add(threading.current_thread().name)
            return super().process(frame)

    # A slow keep-alive (4 Hz): a 30 Hz camera must still get one setpoint per frame.
    cfg = service_config(loop={"setpoint_rate_hz": 4.0})
    kwargs = {**parts.kwargs(), "evidence": WhereEvidence()}
    async with run_service(cfg, **kwargs) as svc:
        await flying(svc)
        assert svc.loop is not None
        processed = svc.loop.status.frames_processed
        sent = len(parts.link.setpoints)
        await asyncio.sleep(1.0)
        frames = svc.loop.status.frames_processed - processed
        setpoints = len(parts.link.setpoints) - sent
        assert frames >= 10  # the 30 Hz camera, on a loaded machine
        assert setpoints >= frames  # one per frame (and keep-alives): not 4 a second
        assert threads and all(name.startswith("frame-worker") for name in threads)


async def test_the_keep_alive_streams_while_no_frames_come(parts: Parts) -> None:
    async with run_service(service_config(freshness={"hold_after_s": 30.0}),
                           **parts.kwargs()) as svc:
        await flying(svc)
        parts.camera.push = lambda frame: None  # the camera stops
        await asyncio.sleep(0.1)
        sent = len(parts.link.setpoints)
        await asyncio.sleep(0.5)
        assert len(parts.link.setpoints) - sent >= 5  # the 20 Hz keep-alive (zero: stale frame)
        assert parts.link.setpoints[-1].command.is_zero()
