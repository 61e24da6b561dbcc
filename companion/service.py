"""The companion service: one owner of the vehicle link, with explicit phases.

Phases (as uvicorn's server): **startup** (build the evidence stage and controller, open the
recorder, connect the link with a deadline, open the camera, open the control socket, tell systemd
READY=1), **main loop** (a TaskGroup of: the control loop at the fixed setpoint rate, the camera
reader filling a newest-frame slot, the slow-action runner, the health task), **shutdown**
(triggered by SIGTERM/SIGINT or :meth:`CompanionService.request_exit`): stop commanding, zero
velocity, leave offboard (hold), close the control socket and the camera, flush and close the
flight log, close the MAVSDK connection. The old signal handlers are restored afterwards.

Use in process (tests, ``companion demo``)::

    async with run_service(config) as svc:
        await svc.arm()
        await svc.takeoff()
        await svc.start()
        ...
        await svc.land()

or from the command line: ``companion run --config FILE``.
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import enum
import logging
import math
import signal
import threading
import time
from collections.abc import AsyncIterator, Callable, Iterator
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from companion.config import ServiceConfig
from companion.control_socket import ControlServer
from companion.errors import (
    CameraStalledError,
    CompanionError,
    EndOfStream,
    SafetyError,
    VehicleError,
    VehicleRejectedError,
    VehicleTimeoutError,
)
from companion.loop import Action, ControlLoop, LoopEvent, LoopMode, NullRecorder, Recorder
from companion.recorder import channels
from companion.recorder.channels import telemetry_message
from companion.recorder.writer import recorder_status
from companion.safety import (
    GuardState,
    age_within,
    audit_params,
    check_failsafes,
    stream_loss_timeout_s,
)
from companion.sdnotify import SystemdNotifier
from companion.sections import CameraSource, Controller, EvidenceStage
from companion.types import Frame, VelocityCommand
from companion.vehicle.base import FlightMode, VehicleLink

log = logging.getLogger(__name__)

HANDLED_SIGNALS = (signal.SIGINT, signal.SIGTERM)

#: The service's own slow actions (escalation, mission end) only act on a vehicle it controls.
_ACTION_ALLOWED_FROM = {
    Action.HOLD: frozenset({FlightMode.OFFBOARD}),
    Action.LAND: frozenset({FlightMode.OFFBOARD, FlightMode.HOLD}),
    Action.RETURN: frozenset({FlightMode.OFFBOARD, FlightMode.HOLD}),
}


class Phase(enum.Enum):
    CREATED = "created"
    STARTING = "starting"
    RUNNING = "running"
    STOPPING = "stopping"
    STOPPED = "stopped"


def _finite(value: float) -> float | None:
    return value if math.isfinite(value) else None


class CompanionService:
    """The service; components are built from ``config`` unless injected (tests inject fakes)."""

    def __init__(
        self,
        config: ServiceConfig,
        *,
        link: VehicleLink | None = None,
        camera: CameraSource | None = None,
        evidence: EvidenceStage | None = None,
        controller: Controller | None = None,
        recorder: Recorder | None = None,
        notifier: SystemdNotifier | None = None,
        control_socket: bool | None = None,
        clock: Callable[[], float] = time.time,
    ) -> None:
        self.config = config
        self._link = link
        self._camera = camera
        self._evidence = evidence
        self._controller = controller
        self._recorder = recorder
        self._notifier = notifier if notifier is not None else SystemdNotifier(None)
        self._socket_enabled = (
            config.control_socket.enabled if control_socket is None else control_socket
        )
        self._clock = clock
        self.phase = Phase.CREATED
        self.loop: ControlLoop | None = None
        self.log_path: Path | None = None
        self._server: ControlServer | None = None
        self._frame: Frame | None = None
        # Slow actions the loop asks for, each tagged with the operator epoch it was asked in.
        self._actions: asyncio.Queue[tuple[Action, int]] = asyncio.Queue(maxsize=64)
        #: Bumped by every operator command (arm, takeoff, start, stop, land, return): an action
        #: the loop asked for before the operator acted is stale and is never performed.
        self._epoch = 0
        self._command_lock = asyncio.Lock()
        self._exit = asyncio.Event()
        self._started = asyncio.Event()
        self._owns_recorder = False
        self._camera_error: str | None = None
        # Link security (companion.vehicle.relay): events seen, the last one, when hold was asked.
        self._security_seen = 0
        self._security_event: dict[str, Any] | None = None
        self._security_hold_s = -math.inf
        self.exit_signal: int | None = None

    # --- lifecycle -----------------------------------------------------------------------------

    def request_exit(self) -> None:
        """Ask the service to shut down (what SIGTERM does)."""
        self._exit.set()

    async def wait_started(self) -> None:
        await self._started.wait()

    async def serve(self, *, install_signal_handlers: bool = True) -> None:
        """Run all three phases. Startup errors propagate (and nothing was armed)."""
        with self._capture_signals() if install_signal_handlers else contextlib.nullcontext():
            try:
                await self.startup()
                await self.main_loop()
            finally:
                await self.shutdown()

    @contextlib.contextmanager
    def _capture_signals(self) -> Iterator[None]:
        if threading.current_thread() is not threading.main_thread():
            yield
            return
        loop = asyncio.get_running_loop()

        def handle(sig: int, _frame: object) -> None:
            self.exit_signal = sig
            loop.call_soon_threadsafe(self._exit.set)

        original = {sig: signal.signal(sig, handle) for sig in HANDLED_SIGNALS}
        try:
            yield
        finally:
            for sig, handler in original.items():
                signal.signal(sig, handler)

    async def startup(self) -> None:
        self.phase = Phase.STARTING
        cfg = self.config
        from companion import sections

        if self._evidence is None:
            self._evidence = sections.build_evidence(cfg.evidence)
        if self._controller is None:
            self._controller = sections.build_controller(cfg.controller)
        if self._recorder is None:
            self._recorder = self._open_recorder()
        if self._link is None:
            from companion.vehicle import open_link

            self._link = open_link(cfg.link)
        if self._camera is None:
            self._camera = sections.build_camera(cfg.camera)
        self.loop = ControlLoop(
            cfg,
            link=self._link,
            evidence=self._evidence,
            controller=self._controller,
            latest_frame=lambda: self._frame,
            request_action=self._request_action,
            recorder=self._recorder,
            on_tick=self._on_tick,
            clock=self._clock,
        )
        if self._socket_enabled:  # first: cheap, and a second service on the same socket fails
            self._server = ControlServer.from_config(cfg.control_socket, self._handle_command)
            await self._server.start()
        await self._link.connect()
        if getattr(self._link, "zero_velocity_threadsafe", None) is None:
            log.warning("the vehicle link cannot zero the setpoint from a thread; the setpoint "
                        "watchdog is off (only systemd's watchdog guards a hung loop)")
        self.loop.watchdog.start()
        await self._camera.open()
        self.phase = Phase.RUNNING
        self._started.set()
        self._notifier.ready("connected; idle")
        log.info("service running (link %s)", cfg.link.address)

    def _open_recorder(self) -> Recorder:
        cfg = self.config.recorder
        if not cfg.enabled:
            return NullRecorder()
        from companion.recorder import FlightRecorder, channels
        from companion.recorder.channels import config_message

        stamp = datetime.now(UTC).strftime("%Y%m%dT%H%M%S%fZ")
        self.log_path = Path(cfg.directory) / f"flight-{stamp}"
        recorder = FlightRecorder.open(self.log_path, cfg)
        dumped = self.config.model_dump(mode="json")
        recorder.log(channels.CONFIG, self._clock(), config_message(dumped))
        self._owns_recorder = True
        return recorder

    async def main_loop(self) -> None:
        assert self.loop is not None
        async with asyncio.TaskGroup() as group:
            tasks = [
                group.create_task(self.loop.run(), name="control-loop"),
                group.create_task(self._camera_task(), name="camera"),
                group.create_task(self._action_task(), name="actions"),
                group.create_task(self._health_task(), name="health"),
            ]
            exit_wait = group.create_task(self._exit.wait(), name="exit")
            await exit_wait
            for task in tasks:
                task.cancel()

    async def shutdown(self) -> None:
        """Zero velocity, leave offboard (hold), close socket and camera, flush log, close link.

        The closing phases run even if the vehicle phase is cancelled or fails (a second Ctrl-C,
        a cancelled ``companion demo``): the log is always closed and the link always released.
        """
        if self.phase in (Phase.STOPPING, Phase.STOPPED):
            return
        was_running = self.phase is Phase.RUNNING
        self.phase = Phase.STOPPING
        self._notifier.stopping()
        timeout_s = self.config.link.command_timeout_s
        loop, link = self.loop, self._link
        try:
            if was_running and loop is not None and link is not None:
                commanding = loop.mode is not LoopMode.IDLE
                loop.disengage(self._clock(), "shutdown")
                if commanding:
                    with contextlib.suppress(VehicleError, TimeoutError):
                        async with asyncio.timeout(timeout_s):
                            await self._send_zero(link)
                    with contextlib.suppress(VehicleError, TimeoutError):
                        async with asyncio.timeout(timeout_s):
                            await link.hold()
                    self._log_event("shutdown_hold")
        finally:
            await self._close_all(link)

    async def _close_all(self, link: VehicleLink | None) -> None:
        try:
            if self._server is not None:
                with contextlib.suppress(Exception):
                    await self._server.close()
            if self._camera is not None:
                with contextlib.suppress(Exception):
                    await self._camera.close()
        finally:
            if self.loop is not None:
                self.loop.watchdog.stop()
            if self._recorder is not None and self._owns_recorder:
                with contextlib.suppress(Exception):
                    self._recorder.close()  # type: ignore[attr-defined]
            try:
                if link is not None:
                    with contextlib.suppress(VehicleError, TimeoutError):
                        await link.close()
            finally:
                self._notifier.close()
                self.phase = Phase.STOPPED
                log.info("service stopped")

    # --- tasks -------------------------------------------------------------------------------

    def _request_action(self, action: Action) -> None:
        try:
            self._actions.put_nowait((action, self._epoch))
        except asyncio.QueueFull:  # the runner is stuck on the link: a repeat adds nothing
            self._log_event(f"action_{action.value}_dropped", why="action queue full")

    def _operator_acts(self) -> None:
        """An operator command arrived: actions the loop asked for before it are stale."""
        self._epoch += 1

    def _on_tick(self, healthy: bool) -> None:
        if healthy:
            self._notifier.watchdog()

    def _log_event(self, name: str, **fields: Any) -> None:
        if self._recorder is not None:
            self._recorder.log(channels.DECISION, self._clock(), {"event": name, **fields})

    async def _camera_task(self) -> None:
        assert self._camera is not None
        backoff_s = 0.2
        while True:
            try:
                self._frame = await self._camera.recv()
                self._camera_error = None
                backoff_s = 0.2
            except EndOfStream:
                self._camera_error = "end of stream"
                self._log_event("camera_end_of_stream")
                return
            except CameraStalledError as exc:
                # The source reconnects itself; we wait with a bounded back-off. The loop's
                # freshness deadline meanwhile makes the vehicle stop and hold.
                self._camera_error = str(exc)
                self._log_event("camera_stalled", error=str(exc))
                await asyncio.sleep(backoff_s)
                backoff_s = min(backoff_s * 2.0, 5.0)

    async def _action_task(self) -> None:
        assert self._link is not None and self.loop is not None
        while True:
            action, epoch = await self._actions.get()
            # Judged under the command lock: an operator command running now (start, stop, land)
            # finishes first, and an action asked for before it is dropped, never performed late.
            async with self._command_lock:
                if epoch != self._epoch:
                    self._log_event(f"action_{action.value}_skipped", why="operator acted since")
                    continue
                tel = self._link.telemetry()
                allowed = _ACTION_ALLOWED_FROM[action]
                skip = None
                if not self.loop.mode_watch.known(tel, self._clock()):
                    # Link down, or back without a heartbeat since: the autopilot's own failsafe
                    # acts, and a command sent now (or retransmitted by MAVSDK once the link is
                    # back) could override it.
                    skip = "link down or flight mode not known since the telemetry gap"
                elif tel.flight_mode not in allowed:
                    # Someone else (pilot, ground station, failsafe) flies now: they win.
                    skip = f"vehicle in {tel.flight_mode.value}"
                if skip is not None:
                    # Not commanding any more: end what MAVSDK keeps re-sending, without a
                    # mode command, so nothing of ours reaches the vehicle (now or on return).
                    if self.loop.mode is LoopMode.IDLE:
                        await self._end_stream()
                    self._log_event(f"action_{action.value}_skipped", why=skip)
                    self.loop.action_outcome(action, performed=False)
                    continue
                operation = {
                    Action.HOLD: self._link.hold,
                    Action.LAND: self._link.land,
                    Action.RETURN: self._link.return_to_launch,
                }[action]
                try:
                    async with asyncio.timeout(self.config.link.command_timeout_s):
                        await operation()
                    self._log_event(f"action_{action.value}_done")
                    self.loop.action_outcome(action, performed=True)
                except (VehicleError, TimeoutError) as exc:
                    self._log_event(f"action_{action.value}_failed", error=str(exc))
                    log.error("%s failed: %s", action.value, exc)
                    self.loop.action_outcome(action, performed=False)

    async def _end_stream(self) -> None:
        """End the setpoint stream locally (``stop_setpoints``); never ends the action runner."""
        assert self._link is not None and self.loop is not None
        self.loop.watchdog.disarm()  # (else its zero would start a new stream later)
        try:
            await self._link.stop_setpoints()
        except Exception as exc:  # a native failure (plugin create/destroy): log, carry on
            self._log_event("stop_setpoints_failed", error=str(exc))
            log.error("could not end the setpoint stream: %s", exc)
            return
        timeout_s = stream_loss_timeout_s(self._link.telemetry().autopilot, self.config.link.audit)
        self.loop.mode_watch.stream_ended(self._clock(), timeout_s)

    async def _health_task(self) -> None:
        assert self._link is not None and self.loop is not None
        while True:
            tel = self._link.telemetry()
            now = self._clock()
            self._check_link_security(now, self._link, self.loop)
            self._log_event_tel(now)
            s = self.loop.status
            self._notifier.status(
                f"link={'up' if tel.connected else 'down'} mode={tel.flight_mode.value} "
                f"loop={s.mode.value} behaviour={s.behaviour.value}"
            )
            await asyncio.sleep(0.2)

    def _check_link_security(self, now: float, link: VehicleLink, loop: ControlLoop) -> None:
        """Another source claimed the autopilot's system id (the relay dropped it): stop
        commanding, hold the vehicle if it flies offboard, refuse ``start`` from now on."""
        security = getattr(link, "link_security", None)
        status = security() if security is not None else None
        if status is None or status.security_events <= self._security_seen:
            return
        self._security_seen = status.security_events
        event = status.last_event.as_dict() if status.last_event is not None else {}
        if self._security_event is None:
            log.error("security event on the autopilot link: %s: %s. %s", event.get("kind"),
                      event.get("detail"), event.get("advice"))
        self._security_event = {**event, "count": status.security_events}
        self._log_event("security_event", **self._security_event)
        if loop.mode is not LoopMode.IDLE:
            loop.disengage(now, "security_event")
            zero = getattr(link, "zero_velocity_threadsafe", None)
            if zero is not None:  # what MAVSDK re-sends until the hold: zero
                zero()
                loop.watchdog.sent(VelocityCommand.zero(), None)
        if link.telemetry().flight_mode is FlightMode.OFFBOARD and (
            now - self._security_hold_s > 2.0
        ):
            self._security_hold_s = now
            self._request_action(Action.HOLD)

    def _log_event_tel(self, now: float) -> None:
        assert self._link is not None
        if self._recorder is None:
            return
        tel = self._link.telemetry()
        down = -tel.relative_altitude_m
        self._recorder.log(
            channels.TELEMETRY,
            now,
            {
                **telemetry_message(
                    (tel.north_m, tel.east_m, down), tel.velocity_ned_m_s, tel.yaw_deg,
                    tel.flight_mode.value, tel.armed,
                ),
                "connected": tel.connected,
                "in_air": tel.in_air,
                "battery_remaining": _finite(tel.battery_remaining),
            },
        )

    # --- commands (in process, or over the control socket) -------------------------------------

    @contextlib.asynccontextmanager
    async def _deadline(self, operation: str, seconds: float) -> AsyncIterator[None]:
        try:
            async with asyncio.timeout(seconds):
                yield
        except TimeoutError:
            raise VehicleTimeoutError(operation, f"no answer within {seconds:g} s") from None

    def _require_running(self, what: str) -> tuple[VehicleLink, ControlLoop]:
        if self.phase is not Phase.RUNNING or self._link is None or self.loop is None:
            raise SafetyError(f"{what}: the service is {self.phase.value}, not running")
        return self._link, self.loop

    async def arm(self) -> dict[str, Any]:
        """Wait for health, audit the failsafe parameters, arm. SafetyError if the audit fails."""
        link, loop = self._require_running("arm")
        cfg = self.config.link
        async with self._command_lock:
            self._operator_acts()
            tel = link.telemetry()
            if tel.armed:
                return {"armed": True, "note": "already armed"}
            async with self._deadline("wait_healthy", cfg.health_timeout_s + 1.0):
                await link.wait_healthy()
            autopilot = link.telemetry().autopilot
            if cfg.audit.enabled:
                params = await link.read_params(audit_params(autopilot))
                check_failsafes(autopilot, params, cfg.audit, self.config.safety.geofence_radius_m)
            loop.cancel_escalation(self._clock())
            async with self._deadline("arm", cfg.arm_timeout_s + 1.0):
                await link.arm()
            self._log_event("armed", autopilot=autopilot.value)
            return {"armed": True, "autopilot": autopilot.value}

    async def takeoff(self, altitude_m: float | None = None) -> dict[str, Any]:
        link, loop = self._require_running("takeoff")
        safety = self.config.safety
        altitude_m = self.config.link.takeoff_altitude_m if altitude_m is None else altitude_m
        if not safety.altitude_floor_m < altitude_m < safety.altitude_ceiling_m:
            raise SafetyError(
                f"takeoff: altitude {altitude_m:g} m; allowed: between safety.altitude_floor_m "
                f"({safety.altitude_floor_m:g}) and safety.altitude_ceiling_m "
                f"({safety.altitude_ceiling_m:g})"
            )
        async with self._command_lock:
            self._operator_acts()
            if not link.telemetry().armed:
                raise SafetyError("takeoff: the vehicle is not armed (run `companion arm` first)")
            loop.cancel_escalation(self._clock())
            async with self._deadline("takeoff", self.config.link.takeoff_timeout_s + 1.0):
                await link.takeoff(altitude_m)
            self._log_event("takeoff", altitude_m=altitude_m)
            return {"altitude_m": altitude_m}

    async def start(self) -> dict[str, Any]:
        """Pre-stream setpoints, switch to offboard/guided, and start commanding."""
        link, loop = self._require_running("start")
        cfg = self.config
        async with self._command_lock:
            self._operator_acts()
            tel = link.telemetry()
            now = self._clock()
            if not tel.armed or not tel.in_air:
                raise SafetyError("start: the vehicle must be armed and airborne (take off first)")
            if self._security_event is not None:
                raise SafetyError(
                    "start: refused after a security event on the autopilot link "
                    f"({self._security_event.get('detail', '?')}); land or return. "
                    + str(self._security_event.get("advice") or "Find the sender before flying "
                          "again (restart the service to clear)")
                )
            if loop.mode is LoopMode.ACTIVE and loop.guard.may_command:
                return {"mode": "active", "note": "already started"}
            frame = self._frame
            if frame is None or not age_within(now - frame.t_capture_s, cfg.freshness.deadline_s):
                age = "no frame yet" if frame is None else f"{now - frame.t_capture_s:.2f} s old"
                raise SafetyError(
                    f"start: the camera is not delivering fresh frames ({age}; "
                    f"freshness.deadline_s = {cfg.freshness.deadline_s:g})"
                    + (f"; camera: {self._camera_error}" if self._camera_error else "")
                )
            if not age_within(tel.position_age_s(now), cfg.freshness.telemetry_deadline_s):
                raise SafetyError("start: telemetry is stale; check the link")
            loop.cancel_escalation(now)
            loop.begin_prestream(now)
            try:
                async with self._deadline("prestream", cfg.link.command_timeout_s):
                    while loop.prestream_since_s is None:
                        await loop.changed.wait()
                streamed_s = self._clock() - loop.prestream_since_s
                await asyncio.sleep(max(0.0, cfg.link.offboard_prestream_s - streamed_s))
                async with self._deadline("offboard.start", cfg.link.command_timeout_s + 1.0):
                    await link.start_offboard()
            except BaseException:
                loop.disengage(self._clock(), "start_failed")
                raise
            loop.engage(self._clock())
            deadline = cfg.link.mode_confirm_timeout_s + 2.0 / cfg.loop.setpoint_rate_hz
            try:
                async with asyncio.timeout(deadline):
                    while loop.guard.state is GuardState.AWAITING_MODE:
                        await loop.changed.wait()
            except TimeoutError:
                pass
            if loop.guard.state is not GuardState.ENGAGED:
                loop.disengage(self._clock(), "start_failed")
                raise VehicleRejectedError(
                    "start",
                    f"the heartbeat never showed OFFBOARD/GUIDED within "
                    f"{cfg.link.mode_confirm_timeout_s:g} s (mode: "
                    f"{link.telemetry().flight_mode.value})",
                )
            self._log_event("started")
            return {"mode": "active"}

    async def stop(self) -> dict[str, Any]:
        """Stop commanding, zero velocity, hold."""
        link, loop = self._require_running("stop")
        async with self._command_lock:
            self._operator_acts()
            commanding = loop.mode is not LoopMode.IDLE
            loop.disengage(self._clock(), "stop")
            loop.cancel_escalation(self._clock())
            if commanding:
                async with self._deadline("stop", self.config.link.command_timeout_s + 1.0):
                    await self._send_zero(link)
                    await link.hold()
            return {"mode": "idle", "held": commanding}

    async def _send_zero(self, link: VehicleLink) -> None:
        await link.set_velocity_body(VelocityCommand.zero())
        if self.loop is not None:  # the last setpoint is zero: nothing for the watchdog to bound
            self.loop.watchdog.sent(VelocityCommand.zero(), None)

    async def _zero_if(self, commanding: bool) -> None:
        """Zero velocity before leaving offboard, so MAVSDK's re-sent setpoint is harmless even if
        the mode change that follows is refused or lost."""
        if commanding and self._link is not None:
            with contextlib.suppress(VehicleError):
                await self._send_zero(self._link)

    async def land(self) -> dict[str, Any]:
        link, loop = self._require_running("land")
        async with self._command_lock:
            self._operator_acts()
            commanding = loop.mode is not LoopMode.IDLE
            loop.disengage(self._clock(), "land")
            loop.cancel_escalation(self._clock())
            async with self._deadline("land", self.config.link.command_timeout_s + 1.0):
                await self._zero_if(commanding)
                await link.land()
            return {"landing": True}

    async def return_to_launch(self) -> dict[str, Any]:
        link, loop = self._require_running("return")
        async with self._command_lock:
            self._operator_acts()
            commanding = loop.mode is not LoopMode.IDLE
            loop.disengage(self._clock(), "return")
            loop.cancel_escalation(self._clock())
            async with self._deadline("return", self.config.link.command_timeout_s + 1.0):
                await self._zero_if(commanding)
                await link.return_to_launch()
            return {"returning": True}

    async def wait_for_event(
        self, name: str, timeout_s: float, since_s: float = -math.inf
    ) -> LoopEvent:
        """The first loop event called ``name`` at or after ``since_s`` (wall time), waiting up to
        ``timeout_s``; raises ``TimeoutError``. E.g. ``await svc.wait_for_event("target_reached",
        60)``; ``svc.loop.events`` holds the recent ones."""
        _link, loop = self._require_running("wait_for_event")
        async with asyncio.timeout(timeout_s):
            while True:
                for event in loop.events:
                    if event.name == name and event.t_s >= since_s:
                        return event
                await loop.event_added.wait()

    def status(self) -> dict[str, Any]:
        """A JSON-friendly snapshot: link, mode, armed, altitude, frame age, loop latency, ..."""
        tel = self._link.telemetry() if self._link is not None else None
        s = self.loop.status if self.loop is not None else None
        out: dict[str, Any] = {"phase": self.phase.value, "log_path": str(self.log_path or "")}
        out["recorder"] = recorder_status(self._recorder)  # a writer stopped by ENOSPC shows here
        if tel is not None:
            out["link"] = {
                "connected": tel.connected,
                "autopilot": tel.autopilot.value,
                "flight_mode": tel.flight_mode.value,
                "armed": tel.armed,
                "in_air": tel.in_air,
                "relative_altitude_m": _finite(tel.relative_altitude_m),
                "north_m": _finite(tel.north_m),
                "east_m": _finite(tel.east_m),
                "yaw_deg": _finite(tel.yaw_deg),
                "battery_remaining": _finite(tel.battery_remaining),
            }
        security = getattr(self._link, "link_security", None)
        relay = security() if security is not None else None
        if relay is not None:
            out["link_security"] = {**relay.as_dict(), "event": self._security_event}
        if s is not None and self.loop is not None:
            cmd = dataclasses.asdict(s.command)
            out["loop"] = {
                "mode": s.mode.value,
                "guard": s.guard.value,
                "escalation": s.escalation.name.lower(),
                "stale_reason": s.stale_reason,
                "behaviour": s.behaviour.value,
                "frame_seq": s.frame_seq,
                "frame_age_s": _finite(s.frame_age_s),
                "telemetry_age_s": _finite(s.telemetry_age_s),
                "loop_latency_ms": s.loop_latency_s * 1e3,
                "capture_to_setpoint_ms": _finite(s.capture_to_setpoint_s * 1e3),
                "phase": s.phase.value,
                "eigenvalue": _finite(s.eigenvalue_real),
                "direction_body": list(s.direction_body) if s.direction_body else None,
                "target_share": s.target_share,
                "command": cmd,
                "limits": list(s.limits),
                "corrupt_frames": s.corrupt_frames,
                "frames_processed": s.frames_processed,
                "setpoints_sent": s.setpoints_sent,
                "targets_reached": s.targets_reached,
                "overrun_ticks": s.overrun_ticks,
                "last_event": s.last_event,
                "latency_ms": self.loop.latency_stats_ms(),
                "camera_error": self._camera_error,
            }
        out["dry_run"] = bool(getattr(self._link, "dry_run", False))  # nothing is sent
        return out

    async def _handle_command(self, cmd: str, args: dict[str, Any]) -> dict[str, Any]:
        if cmd == "status":
            return self.status()
        if cmd == "takeoff":
            altitude = args.get("altitude_m")
            return await self.takeoff(None if altitude is None else float(altitude))
        handlers = {
            "arm": self.arm,
            "start": self.start,
            "stop": self.stop,
            "land": self.land,
            "return": self.return_to_launch,
        }
        return await handlers[cmd]()


@contextlib.asynccontextmanager
async def run_service(config: ServiceConfig, **components: Any) -> AsyncIterator[CompanionService]:
    """Run the service in this event loop for the ``async with`` block (as uvicorn's run_server).

    Startup errors propagate from the ``async with``; leaving the block shuts down (zero velocity,
    hold, flush, close). Keyword arguments inject components (``link=``, ``camera=``, ...).
    """
    svc = CompanionService(config, **components)
    serving = asyncio.create_task(svc.serve(install_signal_handlers=False), name="service")
    started = asyncio.create_task(svc.wait_started())
    await asyncio.wait({serving, started}, return_when=asyncio.FIRST_COMPLETED)
    if serving.done():
        started.cancel()
        serving.result()  # raises the startup error
        raise CompanionError("the service stopped during startup")
    try:
        yield svc
    finally:
        svc.request_exit()
        await serving


async def serve_config(config: ServiceConfig) -> CompanionService:
    """What ``companion run`` does: the whole service with signal handling and systemd notify."""
    svc = CompanionService(config, notifier=SystemdNotifier.from_environment())
    await svc.serve(install_signal_handlers=True)
    return svc
