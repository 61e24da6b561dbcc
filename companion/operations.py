"""What the service does to the vehicle: the operator commands and its own slow actions.

Each operator command (``arm``, ``takeoff``, ``start``, ``stop``, ``land``, ``return``) first asks
the flight state machine (:meth:`companion.flight.Flight.may`): refused, it raises
:class:`~companion.errors.SafetyError` with the reason and what to do. The slow actions the state
machine asks for (escalation hold / land / return, mission end, security hold) are performed by
:meth:`Operations.run_actions`, each judged again when its turn comes
(:meth:`~companion.flight.Flight.judge_action`). Commands and actions take turns under one lock,
so an action asked for before an operator command is never performed after it.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
from collections.abc import AsyncIterator, Awaitable, Callable
from dataclasses import dataclass
from typing import Any

from companion.config import ServiceConfig
from companion.errors import SafetyError, VehicleError, VehicleRejectedError, VehicleTimeoutError
from companion.flight import (
    Action,
    Command,
    Flight,
    GuardState,
    LoopMode,
    Verdict,
    stream_loss_timeout_s,
)
from companion.loop import ControlLoop
from companion.safety import age_within, audit_params, check_failsafes
from companion.sections import CameraSource
from companion.types import Frame, VelocityCommand
from companion.vehicle.base import FlightMode, VehicleLink

log = logging.getLogger(__name__)

#: The flight mode each automatic action asks the vehicle for (the state machine remembers it).
_ASKS = {Action.LAND: FlightMode.LAND, Action.RETURN: FlightMode.RETURN_TO_LAUNCH}


@dataclass(frozen=True, slots=True)
class Running:
    """The parts a running service flies with (built in the service's startup)."""

    link: VehicleLink
    camera: CameraSource
    flight: Flight
    loop: ControlLoop


class Operations:
    """Operator commands and slow actions on the running parts (see the module docstring)."""

    def __init__(
        self,
        config: ServiceConfig,
        run: Running,
        *,
        frame: Callable[[], Frame | None],
        camera_error: Callable[[], str | None],
        log_event: Callable[..., None],
        clock: Callable[[], float],
    ) -> None:
        self.config = config
        self.run = run
        self._frame = frame
        self._camera_error = camera_error
        self._log_event = log_event
        self._clock = clock
        self.lock = asyncio.Lock()
        #: Set by :meth:`security_event` (shown in ``status``).
        self.security_reason: str | None = None

    @contextlib.asynccontextmanager
    async def _deadline(self, operation: str, seconds: float) -> AsyncIterator[None]:
        try:
            async with asyncio.timeout(seconds):
                yield
        except TimeoutError:
            raise VehicleTimeoutError(operation, f"no answer within {seconds:g} s") from None

    def _ask(self, command: Command) -> Verdict:
        """An operator command arrived: older actions are stale; may it act? (SafetyError: no.)"""
        flight = self.run.flight
        flight.operator_acts()
        verdict = flight.may(command, self.run.link.telemetry(), self._clock())
        verdict.check(command.value)
        return verdict

    # --- operator commands --------------------------------------------------------------------

    async def arm(self) -> dict[str, Any]:
        """Wait for health, audit the failsafe parameters, arm. SafetyError if the audit fails."""
        link, cfg = self.run.link, self.config.link
        async with self.lock:
            verdict = self._ask(Command.ARM)
            if verdict.note is not None:
                return {"armed": True, "note": verdict.note}
            async with self._deadline("wait_healthy", cfg.health_timeout_s + 1.0):
                await link.wait_healthy()
            autopilot = link.telemetry().autopilot
            if cfg.audit.enabled:
                params = await link.read_params(audit_params(autopilot))
                check_failsafes(autopilot, params, cfg.audit, self.config.safety.geofence_radius_m)
            self.run.flight.cancel_escalation(self._clock())
            async with self._deadline("arm", cfg.arm_timeout_s + 1.0):
                await link.arm()
            self._log_event("armed", autopilot=autopilot.value)
            return {"armed": True, "autopilot": autopilot.value}

    async def takeoff(self, altitude_m: float | None = None) -> dict[str, Any]:
        """Take off to ``altitude_m`` (within the altitude limits); only armed on the ground."""
        altitude_m = self.config.link.takeoff_altitude_m if altitude_m is None else altitude_m
        self.run.flight.check_altitude("takeoff", altitude_m)
        async with self.lock:
            self._ask(Command.TAKEOFF)
            self.run.flight.cancel_escalation(self._clock())
            async with self._deadline("takeoff", self.config.link.takeoff_timeout_s + 1.0):
                await self.run.link.takeoff(altitude_m)
            self._log_event("takeoff", altitude_m=altitude_m)
            return {"altitude_m": altitude_m}

    async def start(self) -> dict[str, Any]:
        """Pre-stream setpoints, switch to offboard/guided, and start commanding."""
        link, flight, loop = self.run.link, self.run.flight, self.run.loop
        cfg = self.config
        async with self.lock:
            verdict = self._ask(Command.START)
            if self.security_reason is not None:
                raise SafetyError(
                    "start: refused after a security event on the autopilot link "
                    f"({self.security_reason}); land or return, and find the sender before "
                    "flying again (restart the service to clear)"
                )
            if verdict.note is not None:
                return {"mode": "active", "note": verdict.note}
            self._check_inputs_fresh()
            now = self._clock()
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

    def _check_inputs_fresh(self) -> None:
        cfg = self.config.freshness
        now = self._clock()
        frame = self._frame()
        if frame is None or not age_within(now - frame.t_capture_s, cfg.deadline_s):
            age = "no frame yet" if frame is None else f"{now - frame.t_capture_s:.2f} s old"
            error = self._camera_error()
            raise SafetyError(
                f"start: the camera is not delivering fresh frames ({age}; "
                f"freshness.deadline_s = {cfg.deadline_s:g})"
                + (f"; camera: {error}" if error else "")
                + "; check the camera (`companion status` shows its error), then start"
            )
        if not age_within(self.run.link.telemetry().position_age_s(now), cfg.telemetry_deadline_s):
            raise SafetyError(
                "start: telemetry is stale; check the link (`companion status`), then start"
            )

    async def stop(self) -> dict[str, Any]:
        """Stop commanding, zero velocity, hold (also a vehicle left in offboard by the service:
        nobody streams to it any more)."""
        flight = self.run.flight
        async with self.lock:
            verdict = self._ask(Command.STOP)
            commanding = flight.mode is not LoopMode.IDLE
            flight.disengage(self._clock(), "stop")
            flight.cancel_escalation(self._clock())
            tel = self.run.link.telemetry()
            left_in_offboard = (
                not commanding
                and tel.in_air
                and tel.flight_mode is FlightMode.OFFBOARD
                and flight.mode_watch.known(tel, self._clock())
            )
            if commanding or left_in_offboard:
                async with self._deadline("stop", self.config.link.command_timeout_s + 1.0):
                    await self.zero_and_hold()
                return {"mode": "idle", "held": True}
            return {"mode": "idle", "held": False, "note": verdict.note}

    async def land(self) -> dict[str, Any]:
        return await self._leave(Command.LAND, FlightMode.LAND, "landing")

    async def return_to_launch(self) -> dict[str, Any]:
        return await self._leave(Command.RETURN, FlightMode.RETURN_TO_LAUNCH, "returning")

    async def _leave(self, command: Command, mode: FlightMode, key: str) -> dict[str, Any]:
        """The operator's land / return: stop commanding, zero the setpoint, change the mode."""
        link, flight = self.run.link, self.run.flight
        async with self.lock:
            self._ask(command)
            commanding = flight.mode is not LoopMode.IDLE
            flight.disengage(self._clock(), command.value)
            flight.cancel_escalation(self._clock())
            flight.asked(mode)
            operation = link.land if command is Command.LAND else link.return_to_launch
            async with self._deadline(command.value, self.config.link.command_timeout_s + 1.0):
                if commanding:  # MAVSDK's re-sent setpoint is harmless if the mode change fails
                    with contextlib.suppress(VehicleError):
                        await self.send_zero()
                await operation()
            return {key: True}

    def security_event(self, reason: str) -> None:
        """A security event (e.g. a spoofed autopilot source): stop commanding and hold the
        vehicle (when the flight state machine allows it); logged and shown in ``status``."""
        flight = self.run.flight
        self.security_reason = reason
        now = self._clock()
        flight.emit(now, "security_event", reason=reason)
        flight.disengage(now, "security_hold")
        flight.cancel_escalation(now)
        flight.request(Action.SECURITY_HOLD)

    # --- the vehicle side -----------------------------------------------------------------

    async def send_zero(self) -> None:
        await self.run.link.set_velocity_body(VelocityCommand.zero())
        self.run.loop.watchdog.sent(VelocityCommand.zero(), None)  # the last setpoint is zero

    async def zero_and_hold(self) -> None:
        await self.send_zero()
        await self.run.link.hold()

    async def shutdown_hold(self, timeout_s: float) -> None:
        """Shutdown: stop commanding; a vehicle the service commanded gets zero, then hold."""
        flight = self.run.flight
        commanding = flight.mode is not LoopMode.IDLE
        flight.disengage(self._clock(), "shutdown")
        if not commanding:
            return
        for step in (self.send_zero, self.run.link.hold):
            with contextlib.suppress(VehicleError, TimeoutError):
                async with asyncio.timeout(timeout_s):
                    await step()
        self._log_event("shutdown_hold")

    async def run_actions(self) -> None:
        """Perform the slow actions the flight state machine asks for, when it still allows."""
        link, flight = self.run.link, self.run.flight
        operations: dict[Action, Callable[[], Awaitable[None]]] = {
            Action.HOLD: link.hold,
            Action.LAND: link.land,
            Action.RETURN: link.return_to_launch,
            Action.SECURITY_HOLD: self.zero_and_hold,
        }
        while True:
            action, epoch = await flight.actions.get()
            # Judged under the command lock: an operator command running now (start, stop, land)
            # finishes first, and an action asked for before it is dropped, never performed late.
            async with self.lock:
                verdict = flight.judge_action(action, epoch, link.telemetry(), self._clock())
                if not verdict.allowed:
                    # Not commanding any more: end what MAVSDK keeps re-sending, without a
                    # mode command, so nothing of ours reaches the vehicle (now or on return).
                    # (Not for a stale action: the operator's command decided the stream.)
                    if epoch == flight.epoch and flight.mode is LoopMode.IDLE:
                        await self._end_stream()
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

    async def _end_stream(self) -> None:
        """End the setpoint stream locally (``stop_setpoints``); never ends the action runner."""
        link = self.run.link
        self.run.loop.watchdog.disarm()  # (else its zero would start a new stream later)
        try:
            await link.stop_setpoints()
        except Exception as exc:  # a native failure (plugin create/destroy): log, carry on
            self._log_event("stop_setpoints_failed", error=str(exc))
            log.error("could not end the setpoint stream: %s", exc)
            return
        timeout_s = stream_loss_timeout_s(link.telemetry().autopilot, self.config.link.audit)
        self.run.flight.mode_watch.stream_ended(self._clock(), timeout_s)
