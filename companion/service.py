"""The companion service: one owner of the vehicle link, with explicit phases.

Phases (as uvicorn's server): **startup** (build the evidence stage and controller, open the
recorder, connect the link with a deadline, open the camera, open the control socket, tell systemd
READY=1), **main loop** (a TaskGroup of: the control loop, frame-triggered with a fixed-rate
keep-alive, the camera reader filling a newest-frame slot, the slow-action runner, the health
task), **shutdown** (triggered by SIGTERM/SIGINT or :meth:`CompanionService.request_exit`): stop
commanding, zero velocity, leave offboard (hold), close the control socket and the camera, flush
and close the flight log, close the MAVSDK connection. The old signal handlers are restored
afterwards.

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
)
from companion.flight import Flight, LoopEvent, LoopMode
from companion.loop import ControlLoop, NullRecorder, Recorder
from companion.operations import Operations, Running
from companion.recorder import channels
from companion.recorder.channels import telemetry_message
from companion.recorder.writer import recorder_status
from companion.sdnotify import SystemdNotifier
from companion.sections import CameraSource, Controller, EvidenceStage
from companion.types import Frame
from companion.vehicle.base import TelemetrySnapshot, VehicleLink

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


class CompanionService:
    """The service; components are built from ``config`` unless injected (tests inject fakes).

    It wires the parts and owns their lifetimes. What may be done when is the flight state
    machine's (``self.flight``, :class:`companion.flight.Flight`); the operator commands and the
    slow actions are :class:`companion.operations.Operations` (``arm``, ``start``, ... below
    delegate to it).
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
        self.ops: Operations | None = None
        self.log_path: Path | None = None
        self._server: ControlServer | None = None
        self._frame: Frame | None = None
        self._exit = asyncio.Event()
        self._started = asyncio.Event()
        self._owns_recorder = False
        self._camera_error: str | None = None
        # Link security (companion.vehicle.relay): events seen, and the last one (for status).
        self._security_seen = 0
        self._security_event: dict[str, Any] | None = None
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
        self.flight = Flight(cfg, recorder=self._recorder)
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
        self.ops = Operations(
            cfg,
            Running(self._link, self._camera, self.flight, self.loop),
            frame=lambda: self._frame,
            camera_error=lambda: self._camera_error,
            log_event=self._log_event,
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
        ops = self._ops("main_loop")
        async with asyncio.TaskGroup() as group:
            tasks = [
                group.create_task(ops.run.loop.run(), name="control-loop"),
                group.create_task(self._camera_task(ops.run), name="camera"),
                group.create_task(ops.run_actions(), name="actions"),
                group.create_task(self._health_task(ops.run), name="health"),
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
        try:
            if was_running and self.ops is not None:
                await self.ops.shutdown_hold(self.config.link.command_timeout_s)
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

    def _on_tick(self, healthy: bool) -> None:
        if healthy:
            self._notifier.watchdog()

    def _log_event(self, name: str, **fields: Any) -> None:
        if self._recorder is not None:
            self._recorder.log(channels.DECISION, self._clock(), {"event": name, **fields})

    async def _camera_task(self, run: Running) -> None:
        backoff_s = 0.2
        while True:
            try:
                self._frame = await run.camera.recv()
                run.loop.frame_arrived()  # processed now, not at the next keep-alive tick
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

    async def _health_task(self, run: Running) -> None:
        while True:
            self._check_link_security(run)
            tel = run.link.telemetry()
            if self._recorder is not None:
                self._recorder.log(channels.TELEMETRY, self._clock(), _telemetry_record(tel))
            s = run.loop.status
            self._notifier.status(
                f"link={'up' if tel.connected else 'down'} mode={tel.flight_mode.value} "
                f"state={s.state.value} behaviour={s.behaviour.value}"
            )
            await asyncio.sleep(0.2)

    def _check_link_security(self, run: Running) -> None:
        """Another source claimed the autopilot's system id (the relay dropped it): a security
        event: stop commanding, hold the vehicle, refuse ``start`` from now on (see
        :meth:`Operations.security_event`)."""
        security = getattr(run.link, "link_security", None)
        status = security() if security is not None else None
        if status is None or status.security_events <= self._security_seen:
            return
        self._security_seen = status.security_events
        event = status.last_event.as_dict() if status.last_event is not None else {}
        first = self._security_event is None
        self._security_event = {**event, "count": status.security_events}
        if not first:
            return
        log.error("security event on the autopilot link: %s: %s. %s", event.get("kind"),
                  event.get("detail"), event.get("advice"))
        zero = getattr(run.link, "zero_velocity_threadsafe", None)
        if zero is not None and run.flight.mode is not LoopMode.IDLE:
            zero()  # what MAVSDK re-sends until the hold: zero, at once
        reason = str(event.get("detail") or event.get("kind") or "security event")
        if event.get("advice"):
            reason += f". {event['advice']}"
        self._ops("security_event").security_event(reason)

    # --- commands (in process, or over the control socket) -------------------------------------

    def _ops(self, what: str) -> Operations:
        if self.phase is not Phase.RUNNING or self.ops is None:
            raise SafetyError(f"{what}: the service is {self.phase.value}, not running")
        return self.ops

    async def arm(self) -> dict[str, Any]:
        """Wait for health, audit the failsafe parameters, arm. SafetyError if the audit fails."""
        return await self._ops("arm").arm()

    async def takeoff(self, altitude_m: float | None = None) -> dict[str, Any]:
        """Take off (only armed on the ground) to ``altitude_m`` within the altitude limits."""
        return await self._ops("takeoff").takeoff(altitude_m)

    async def start(self) -> dict[str, Any]:
        """Pre-stream setpoints, switch to offboard/guided, and start commanding."""
        return await self._ops("start").start()

    async def stop(self) -> dict[str, Any]:
        """Stop commanding, zero velocity, hold."""
        return await self._ops("stop").stop()

    async def land(self) -> dict[str, Any]:
        return await self._ops("land").land()

    async def return_to_launch(self) -> dict[str, Any]:
        return await self._ops("return").return_to_launch()

    def security_event(self, reason: str) -> None:
        """A security event (a spoofed autopilot source, ...): stop commanding, hold, report."""
        self._ops("security_event").security_event(reason)

    async def wait_for_event(
        self, name: str, timeout_s: float, since_s: float = -math.inf
    ) -> LoopEvent:
        """The first loop event called ``name`` at or after ``since_s`` (wall time), waiting up to
        ``timeout_s``; raises ``TimeoutError``. E.g. ``await svc.wait_for_event("target_reached",
        60)``; ``svc.loop.events`` holds the recent ones."""
        flight = self._ops("wait_for_event").run.flight
        async with asyncio.timeout(timeout_s):
            while True:
                for event in flight.events:
                    if event.name == name and event.t_s >= since_s:
                        return event
                await flight.event_added.wait()

    def status(self) -> dict[str, Any]:
        """A JSON-friendly snapshot: link, mode, armed, altitude, frame age, loop latency, ..."""
        out: dict[str, Any] = {"phase": self.phase.value, "log_path": str(self.log_path or "")}
        out["recorder"] = recorder_status(self._recorder)  # a writer stopped by ENOSPC shows here
        if self._link is not None:
            out["link"] = _link_status(self._link.telemetry())
            security = getattr(self._link, "link_security", None)
            relay = security() if security is not None else None
            if relay is not None:
                out["link_security"] = {**relay.as_dict(), "event": self._security_event}
        if self.loop is not None:
            out["state"] = self.loop.status.state.value
            out["security"] = self.ops.security_reason if self.ops is not None else None
            out["loop"] = {**self.loop.status_json(), "camera_error": self._camera_error}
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


def _telemetry_record(tel: TelemetrySnapshot) -> dict[str, Any]:
    down = -tel.relative_altitude_m
    return {
        **telemetry_message(
            (tel.north_m, tel.east_m, down), tel.velocity_ned_m_s, tel.yaw_deg,
            tel.flight_mode.value, tel.armed,
        ),
        "connected": tel.connected,
        "in_air": tel.in_air,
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
