"""The control loop: the per-frame pipeline and the one setpoint stream.

Frame-triggered (:meth:`ControlLoop.run`): a new frame is processed as it arrives, in one worker
thread off the event loop (evidence -> check -> suppression mask -> controller), and the tick that
follows sends its setpoint at once; between frames a keep-alive tick sends at
``loop.setpoint_rate_hz`` at least (default 20 Hz), so the autopilot's stream never starves.
Every tick: read the newest telemetry; apply the pilot-always-wins rule; apply the frame's result
(behaviour, events; a corrupt frame is counted and dropped: it never reaches the setpoint stream);
judge freshness end to end (capture time of the frame behind the command vs now); pass the command
through the safety envelope; send it. :meth:`ControlLoop.tick` takes the time explicitly and
processes the newest frame inline, so tests drive it with a fake clock.

Actions that take seconds (hold, land, return) are not awaited in the tick: the loop hands them to
``request_action`` (the service runs them) and stops commanding at once.
"""

from __future__ import annotations

import asyncio
import collections
import concurrent.futures
import contextlib
import dataclasses
import logging
import math
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any, Literal, Protocol

import numpy as np

from companion.behaviour import Behaviour, BehaviourEvent, BehaviourState, MissionRequest
from companion.config import ServiceConfig
from companion.errors import EvidenceError, InputError, VehicleError
from companion.flight import (
    Action,
    Escalation,
    Flight,
    FlightState,
    GuardState,
    LoopEvent,
    LoopMode,
    ModeChange,
)
from companion.recorder import channels
from companion.recorder.channels import control_step_message
from companion.safety import LimitReason, SafetyEnvelope
from companion.sections import Controller, EvidenceStage
from companion.types import ControllerOutput, DecisionPhase, Frame, VelocityCommand
from companion.vehicle.base import TelemetrySnapshot, VehicleLink

__all__ = [
    "Action",
    "ControlLoop",
    "LoopEvent",
    "LoopMode",
    "LoopStatus",
    "NullRecorder",
    "Recorder",
    "SetpointWatchdog",
]

log = logging.getLogger(__name__)

#: The setpoint watchdog lets the loop this many setpoint periods past the freshness deadline to
#: send its own zero before it zeroes the setpoint itself.
WATCHDOG_GRACE_PERIODS = 2.0


class Recorder(Protocol):
    """What the service and the loop need of a flight recorder; ``FlightRecorder`` is one (its
    methods answer whether the record was queued: callers here ignore the answer)."""

    def log(self, channel: str, t_s: float, message: Mapping[str, Any]) -> object: ...

    def log_array(
        self,
        channel: str,
        t_s: float,
        array: np.ndarray,
        *,
        encoding: Literal["png", "raw"] = "png",
        value_max: float = 1.0,
    ) -> object: ...

    def log_image(
        self,
        channel: str,
        t_s: float,
        image_bgr: np.ndarray,
        *,
        seq: int | None = None,
        t_capture_s: float | None = None,
    ) -> object: ...

    def close(self) -> None: ...


class NullRecorder:
    """A recorder that records nothing."""

    def log(self, channel: str, t_s: float, message: Mapping[str, Any]) -> None:
        pass

    def log_array(
        self,
        channel: str,
        t_s: float,
        array: np.ndarray,
        *,
        encoding: Literal["png", "raw"] = "png",
        value_max: float = 1.0,
    ) -> None:
        pass

    def log_image(
        self,
        channel: str,
        t_s: float,
        image_bgr: np.ndarray,
        *,
        seq: int | None = None,
        t_capture_s: float | None = None,
    ) -> None:
        pass

    def close(self) -> None:
        pass


@dataclass(frozen=True, slots=True)
class LoopStatus:
    """What the loop knows, for ``status`` and the flight log."""

    t_s: float = 0.0
    mode: LoopMode = LoopMode.IDLE
    guard: GuardState = GuardState.IDLE
    state: FlightState = FlightState.DISCONNECTED
    escalation: Escalation = Escalation.FRESH
    stale_reason: str | None = None
    behaviour: BehaviourState = BehaviourState.SEEKING
    frame_seq: int | None = None
    frame_age_s: float = math.inf
    telemetry_age_s: float = math.inf
    loop_latency_s: float = 0.0
    capture_to_setpoint_s: float = math.inf
    phase: DecisionPhase = DecisionPhase.NO_EVIDENCE
    eigenvalue_real: float = math.nan
    direction_body: tuple[float, float, float] | None = None
    target_share: float = 0.0
    command: VelocityCommand = field(default_factory=VelocityCommand.zero)
    limits: tuple[str, ...] = ()
    corrupt_frames: int = 0
    frames_processed: int = 0
    setpoints_sent: int = 0
    targets_reached: int = 0
    overrun_ticks: int = 0
    last_event: str | None = None


@dataclass(frozen=True, slots=True)
class _Computed:
    """A frame's evidence and controller output (or why it was corrupt), computed in the worker."""

    frame: Frame
    generation: int
    evidence: np.ndarray | None = None
    output: ControllerOutput | None = None
    dt_s: float = 0.0
    error: str | None = None


def _finite(value: float) -> float | None:
    return value if math.isfinite(value) else None


def _check_evidence(evidence: Any, frame: Frame) -> np.ndarray:
    """The one validation of a frame's evidence map (the controller then checks only its shape)."""
    if not isinstance(evidence, np.ndarray) or evidence.ndim != 2 or evidence.size == 0:
        raise EvidenceError(f"frame {frame.seq}: evidence is not an H x W array")
    if evidence.dtype.kind not in "fiub":  # complex or object maps cannot be judged
        raise EvidenceError(f"frame {frame.seq}: evidence dtype {evidence.dtype} is not real")
    if not np.all(np.isfinite(evidence)) or evidence.min() < 0.0:
        raise EvidenceError(f"frame {frame.seq}: evidence has non-finite or negative values")
    return evidence


class SetpointWatchdog:
    """Bounds what MAVSDK re-sends on its own thread when the control loop hangs.

    MAVSDK re-sends the last setpoint at 20 Hz while our event loop may be stuck (a blocking call,
    a hung native call, a runaway computation). The systemd watchdog kills such a process only
    after ``WatchdogSec`` (2 s), and the autopilot's offboard-loss failsafe never fires while the
    stream continues: seconds of flight on an old picture. This watchdog runs in its own thread:
    every non-zero setpoint the loop sends arms it with an expiry (the freshness deadline of the
    frame behind it, plus :data:`WATCHDOG_GRACE_PERIODS` setpoint periods); a zero setpoint
    disarms it. If the expiry passes with no newer setpoint, it sends a zero setpoint itself
    through the link's thread-safe ``zero_velocity_threadsafe()``, so what MAVSDK keeps re-sending
    is zero. A healthy loop never lets it fire: it sends its own zero at the first tick past the
    deadline. :meth:`check` takes the time explicitly (tests drive it with a fake clock); the
    thread (:meth:`start`, :meth:`stop`) calls it every half setpoint period.
    """

    def __init__(
        self,
        zero: Callable[[], None] | None,
        *,
        grace_s: float,
        period_s: float,
        clock: Callable[[], float] = time.time,
    ) -> None:
        self._zero = zero
        self._grace_s = grace_s
        self._period_s = period_s
        self._clock = clock
        self._lock = threading.Lock()
        self._expires_s: float | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        #: How many times it had to zero the setpoint (read by the loop to log an event).
        self.fired = 0

    @property
    def armed(self) -> bool:
        return self._expires_s is not None

    def sent(self, command: VelocityCommand, fresh_until_s: float | None) -> None:
        """The loop sent ``command``, fresh until ``fresh_until_s`` (None: no frame behind it)."""
        with self._lock:
            if command.is_zero():
                self._expires_s = None
            else:
                # A non-zero command with no frame behind it cannot be judged: expire at once.
                base = fresh_until_s if fresh_until_s is not None else self._clock()
                self._expires_s = base + self._grace_s

    def disarm(self) -> None:
        """Forget the last setpoint (the stream was ended): nothing to zero."""
        with self._lock:
            self._expires_s = None

    def check(self, now_s: float) -> bool:
        """Zero the setpoint if the last non-zero one outlived its deadline; True if it did."""
        with self._lock:
            if self._expires_s is None or now_s <= self._expires_s:
                return False
            self._expires_s = None
        if self._zero is not None:
            try:
                self._zero()
            except Exception as exc:  # never let the watchdog thread die
                log.error("setpoint watchdog could not zero the setpoint: %s", exc)
        self.fired += 1
        return True

    def start(self) -> None:
        if self._zero is None or self._thread is not None:
            return
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="setpoint-watchdog", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        """Idempotent; joins the thread."""
        thread, self._thread = self._thread, None
        self._stop.set()
        if thread is not None:
            thread.join(timeout=2.0)

    def _run(self) -> None:
        while not self._stop.wait(self._period_s / 2.0):
            self.check(self._clock())


class ControlLoop:
    """The per-frame pipeline and the one setpoint stream (see the module docstring).

    Whether it may command, and every escalation, is the flight state machine's
    (:class:`~companion.flight.Flight`): the loop asks it each tick and streams what it allows.
    """

    def __init__(
        self,
        config: ServiceConfig,
        *,
        link: VehicleLink,
        evidence: EvidenceStage,
        controller: Controller,
        latest_frame: Callable[[], Frame | None],
        request_action: Callable[[Action], None] | None = None,
        flight: Flight | None = None,
        recorder: Recorder | None = None,
        on_tick: Callable[[bool], None] | None = None,
        clock: Callable[[], float] = time.time,
    ) -> None:
        self._cfg = config
        self._link = link
        self._evidence = evidence
        self._controller = controller
        self._latest_frame = latest_frame
        self._recorder: Recorder = recorder if recorder is not None else NullRecorder()
        if flight is None:
            if request_action is None:
                raise TypeError("ControlLoop needs a flight state machine or request_action")
            flight = Flight(config, request_action=request_action, recorder=self._recorder)
        #: The flight state machine this loop streams for (the service owns it).
        self.flight = flight
        self._on_tick = on_tick
        self._clock = clock
        self.envelope = SafetyEnvelope(config.safety, config.freshness.telemetry_deadline_s)
        self.behaviour = Behaviour(config.behaviour, config.controller.hfov_deg)
        period_s = 1.0 / config.loop.setpoint_rate_hz
        #: Zeroes the setpoint from its own thread if this loop hangs (the service starts it).
        self.watchdog = SetpointWatchdog(
            getattr(link, "zero_velocity_threadsafe", None),
            grace_s=WATCHDOG_GRACE_PERIODS * period_s,
            period_s=period_s,
            clock=clock,
        )
        self._watchdog_fired = 0
        #: When the first pre-stream setpoint was really sent (the autopilot counts from there).
        self.prestream_since_s: float | None = None
        self._last_seq: int | None = None
        self._last_capture_s: float | None = None
        self._good_capture_s: float | None = None  # capture time of the frame behind the command
        self._desired = VelocityCommand.zero()
        self._output: ControllerOutput | None = None
        self._corrupt = 0
        self._processed = 0
        self._sent = 0
        self._overruns = 0
        self._latencies_s: collections.deque[float] = collections.deque(maxlen=12000)
        self._e2e_s: collections.deque[float] = collections.deque(maxlen=12000)
        self._send_t_s: collections.deque[float] = collections.deque(maxlen=12000)
        self.status = LoopStatus()
        self.changed = asyncio.Event()
        self._generation = 0  # bumped by begin_prestream: older frame results are dropped
        self._reset_due_s: float | None = None
        self._computing = False
        self._frame_ready = asyncio.Event()

    @property
    def events(self) -> collections.deque[LoopEvent]:
        """The recent events (the flight state machine's log)."""
        return self.flight.events

    # --- commands from the service ---------------------------------------------------------

    def begin_prestream(self, now_s: float) -> None:
        """Start streaming zero setpoints (the autopilot needs them before offboard)."""
        self._generation += 1  # a frame being computed now belongs to the old run: dropped
        self._reset_due_s = now_s
        self._reset_pipeline()
        self._good_capture_s = None
        self._desired = VelocityCommand.zero()
        self.prestream_since_s = None
        self.flight.begin_prestream(now_s)

    def _reset_pipeline(self) -> None:
        """Reset controller, evidence stage and behaviour, unless the frame worker is using them
        (then once it is done)."""
        if self._reset_due_s is None or self._computing:
            return
        self._controller.reset()
        self._evidence.reset()
        self.behaviour.reset(self._reset_due_s)
        self._reset_due_s = None

    def frame_arrived(self) -> None:
        """The camera delivered a new frame (the service's camera task calls this): wake
        :meth:`run` to process it now rather than at the next keep-alive tick."""
        self._frame_ready.set()

    # --- the tick ------------------------------------------------------------------------------

    def _event(self, now_s: float, name: str, **fields: Any) -> None:
        self.flight.emit(now_s, name, **fields)

    async def tick(self, now_s: float | None = None) -> None:
        """One tick with the newest frame, if new, processed inline (tests drive this with a fake
        clock; :meth:`run` processes frames in the frame worker instead)."""
        t0 = time.perf_counter()
        now = self._clock() if now_s is None else now_s
        tel = self._link.telemetry()
        frame = self._new_frame()
        computed = None
        if frame is not None:
            computed = self._compute(frame, tel, now, self._generation)
        await self._tick(now, tel, computed, t0)

    async def _tick(
        self, now: float, tel: TelemetrySnapshot, computed: _Computed | None, t0: float
    ) -> None:
        """Guard, the frame's result (if any), the setpoint, sent at once."""
        flight = self.flight
        # Watched in every mode: a telemetry gap seen while idle still counts when it matters.
        mode_known = flight.watch(tel, now)
        healthy = True
        was_active = flight.mode is LoopMode.ACTIVE
        zeroed = False  # a zero setpoint went out in this tick
        if self.watchdog.fired != self._watchdog_fired:
            self._watchdog_fired = self.watchdog.fired
            self._event(now, "setpoint_watchdog_zeroed", count=self._watchdog_fired)

        # 1. Pilot always wins: judged from the heartbeat's flight mode.
        change = flight.observe_mode(tel, now)
        if change is not ModeChange.NONE:
            # One zero setpoint, so what MAVSDK keeps re-sending is harmless; then silence.
            healthy = zeroed = await self._send(VelocityCommand.zero())
            if change is ModeChange.NOT_CONFIRMED:
                flight.request(Action.HOLD)

        # 2. The newest frame's result, if there is one.
        new_frame = computed is not None and self._apply(computed, tel, now)

        # 3. The setpoint.
        command = VelocityCommand.zero()
        limits: frozenset[LimitReason] = frozenset()
        stage = flight.freshness.stage
        if flight.mode is LoopMode.PRESTREAM:
            sent = await self._send(command)
            if sent and self.prestream_since_s is None:
                self.prestream_since_s = now
            healthy = sent and healthy
        elif flight.mode is LoopMode.ACTIVE:
            # Commanding needs fresh telemetry and a known mode ("judged from the heartbeat").
            telemetry_age_s = tel.position_age_s(now) if mode_known else math.inf
            stage = flight.freshness_update(now, self._good_capture_s, telemetry_age_s)
            if flight.may_command(stage):
                limited = self.envelope.limit(self._desired, tel, now)
                command, limits = limited.command, limited.reasons
            # Zero (or the command) goes out in this tick even when escalating: with
            # hold_after_s = 0 the first stale tick is also the escalating one.
            sent = await self._send(command)
            healthy = sent and healthy
            zeroed = sent and command.is_zero()
            if sent and new_frame and self._good_capture_s is not None:
                # Capture to the first setpoint from that frame (keep-alives repeat it).
                self._e2e_s.append(self._clock() - self._good_capture_s)
            if stage >= Escalation.HOLD:
                flight.escalate(stage, now)
        else:
            stage = flight.idle_tick(tel, now, mode_known)

        # 4. The loop stopped commanding in this tick (mission end, escalation, override): the
        #    last setpoint it sent must be zero, since MAVSDK keeps re-sending it on its own thread
        #    until the hold / land the service asked for takes effect (or forever, if skipped).
        if was_active and flight.mode is not LoopMode.ACTIVE and not zeroed:
            healthy = await self._send(VelocityCommand.zero()) and healthy

        latency_s = time.perf_counter() - t0
        self._latencies_s.append(latency_s)
        self._record_tick(now, tel, command, limits, stage, latency_s)
        if self._on_tick is not None:
            self._on_tick(healthy)
        self.changed.set()
        self.changed.clear()

    async def _send(self, command: VelocityCommand) -> bool:
        try:
            async with asyncio.timeout(self._cfg.link.command_timeout_s):
                await self._link.set_velocity_body(command)
        except (VehicleError, TimeoutError) as exc:
            self._event(self._clock(), "setpoint_failed", error=str(exc))
            return False
        self._sent += 1
        self._send_t_s.append(time.perf_counter())
        fresh_until_s = None
        if self._good_capture_s is not None:
            fresh_until_s = self._good_capture_s + self._cfg.freshness.deadline_s
        self.watchdog.sent(command, fresh_until_s)
        return True

    def _new_frame(self) -> Frame | None:
        """The newest frame if it is one not taken yet (and takes it)."""
        frame = self._latest_frame()
        if frame is None or frame.seq == self._last_seq:
            return None
        self._last_seq = frame.seq
        return frame

    def _compute(
        self, frame: Frame, tel: TelemetrySnapshot, now: float, generation: int
    ) -> _Computed:
        """The heavy part of a frame: evidence -> check -> suppression mask -> controller. Runs
        in the frame worker thread (or inline); touches only the pipeline sections.
        ``generation``: the restart count when it was asked for (a later restart drops it)."""
        try:
            evidence = _check_evidence(self._evidence.process(frame), frame)
            here_ne_m = (tel.north_m, tel.east_m)
            evidence = self.behaviour.mask_evidence(evidence, tel.yaw_deg, now, here_ne_m)
            if self._last_capture_s is None:
                dt_s = 1.0 / self._cfg.loop.setpoint_rate_hz
            else:
                dt_s = min(max(frame.t_capture_s - self._last_capture_s, 1e-3), 0.5)
            output = self._controller.update(evidence, dt_s, checked=True)
        except (EvidenceError, InputError) as exc:
            return _Computed(frame, generation, error=str(exc))
        return _Computed(frame, generation, evidence=evidence, output=output, dt_s=dt_s)

    def _apply(self, computed: _Computed, tel: TelemetrySnapshot, now: float) -> bool:
        """The rest of a frame, on the event loop: behaviour, events, mission end, logging.
        True when the frame gave a new command."""
        frame = computed.frame
        if computed.generation != self._generation:
            return False  # computed before a restart (begin_prestream): its state is gone
        if computed.error is not None or computed.output is None or computed.evidence is None:
            self._corrupt += 1
            self._event(now, "corrupt_frame", seq=frame.seq, error=computed.error)
            return False
        evidence, output, dt_s = computed.evidence, computed.output, computed.dt_s
        here_ne_m = (tel.north_m, tel.east_m)
        self._last_capture_s = frame.t_capture_s
        self._processed += 1
        decision = self.behaviour.step(output, tel.yaw_deg, now, here_ne_m)
        if decision.reset_controller:
            self._controller.reset()
        self._output = output
        self._desired = decision.command
        self._good_capture_s = frame.t_capture_s
        position = [tel.north_m, tel.east_m, -tel.relative_altitude_m]
        where = [float(v) for v in position] if all(map(math.isfinite, position)) else None
        if output.committed_now or output.reversed_now:
            self._event(
                now,
                "reversal" if output.reversed_now else "committed",
                seq=frame.seq,
                eigenvalue_re=float(np.real(output.eigenvalue)),
                direction_body=list(output.direction_body) if output.direction_body else None,
                position_ned_m=where,
            )
        for event in decision.events:
            self._event(
                now,
                event.value,
                targets_reached=self.behaviour.targets_reached,
                position_ned_m=where,
            )
        if decision.request is not MissionRequest.NONE:
            self.flight.mission_end(
                Action.HOLD if decision.request is MissionRequest.HOLD else Action.LAND
            )
        step = control_step_message(frame.seq, dt_s, output)
        self._recorder.log(channels.CONTROL_STEP, now, step)
        if self._processed % self._cfg.recorder.image_every_n == 0:
            self._recorder.log_image(
                channels.IMAGE, now, frame.image_bgr, seq=frame.seq, t_capture_s=frame.t_capture_s
            )
            peak = float(evidence.max())
            self._recorder.log_array(channels.EVIDENCE, now, evidence, value_max=max(peak, 1e-6))
            self._log_activity(now)
        if BehaviourEvent.MISSION_COMPLETE in decision.events:
            self._event(now, "mission_complete_request", request=decision.request.value)
        return True

    def _log_activity(self, now: float) -> None:
        """The neural state (rows x cols, raw float32) on ``/neural/activity``, when the
        controller has one (the neural controller's ``state``)."""
        state = getattr(self._controller, "state", None)
        if not isinstance(state, np.ndarray):
            return
        rows, cols = self._cfg.controller.rows, self._cfg.controller.cols
        grid = state.reshape(rows, cols) if state.size == rows * cols else state
        self._recorder.log_array(
            channels.ACTIVITY, now, np.array(grid, dtype=np.float32), encoding="raw"
        )

    def _record_tick(
        self,
        now: float,
        tel: TelemetrySnapshot,
        command: VelocityCommand,
        limits: frozenset[LimitReason],
        stage: Escalation,
        latency_s: float,
    ) -> None:
        out = self._output
        flight = self.flight
        frame_age = now - self._good_capture_s if self._good_capture_s is not None else math.inf
        self.status = LoopStatus(
            t_s=now,
            mode=flight.mode,
            guard=flight.guard.state,
            state=flight.state_now,
            escalation=stage,
            stale_reason=flight.freshness.reason.value if flight.freshness.reason else None,
            behaviour=self.behaviour.state,
            frame_seq=self._last_seq,
            frame_age_s=frame_age,
            telemetry_age_s=tel.position_age_s(now),
            loop_latency_s=latency_s,
            capture_to_setpoint_s=self._e2e_s[-1] if self._e2e_s else math.inf,
            phase=out.phase if out else DecisionPhase.NO_EVIDENCE,
            eigenvalue_real=float(np.real(out.eigenvalue)) if out else math.nan,
            direction_body=out.direction_body if out else None,
            target_share=float(out.target_share) if out else 0.0,
            command=command,
            limits=tuple(sorted(r.value for r in limits)),
            corrupt_frames=self._corrupt,
            frames_processed=self._processed,
            setpoints_sent=self._sent,
            targets_reached=self.behaviour.targets_reached,
            overrun_ticks=self._overruns,
            last_event=flight.last_event,
        )
        if flight.mode is not LoopMode.IDLE:
            reason = stage.name.lower()
            if limits:
                reason += ":" + ",".join(self.status.limits)
            self._recorder.log(
                channels.SETPOINT,
                now,
                {
                    "forward_m_s": command.forward_m_s,
                    "right_m_s": command.right_m_s,
                    "down_m_s": command.down_m_s,
                    "yawspeed_deg_s": command.yawspeed_deg_s,
                    "reason": reason,
                },
            )
            self._recorder.log(
                channels.LATENCY,
                now,
                {
                    "loop_s": latency_s,
                    "frame_age_s": frame_age if math.isfinite(frame_age) else None,
                    "capture_to_setpoint_s": self._e2e_s[-1] if self._e2e_s else None,
                },
            )

    def status_json(self) -> dict[str, Any]:
        """The loop's part of the service's ``status`` (JSON-friendly)."""
        s = self.status
        return {
            "mode": s.mode.value,
            "guard": s.guard.value,
            "state": s.state.value,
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
            "command": dataclasses.asdict(s.command),
            "limits": list(s.limits),
            "corrupt_frames": s.corrupt_frames,
            "frames_processed": s.frames_processed,
            "setpoints_sent": s.setpoints_sent,
            "targets_reached": s.targets_reached,
            "overrun_ticks": s.overrun_ticks,
            "last_event": s.last_event,
            "latency_ms": self.latency_stats_ms(),
        }

    # --- latency statistics and the scheduler -------------------------------------------------

    def latency_stats_ms(self) -> dict[str, float | None]:
        """Loop latency, capture-to-setpoint latency and setpoint intervals (jitter), ms.

        Intervals are between consecutive sent setpoints (across pauses in streaming too).
        """

        def stats(values: collections.deque[float]) -> tuple[float | None, ...]:
            if not values:
                return (None, None, None)
            arr = np.asarray(values) * 1e3
            return (float(np.median(arr)), float(np.percentile(arr, 99)), float(arr.mean()))

        p50, p99, mean = stats(self._latencies_s)
        e50, e99, emean = stats(self._e2e_s)
        gaps = collections.deque(np.diff(np.asarray(self._send_t_s)).tolist())
        i50, i99, _ = stats(gaps)
        return {
            "setpoint_interval_p50": i50,
            "setpoint_interval_p99": i99,
            "setpoint_interval_max": float(max(gaps) * 1e3) if gaps else None,
            "loop_p50": p50,
            "loop_p99": p99,
            "loop_mean": mean,
            "capture_to_setpoint_p50": e50,
            "capture_to_setpoint_p99": e99,
            "capture_to_setpoint_mean": emean,
        }

    async def run(self) -> None:
        """Frame-triggered control until cancelled: each new frame is processed as it arrives in
        one worker thread (off the event loop) and its setpoint sent at once; between frames a
        keep-alive tick sends the setpoint at ``loop.setpoint_rate_hz`` at least (counted from
        the last setpoint; overruns skip, never bunch up)."""
        aloop = asyncio.get_running_loop()
        period_s = 1.0 / self._cfg.loop.setpoint_rate_hz
        worker = concurrent.futures.ThreadPoolExecutor(1, thread_name_prefix="frame-worker")
        pending: asyncio.Future[_Computed] | None = None
        t0 = 0.0
        next_t = aloop.time()
        try:
            while True:
                if pending is None:
                    self._frame_ready.clear()  # before looking: a frame after this wakes us
                    self._reset_pipeline()
                    frame = self._new_frame()
                    if frame is not None:
                        t0 = time.perf_counter()
                        self._computing = True
                        pending = aloop.run_in_executor(
                            worker, self._compute, frame, self._link.telemetry(), self._clock(),
                            self._generation,
                        )
                timeout_s = max(0.0, next_t - aloop.time())
                if pending is not None:
                    done, _ = await asyncio.wait({pending}, timeout=timeout_s)
                    if pending in done:
                        computed = pending.result()
                        pending = None
                        self._computing = False
                        self._reset_pipeline()
                        await self._tick(self._clock(), self._link.telemetry(), computed, t0)
                        next_t = aloop.time() + period_s
                        continue
                else:
                    with contextlib.suppress(TimeoutError):
                        async with asyncio.timeout(timeout_s):
                            await self._frame_ready.wait()
                    if self._frame_ready.is_set():
                        continue
                if aloop.time() >= next_t:  # keep-alive
                    await self._tick(self._clock(), self._link.telemetry(), None,
                                     time.perf_counter())
                    next_t += period_s
                    if next_t < aloop.time():
                        self._overruns += 1
                        next_t = aloop.time()
        finally:
            self._computing = False
            worker.shutdown(wait=False, cancel_futures=True)
