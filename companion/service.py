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
from companion.flight import (
    Action,
    Command,
    Flight,
    GuardState,
    LoopEvent,
    LoopMode,
    Verdict,
    stream_loss_timeout_s,
)
from companion.loop import ControlLoop, NullRecorder, Recorder
from companion.recorder import channels
from companion.recorder.channels import telemetry_message
from companion.safety import age_within, audit_params, check_failsafes
from companion.sdnotify import SystemdNotifier
from companion.sections import CameraSource, Controller, EvidenceStage
from companion.types import Frame, VelocityCommand
from companion.vehicle.base import FlightMode, TelemetrySnapshot, VehicleLink

log = logging.getLogger(__name__)

HANDLED_SIGNALS = (signal.SIGINT, signal.SIGTERM)


class Phase(enum.Enum):
    CREATED = "created"
    STARTING = "starting"
    RUNNING = "running"
    STOPPING = "stopping"
    STOPPED = "stopped"


def _finite(value: float) -> float | None:
    return value if math.isfinite(value) else None


@dataclasses.dataclass(frozen=True, slots=True)
class _Running:
    """The parts a running service flies with (built in startup)."""

    link: VehicleLink
    camera: CameraSource
    flight: Flight
    loop: ControlLoop


class CompanionService:
    """The service; components are built from ``config`` unless injected (tests inject fakes).

    It wires the parts and owns their lifetimes; what may be done when is the flight state
    machine's (:class:`companion.flight.Flight`, ``self.flight``), which every operator command
    and every automatic action asks first.
    """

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
        self.flight: Flight | None = None
        self.loop: ControlLoop | None = None
        self._run: _Running | None = None
        self.log_path: Path | None = None
        self._server: ControlServer | None = None
        self._frame: Frame | None = None
        # Slow actions the flight asks for, each tagged with the operator epoch it was asked in.
        self._actions: asyncio.Queue[tuple[Action, int]] = asyncio.Queue(maxsize=64)
        self._command_lock = asyncio.Lock()
        self._exit = asyncio.Event()
        self._started = asyncio.Event()
        self._owns_recorder = False
        self._camera_error: str | None = None
        self.security_reason: str | None = None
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
        self.flight = Flight(cfg, request_action=self._request_action, recorder=self._recorder)
        self.loop = ControlLoop(
            cfg,
            link=self._link,
            evidence=self._evidence,
            controller=self._controller,
            latest_frame=lambda: self._frame,
            flight=self.flight,
            recorder=self._recorder,
            on_tick=self._on_tick,
            clock=self._clock,
        )
        if self._socket_enabled:  # first: cheap, and a second service on the same socket fails
            self._server = ControlServer(
                cfg.control_socket.path, self._handle_command, cfg.control_socket.mode
            )
            await self._server.start()
        await self._link.connect()
        if getattr(self._link, "zero_velocity_threadsafe", None) is None:
            log.warning("the vehicle link cannot zero the setpoint from a thread; the setpoint "
                        "watchdog is off (only systemd's watchdog guards a hung loop)")
        self.loop.watchdog.start()
        await self._camera.open()
        self._run = _Running(self._link, self._camera, self.flight, self.loop)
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
        run = self._running("main_loop")
        async with asyncio.TaskGroup() as group:
            tasks = [
                group.create_task(run.loop.run(), name="control-loop"),
                group.create_task(self._camera_task(run.camera), name="camera"),
                group.create_task(self._action_task(run), name="actions"),
                group.create_task(self._health_task(run), name="health"),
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
        run = self._run if self.phase is Phase.RUNNING else None
        self.phase = Phase.STOPPING
        self._notifier.stopping()
        timeout_s = self.config.link.command_timeout_s
        try:
            if run is not None:
                commanding = run.flight.mode is not LoopMode.IDLE
                run.flight.disengage(self._clock(), "shutdown")
                if commanding:
                    with contextlib.suppress(VehicleError, TimeoutError):
                        async with asyncio.timeout(timeout_s):
                            await self._send_zero(run)
                    with contextlib.suppress(VehicleError, TimeoutError):
                        async with asyncio.timeout(timeout_s):
                            await run.link.hold()
                    self._log_event("shutdown_hold")
        finally:
            await self._close_all(self._link)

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
                    self._recorder.close()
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
        epoch = self.flight.epoch if self.flight is not None else 0
        try:
            self._actions.put_nowait((action, epoch))
        except asyncio.QueueFull:  # the runner is stuck on the link: a repeat adds nothing
            self._log_event(f"action_{action.value}_dropped", why="action queue full")

    def _on_tick(self, healthy: bool) -> None:
        if healthy:
            self._notifier.watchdog()

    def _log_event(self, name: str, **fields: Any) -> None:
        if self._recorder is not None:
            self._recorder.log(channels.DECISION, self._clock(), {"event": name, **fields})

    async def _camera_task(self, camera: CameraSource) -> None:
        backoff_s = 0.2
        while True:
            try:
                self._frame = await camera.recv()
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

    async def _action_task(self, run: _Running) -> None:
        """Performs the slow actions the flight state machine asks for, when it still allows."""
        link, flight = run.link, run.flight
        operations = {
            Action.HOLD: link.hold,
            Action.LAND: link.land,
            Action.RETURN: link.return_to_launch,
            Action.SECURITY_HOLD: lambda: self._zero_and_hold(run),
        }
        while True:
            action, epoch = await self._actions.get()
            # Judged under the command lock: an operator command running now (start, stop, land)
            # finishes first, and an action asked for before it is dropped, never performed late.
            async with self._command_lock:
                verdict = flight.judge_action(action, epoch, link.telemetry(), self._clock())
                if not verdict.allowed:
                    # Not commanding any more: end what MAVSDK keeps re-sending, without a
                    # mode command, so nothing of ours reaches the vehicle (now or on return).
                    # (Not for a stale action: the operator's command decided the stream.)
                    if epoch == flight.epoch and flight.mode is LoopMode.IDLE:
                        await self._end_stream(run)
                    self._log_event(f"action_{action.value}_skipped", why=verdict.reason)
                    flight.action_outcome(action, performed=False)
                    continue
                flight.asked(_ASKS.get(action))
                try:
                    async with asyncio.timeout(self.config.link.command_timeout_s):
                        await operations[action]()
                    self._log_event(f"action_{action.value}_done")
                    flight.action_outcome(action, performed=True)
                except (VehicleError, TimeoutError) as exc:
                    self._log_event(f"action_{action.value}_failed", error=str(exc))
                    log.error("%s failed: %s", action.value, exc)
                    flight.action_outcome(action, performed=False)

    async def _end_stream(self, run: _Running) -> None:
        """End the setpoint stream locally (``stop_setpoints``); never ends the action runner."""
        run.loop.watchdog.disarm()  # (else its zero would start a new stream later)
        try:
            await run.link.stop_setpoints()
        except Exception as exc:  # a native failure (plugin create/destroy): log, carry on
            self._log_event("stop_setpoints_failed", error=str(exc))
            log.error("could not end the setpoint stream: %s", exc)
            return
        timeout_s = stream_loss_timeout_s(run.link.telemetry().autopilot, self.config.link.audit)
        run.flight.mode_watch.stream_ended(self._clock(), timeout_s)

    async def _health_task(self, run: _Running) -> None:
        while True:
            tel = run.link.telemetry()
            self._log_telemetry(tel, self._clock())
            s = run.loop.status
            self._notifier.status(
                f"link={'up' if tel.connected else 'down'} mode={tel.flight_mode.value} "
                f"state={s.state.value} behaviour={s.behaviour.value}"
            )
            await asyncio.sleep(0.2)

    def _log_telemetry(self, tel: TelemetrySnapshot, now: float) -> None:
        if self._recorder is None:
            return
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

    def _running(self, what: str) -> _Running:
        if self.phase is not Phase.RUNNING or self._run is None:
            raise SafetyError(f"{what}: the service is {self.phase.value}, not running")
        return self._run

    def _ask(self, run: _Running, command: Command) -> Verdict:
        """An operator command arrived: older actions are stale; may it act? (SafetyError: no.)"""
        run.flight.operator_acts()
        verdict = run.flight.may(command, run.link.telemetry(), self._clock())
        verdict.check(command.value)
        return verdict

    async def arm(self) -> dict[str, Any]:
        """Wait for health, audit the failsafe parameters, arm. SafetyError if the audit fails."""
        run = self._running("arm")
        link, cfg = run.link, self.config.link
        async with self._command_lock:
            verdict = self._ask(run, Command.ARM)
            if verdict.note is not None:
                return {"armed": True, "note": verdict.note}
            async with self._deadline("wait_healthy", cfg.health_timeout_s + 1.0):
                await link.wait_healthy()
            autopilot = link.telemetry().autopilot
            if cfg.audit.enabled:
                params = await link.read_params(audit_params(autopilot))
                check_failsafes(autopilot, params, cfg.audit, self.config.safety.geofence_radius_m)
            run.flight.cancel_escalation(self._clock())
            async with self._deadline("arm", cfg.arm_timeout_s + 1.0):
                await link.arm()
            self._log_event("armed", autopilot=autopilot.value)
            return {"armed": True, "autopilot": autopilot.value}

    async def takeoff(self, altitude_m: float | None = None) -> dict[str, Any]:
        """Take off to ``altitude_m`` (within the altitude limits); only armed on the ground."""
        run = self._running("takeoff")
        altitude_m = self.config.link.takeoff_altitude_m if altitude_m is None else altitude_m
        run.flight.check_altitude("takeoff", altitude_m)
        async with self._command_lock:
            self._ask(run, Command.TAKEOFF)
            run.flight.cancel_escalation(self._clock())
            async with self._deadline("takeoff", self.config.link.takeoff_timeout_s + 1.0):
                await run.link.takeoff(altitude_m)
            self._log_event("takeoff", altitude_m=altitude_m)
            return {"altitude_m": altitude_m}

    async def start(self) -> dict[str, Any]:
        """Pre-stream setpoints, switch to offboard/guided, and start commanding."""
        run = self._running("start")
        link, flight, loop = run.link, run.flight, run.loop
        cfg = self.config
        async with self._command_lock:
            verdict = self._ask(run, Command.START)
            if verdict.note is not None:
                return {"mode": "active", "note": verdict.note}
            tel = link.telemetry()
            now = self._clock()
            frame = self._frame
            if frame is None or not age_within(now - frame.t_capture_s, cfg.freshness.deadline_s):
                age = "no frame yet" if frame is None else f"{now - frame.t_capture_s:.2f} s old"
                raise SafetyError(
                    f"start: the camera is not delivering fresh frames ({age}; "
                    f"freshness.deadline_s = {cfg.freshness.deadline_s:g})"
                    + (f"; camera: {self._camera_error}" if self._camera_error else "")
                    + "; check the camera (`companion status` shows its error), then start"
                )
            if not age_within(tel.position_age_s(now), cfg.freshness.telemetry_deadline_s):
                raise SafetyError("start: telemetry is stale; check the link "
                                  "(`companion status`), then start")
            flight.cancel_escalation(now)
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
                flight.disengage(self._clock(), "start_failed")
                raise
            flight.engage(self._clock())
            deadline = cfg.link.mode_confirm_timeout_s + 2.0 / cfg.loop.setpoint_rate_hz
            with contextlib.suppress(TimeoutError):
                async with asyncio.timeout(deadline):
                    while flight.guard.state is GuardState.AWAITING_MODE:
                        await loop.changed.wait()
            if flight.guard.state is not GuardState.ENGAGED:
                flight.disengage(self._clock(), "start_failed")
                raise VehicleRejectedError(
                    "start",
                    f"the heartbeat never showed OFFBOARD/GUIDED within "
                    f"{cfg.link.mode_confirm_timeout_s:g} s (mode: "
                    f"{link.telemetry().flight_mode.value}); check the autopilot's messages "
                    "(`companion status`), then start again",
                )
            self._log_event("started")
            return {"mode": "active"}

    async def stop(self) -> dict[str, Any]:
        """Stop commanding, zero velocity, hold (also a vehicle left in offboard by the service:
        nobody streams to it any more)."""
        run = self._running("stop")
        async with self._command_lock:
            verdict = self._ask(run, Command.STOP)
            commanding = run.flight.mode is not LoopMode.IDLE
            run.flight.disengage(self._clock(), "stop")
            run.flight.cancel_escalation(self._clock())
            tel = run.link.telemetry()
            left_in_offboard = (
                not commanding and tel.in_air and tel.flight_mode is FlightMode.OFFBOARD
                and run.flight.mode_watch.known(tel, self._clock())
            )
            if commanding or left_in_offboard:
                async with self._deadline("stop", self.config.link.command_timeout_s + 1.0):
                    await self._zero_and_hold(run)
                return {"mode": "idle", "held": True}
            return {"mode": "idle", "held": False, "note": verdict.note}

    async def _send_zero(self, run: _Running) -> None:
        await run.link.set_velocity_body(VelocityCommand.zero())
        run.loop.watchdog.sent(VelocityCommand.zero(), None)  # the last setpoint is zero

    async def _zero_and_hold(self, run: _Running) -> None:
        await self._send_zero(run)
        await run.link.hold()

    async def _zero_if(self, run: _Running, commanding: bool) -> None:
        """Zero velocity before leaving offboard, so MAVSDK's re-sent setpoint is harmless even if
        the mode change that follows is refused or lost."""
        if commanding:
            with contextlib.suppress(VehicleError):
                await self._send_zero(run)

    async def land(self) -> dict[str, Any]:
        return await self._leave(Command.LAND, FlightMode.LAND, "landing")

    async def return_to_launch(self) -> dict[str, Any]:
        return await self._leave(Command.RETURN, FlightMode.RETURN_TO_LAUNCH, "returning")

    async def _leave(self, command: Command, mode: FlightMode, key: str) -> dict[str, Any]:
        """The operator's land / return: stop commanding, zero the setpoint, change the mode."""
        run = self._running(command.value)
        async with self._command_lock:
            self._ask(run, command)
            commanding = run.flight.mode is not LoopMode.IDLE
            run.flight.disengage(self._clock(), command.value)
            run.flight.cancel_escalation(self._clock())
            run.flight.asked(mode)
            operation = run.link.land if command is Command.LAND else run.link.return_to_launch
            async with self._deadline(command.value, self.config.link.command_timeout_s + 1.0):
                await self._zero_if(run, commanding)
                await operation()
            return {key: True}

    def security_event(self, reason: str) -> None:
        """A security event (e.g. a spoofed autopilot source): stop commanding and hold the
        vehicle (when the flight state machine allows it), logged and shown in ``status``."""
        run = self._running("security_event")
        self.security_reason = reason
        now = self._clock()
        run.flight.emit(now, "security_event", reason=reason)
        run.flight.disengage(now, "security_hold")
        run.flight.cancel_escalation(now)
        self._request_action(Action.SECURITY_HOLD)

    async def wait_for_event(
        self, name: str, timeout_s: float, since_s: float = -math.inf
    ) -> LoopEvent:
        """The first loop event called ``name`` at or after ``since_s`` (wall time), waiting up to
        ``timeout_s``; raises ``TimeoutError``. E.g. ``await svc.wait_for_event("target_reached",
        60)``; ``svc.loop.events`` holds the recent ones."""
        flight = self._running("wait_for_event").flight
        async with asyncio.timeout(timeout_s):
            while True:
                for event in flight.events:
                    if event.name == name and event.t_s >= since_s:
                        return event
                await flight.event_added.wait()

    def status(self) -> dict[str, Any]:
        """A JSON-friendly snapshot: link, mode, armed, altitude, frame age, loop latency, ..."""
        out: dict[str, Any] = {"phase": self.phase.value, "log_path": str(self.log_path or "")}
        if self._link is not None:
            out["link"] = _link_status(self._link.telemetry())
        if self.loop is not None:
            out["state"] = self.loop.status.state.value
            out["security"] = self.security_reason
            out["loop"] = {**self.loop.status_json(), "camera_error": self._camera_error}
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


#: The flight mode each automatic action asks the vehicle for (the state machine remembers it).
_ASKS = {Action.LAND: FlightMode.LAND, Action.RETURN: FlightMode.RETURN_TO_LAUNCH}


def _link_status(tel: TelemetrySnapshot) -> dict[str, Any]:
    return {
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
