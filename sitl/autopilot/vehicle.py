"""The simulated autopilot: modes, arming, setpoints, failsafes, parameters and telemetry.

:class:`SimulatedAutopilot` is transport-free: it consumes decoded MAVLink messages
(:meth:`handle`), advances its dynamics to a given SITL time (:meth:`advance`), and hands every
message it wants to send to a ``send`` callable. :class:`sitl.autopilot.link.MavlinkEndpoint`
connects it to UDP. What happens is reported to an ``events`` callable (the ground truth).
Times are SITL seconds (monotonic, from the start of the run).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sitl.autopilot.flavour import BatteryLevel, Flavour, Refusal, TakeoffPlan
from sitl.autopilot.messages import BUILDERS, DEFAULT_RATES_HZ, TelemetryMessages
from sitl.autopilot.modes import Behaviour, Mode
from sitl.autopilot.nogps import GPS_ONLY_MESSAGES, as_sent_without_gps
from sitl.autopilot.protocol import MavlinkHandlers
from sitl.autopilot.setpoints import Setpoint
from sitl.autopilot.telemetry import (
    GeoOrigin,
    StreamScheduler,
)
from sitl.dynamics import (
    Demand,
    DynamicsParams,
    VehicleState,
    gust_sample,
    pose_of,
    step,
    wrap_deg,
)
from sitl.pose import Pose

EventSink = Callable[[str, dict[str, Any]], None]
Send = Callable[[Any], None]

HOLD_GAIN_PER_S = 1.2  # position-hold P gain (m/s per m)
YAW_GAIN_PER_S = 2.0  # heading-hold P gain (deg/s per deg)
HOLD_MAX_SPEED_M_S = 5.0
RTL_SPEED_M_S = 5.0
TAKEOFF_CLIMB_M_S = 1.5
#: ArduCopter, after GUID_TIMEOUT: the velocity demand ramps down to zero over this long; with
#: the velocity response's lag the vehicle stops about 1.3 s after the timeout, as the real SITL
#: did (from 0.95 m/s), then holds where it stopped.
GUIDED_BRAKE_S = 1.0
MAX_CATCH_UP_STEPS = 50


@dataclass(frozen=True)
class AutopilotConfig:
    """Everything fixed for one run."""

    start_ned_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    start_yaw_deg: float = 0.0
    wind_ned_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    velocity_noise_m_s: float = 0.0
    battery_capacity_s: float = 1200.0
    # Arming is refused for this long after start (an estimator still converging; the real
    # ArduCopter SITL needs ~40 s), while SYS_STATUS already reports pre-arm healthy.
    arming_delay_s: float = 0.0
    step_hz: float = 100.0
    system_id: int = 1
    component_id: int = 1
    origin: GeoOrigin = GeoOrigin()
    dynamics: DynamicsParams = DynamicsParams()
    # False: no GPS receiver (position from vision / motion capture): LOCAL_POSITION_NED only, no
    # GPS_RAW_INT / GLOBAL_POSITION_INT / HOME_POSITION, SYS_STATUS without the GPS bit.
    gps: bool = True


class SimulatedAutopilot(MavlinkHandlers, TelemetryMessages):
    def __init__(
        self,
        flavour: Flavour,
        config: AutopilotConfig,
        rng: np.random.Generator,
        send: Send,
        events: EventSink,
    ) -> None:
        self.flavour = flavour
        self.config = config
        self.params = flavour.make_params()
        sysid_param = "MAV_SYS_ID" if flavour.name == "px4" else "MAV_SYSID"
        if sysid_param in self.params:
            self.params.set(sysid_param, config.system_id)
        self._rng = rng
        self._send = send
        self._events = events
        self._mav = mavlink.MAVLink(
            None, srcSystem=config.system_id, srcComponent=config.component_id
        )
        self._dt_s = 1.0 / config.step_hz
        self._sim_t_s = 0.0
        dyn = config.dynamics
        self.state = VehicleState.at_rest(
            config.start_ned_m, config.start_yaw_deg, dyn.ground_down_m
        )
        self.home_ned_m = self.state.position_ned_m.copy()
        self._wind = np.array(config.wind_ned_m_s, dtype=float)
        self.mode: Mode = flavour.initial_mode()
        self.armed = False
        self._armed_t_s = 0.0
        self._took_off = False
        self._ground_since_s: float | None = 0.0
        self._hold_ned_m = self.state.position_ned_m.copy()
        self._hold_yaw_deg = self.state.yaw_deg
        self._takeoff_target_down_m: float | None = None
        self._target: Setpoint | None = None  # offboard target being tracked
        self._last_setpoint: Setpoint | None = None
        self.setpoint_count = 0
        self._setpoint_lapsed = False
        self._battery_frac = 1.0
        self._battery_level = BatteryLevel.OK
        self._fence_breached = False
        self._rtl_landing = False
        self._falling = False
        self.failsafe_active = False  # a failsafe chose the current mode (until a command)
        self._mode_before_auto: Mode | None = None  # the mode a land/return/failsafe left
        self._brake: tuple[float, np.ndarray] | None = None  # ArduCopter: (start t, velocity)
        self._streams = StreamScheduler(flavour.default_stream_rates_hz(), DEFAULT_RATES_HZ)
        self._next_heartbeat_s = 0.0

    # ------------------------------------------------------------------ views

    @property
    def t_s(self) -> float:
        return self._sim_t_s

    @property
    def last_setpoint_t_s(self) -> float | None:
        return None if self._last_setpoint is None else self._last_setpoint.t_s

    @property
    def battery_remaining_frac(self) -> float:
        return self._battery_frac

    @property
    def in_air(self) -> bool:
        return not self.state.on_ground

    def pose(self) -> Pose:
        return pose_of(self.state)

    def _prearm_blocked(self) -> bool:
        return self.flavour.name == "px4" and self.mode.behaviour is Behaviour.OFFBOARD

    # ------------------------------------------------------------------ time

    def advance(self, now_s: float) -> None:
        """Integrate in fixed steps up to ``now_s`` and send the telemetry that is due."""
        steps = 0
        while self._sim_t_s + self._dt_s <= now_s + 1e-9:
            self._step()
            steps += 1
            if steps >= MAX_CATCH_UP_STEPS:
                # The loop was stalled: skip ahead rather than burn CPU catching up.
                self._sim_t_s = max(self._sim_t_s, now_s)
                break
        self._send_due_telemetry(now_s)

    def _step(self) -> None:
        t = self._sim_t_s + self._dt_s
        self._sim_t_s = t  # events of this step carry its end time
        self._check_setpoints(t)
        demand = self._demand(t)
        gust = (
            gust_sample(self._rng, self.config.velocity_noise_m_s) if self.in_air else np.zeros(3)
        )
        was_on_ground = self.state.on_ground
        self.state = step(self.state, demand, self._dt_s, self.config.dynamics, self._wind, gust)
        if was_on_ground and not self.state.on_ground:
            self._took_off = True
            self._ground_since_s = None
            self._event("takeoff", {})
        elif not was_on_ground and self.state.on_ground:
            self._ground_since_s = t
            self._event("touchdown", {})
        self._after_step(t)

    def _after_step(self, t: float) -> None:
        b = self.mode.behaviour
        if (
            b is Behaviour.TAKEOFF
            and self._takeoff_target_down_m is not None
            and abs(self.state.position_ned_m[2] - self._takeoff_target_down_m) < 0.15
        ):
            self._takeoff_target_down_m = None
            self._set_mode(
                self.flavour.after_takeoff_mode(self.mode), t, "autopilot", "takeoff complete"
            )
        if self.armed:
            self._battery_frac = max(
                0.0, self._battery_frac - self._dt_s / self.config.battery_capacity_s
            )
            self._check_battery(t)
            self._check_fence(t)
            self._check_auto_disarm(t)

    # ------------------------------------------------------------------ control

    def _demand(self, t: float) -> Demand:
        s = self.state
        if not self.armed:
            if self._falling and self.in_air:
                return Demand(np.array([0.0, 0.0, 50.0]), 0.0)
            return Demand(np.zeros(3), 0.0)
        b = self.mode.behaviour
        if b is Behaviour.OFFBOARD:
            return self._track_target(t)
        if b is Behaviour.TAKEOFF and self._takeoff_target_down_m is not None:
            target = np.array(
                [self._hold_ned_m[0], self._hold_ned_m[1], self._takeoff_target_down_m]
            )
            v = self._toward(target, climb_limit_m_s=TAKEOFF_CLIMB_M_S)
            return Demand(v, self._yaw_hold_rate(self._hold_yaw_deg))
        if b is Behaviour.LAND:
            return self._land_demand()
        if b is Behaviour.RTL:
            return self._rtl_demand()
        # HOLD (and TAKEOFF without a target): hold the captured point; rest if on the ground.
        if s.on_ground and self._hold_ned_m[2] >= self.config.dynamics.ground_down_m - 0.05:
            return Demand(np.zeros(3), 0.0)
        return Demand(self._toward(self._hold_ned_m), self._yaw_hold_rate(self._hold_yaw_deg))

    def _toward(self, target_ned_m: np.ndarray, climb_limit_m_s: float | None = None) -> np.ndarray:
        v = HOLD_GAIN_PER_S * (np.asarray(target_ned_m, dtype=float) - self.state.position_ned_m)
        h = math.hypot(v[0], v[1])
        if h > HOLD_MAX_SPEED_M_S:
            v[:2] *= HOLD_MAX_SPEED_M_S / h
        if climb_limit_m_s is not None:
            v[2] = max(v[2], -climb_limit_m_s)
        return v

    def _yaw_hold_rate(self, yaw_deg: float) -> float:
        return YAW_GAIN_PER_S * wrap_deg(yaw_deg - self.state.yaw_deg)

    def _track_target(self, t: float) -> Demand:
        target = self._target
        if target is None and self._brake is not None:
            t0, v0 = self._brake
            fraction = 1.0 - (t - t0) / GUIDED_BRAKE_S
            if fraction > 0.0:
                v = v0 * fraction
                v[2] = HOLD_GAIN_PER_S * (self._hold_ned_m[2] - self.state.position_ned_m[2])
                return Demand(v, 0.0)
            self._brake = None
            self._capture_hold()
        if target is None:
            return Demand(self._toward(self._hold_ned_m), self._yaw_hold_rate(self._hold_yaw_deg))
        if target.position_ned_m is not None:
            v = self._toward(target.position_ned_m)
        else:
            v = np.array(target.velocity_ned_m_s, dtype=float)
        if target.yaw_rate_deg_s is not None:
            rate = target.yaw_rate_deg_s
        elif target.yaw_deg is not None:
            rate = self._yaw_hold_rate(target.yaw_deg)
        elif (
            target.velocity_ned_m_s is not None
            and self.flavour.yaw_follows_travel(self.params)
            and math.hypot(v[0], v[1]) > 0.5
        ):
            rate = self._yaw_hold_rate(math.degrees(math.atan2(v[1], v[0])))
        else:
            rate = 0.0
        if self.state.on_ground and v[2] >= 0.0:
            v = np.zeros(3)
        return Demand(v, rate)

    def _land_demand(self) -> Demand:
        v = self._toward(self._hold_ned_m)
        v[2] = self.flavour.land_speed_m_s(self.params)
        return Demand(v, self._yaw_hold_rate(self._hold_yaw_deg))

    def _rtl_demand(self) -> Demand:
        p = self.state.position_ned_m
        home = self.home_ned_m
        if self._rtl_landing:
            self._hold_ned_m = np.array([home[0], home[1], p[2]])
            return self._land_demand()
        rtl_down = home[2] - self.flavour.rtl_altitude_m(self.params)
        cruise_down = min(p[2], rtl_down)
        dist = math.hypot(home[0] - p[0], home[1] - p[1])
        if dist < 0.5:
            self._rtl_landing = True
            self._hold_ned_m = np.array([home[0], home[1], p[2]])
            return self._land_demand()
        if p[2] > rtl_down + 0.5:
            # Below the return altitude: climb first, over the current point.
            return Demand(self._toward(np.array([p[0], p[1], rtl_down])), 0.0)
        speed = min(RTL_SPEED_M_S, HOLD_GAIN_PER_S * dist)
        v = np.array([(home[0] - p[0]) / dist * speed, (home[1] - p[1]) / dist * speed, 0.0])
        v[2] = HOLD_GAIN_PER_S * (cruise_down - p[2])
        heading = math.degrees(math.atan2(home[1] - p[1], home[0] - p[0]))
        return Demand(v, self._yaw_hold_rate(heading))

    # ------------------------------------------------------------------ modes and arming

    def _capture_hold(self) -> None:
        s = self.state
        tau = self.config.dynamics.velocity_tau_s
        stop = s.position_ned_m + s.velocity_ned_m_s * tau
        stop[2] = min(stop[2], self.config.dynamics.ground_down_m)
        self._hold_ned_m = stop
        self._hold_yaw_deg = s.yaw_deg

    def _set_mode(self, mode: Mode, t: float, source: str, reason: str = "") -> None:
        previous = self.mode
        self._capture_hold()
        self._target = None
        self._brake = None
        self._rtl_landing = False
        self.failsafe_active = source == "failsafe"
        if mode.behaviour in (Behaviour.LAND, Behaviour.RTL) and previous.behaviour not in (
            Behaviour.LAND,
            Behaviour.RTL,
        ):
            self._mode_before_auto = previous
        elif mode.behaviour not in (Behaviour.LAND, Behaviour.RTL):
            self._mode_before_auto = None
        if mode.behaviour is not Behaviour.TAKEOFF:
            self._takeoff_target_down_m = None
        self.mode = mode
        if mode is previous:
            return
        self._event(
            "mode_change",
            {"mode": mode.name, "previous": previous.name, "source": source, "reason": reason},
        )
        severity = (
            mavlink.MAV_SEVERITY_WARNING if source == "failsafe" else mavlink.MAV_SEVERITY_INFO
        )
        text = self.flavour.mode_text(mode, source, reason)
        if text:
            self.statustext(severity, text)
        # No extra HEARTBEAT: both firmwares send it at a fixed rate only (1 Hz), so a client
        # sees a mode change, or arming, up to a second late.

    def _arm(self, t: float) -> Refusal | None:
        if self.armed:
            return None
        if t < self.config.arming_delay_s:
            return Refusal(mavlink.MAV_RESULT_FAILED, "PreArm: EKF not ready (still converging)")
        refusal = self.flavour.arm_refusal(self.mode)
        if refusal is not None:
            return refusal
        self.armed = True
        self._falling = False
        self._armed_t_s = t
        self._took_off = False
        self._ground_since_s = t if self.state.on_ground else None
        self._capture_hold()
        if self.state.on_ground:
            # Both firmwares set home where they arm (HOME_POSITION follows).
            self.home_ned_m = self.state.position_ned_m.copy()
        self._event("armed", {"home_ned_m": [round(float(x), 3) for x in self.home_ned_m]})
        text = self.flavour.arm_text(True, "command")
        if text:
            self.statustext(mavlink.MAV_SEVERITY_INFO, text)
        return None

    def _disarm(self, t: float, reason: str, force: bool = False) -> Refusal | None:
        if not self.armed:
            return None
        if self.in_air and not force:
            return Refusal(mavlink.MAV_RESULT_DENIED, "Disarming denied: not landed")
        self.armed = False
        self._falling = self.in_air
        self._event("disarmed", {"reason": reason})
        text = self.flavour.arm_text(False, reason)
        if text:
            self.statustext(mavlink.MAV_SEVERITY_INFO, text)
        after = self.flavour.mode_after_disarm(self.mode, self._mode_before_auto, reason)
        if after is not None and after is not self.mode:
            self._set_mode(after, t, "autopilot", "disarmed")
        return None

    def _check_auto_disarm(self, t: float) -> None:
        if not self.state.on_ground or self._ground_since_s is None:
            return
        if self._took_off:
            delay = self.flavour.land_disarm_delay_s(self.mode, self.params)
            reason = "landed"
        else:
            delay = self.flavour.preflight_disarm_s(self.params)
            reason = "no takeoff"
        if t - self._ground_since_s >= delay:
            self._disarm(t, reason)

    # ------------------------------------------------------------------ failsafes

    def _failsafe(self, t: float, kind: str, mode: Mode | None, detail: dict[str, Any]) -> None:
        self._event(
            "failsafe", {"kind": kind, "action": mode.name if mode else "stop_and_hold", **detail}
        )
        if mode is not None:
            self._set_mode(mode, t, "failsafe", kind)
        else:
            self.statustext(mavlink.MAV_SEVERITY_WARNING, f"Failsafe {kind}: stopping")

    def _check_setpoints(self, t: float) -> None:
        if (
            not self.armed
            or self.mode.behaviour is not Behaviour.OFFBOARD
            or self._last_setpoint is None
        ):
            return
        timeout = self.flavour.setpoint_timeout_s(self.params)
        age = t - self._last_setpoint.t_s
        if age <= timeout:
            return
        fs_mode = self.flavour.setpoint_timeout_mode(self.params)
        detail = {"last_setpoint_t_s": self._last_setpoint.t_s, "timeout_s": timeout}
        cut = self.flavour.setpoint_timeout_disarms(self.params)
        if cut is not None:
            # PX4 COM_OBL_RC_ACT 6 (Terminate) / 7 (Disarm): the motors stop, it falls.
            self._event(
                "failsafe", {"kind": self.flavour.setpoint_failsafe_kind, "action": cut, **detail}
            )
            self.statustext(mavlink.MAV_SEVERITY_CRITICAL, f"Failsafe activated: {cut}")
            self.failsafe_active = True
            self._last_setpoint = None
            self._disarm(t, cut.lower(), force=True)
        elif fs_mode is not None:
            self._failsafe(t, self.flavour.setpoint_failsafe_kind, fs_mode, detail)
        elif (
            not self._setpoint_lapsed
            and self._target is not None
            and self._target.velocity_ned_m_s is not None
        ):
            # ArduCopter: the velocity target lapses; it brakes to a stop over about 1.3 s and
            # holds there, staying in GUIDED.
            self._setpoint_lapsed = True
            self._capture_hold()
            self._brake = (t, np.array(self.state.velocity_ned_m_s, dtype=float))
            self._target = None
            self._failsafe(t, self.flavour.setpoint_failsafe_kind, None, detail)

    def _check_battery(self, t: float) -> None:
        capacity = self.params.get("BATT_CAPACITY") if "BATT_CAPACITY" in self.params else 0.0
        level = self.flavour.battery_level(self._battery_frac, capacity, self.params)
        if level.value <= self._battery_level.value:
            return
        self._battery_level = level
        detail = {
            "level": level.name.lower(),
            "remaining_percent": round(100 * self._battery_frac, 1),
        }
        self.statustext(
            mavlink.MAV_SEVERITY_CRITICAL,
            f"Battery {level.name.lower()}: {detail['remaining_percent']}%",
        )
        mode = self.flavour.battery_failsafe_mode(level, self.params)
        if self.in_air and mode is not None and mode is not self.mode:
            self._failsafe(t, "battery", mode, detail)
        else:
            self._event("battery_warning", detail)

    def _check_fence(self, t: float) -> None:
        if (
            "FENCE_ENABLE" not in self.params
            or not self.params.get_int("FENCE_ENABLE")
            or not self.in_air
        ):
            self._fence_breached = False
            return
        p, home = self.state.position_ned_m, self.home_ned_m
        radius = math.hypot(p[0] - home[0], p[1] - home[1])
        alt = home[2] - p[2]
        breached = radius > self.params.get("FENCE_RADIUS") or alt > self.params.get(
            "FENCE_ALT_MAX"
        )
        if breached and not self._fence_breached:
            action = self.params.get_int("FENCE_ACTION")
            mode = {1: "RTL", 2: "LAND"}.get(action)
            detail = {"radius_m": round(radius, 2), "altitude_m": round(alt, 2)}
            self._failsafe(t, "fence", self.flavour.modes.by_name(mode) if mode else None, detail)
        self._fence_breached = breached

    # ------------------------------------------------------------------ faults (sitl.faults)

    def pilot_switch(self, mode_name: str | None = None) -> Mode:
        """A pilot flips the mode switch (default: the flavour's pilot mode). Returns the mode."""
        mode = self.flavour.modes.by_name(mode_name) if mode_name else self.flavour.pilot_mode()
        self._set_mode(mode, self._sim_t_s, "pilot", "RC mode switch")
        return mode

    def drain_battery_to(self, remaining_frac: float) -> None:
        """The battery suddenly reads ``remaining_frac`` (0-1); its failsafes follow."""
        if not 0.0 <= remaining_frac <= 1.0:
            raise ValueError(f"remaining_frac must be in [0, 1], got {remaining_frac!r}")
        self._battery_frac = min(self._battery_frac, remaining_frac)
        self._check_battery(self._sim_t_s)

    # ------------------------------------------------------------------ incoming messages

    def _request_mode(self, mode: Mode, t: float) -> tuple[int, str]:
        if mode.behaviour is Behaviour.OFFBOARD and mode is not self.mode:
            age = None if self._last_setpoint is None else t - self._last_setpoint.t_s
            refusal = self.flavour.offboard_refusal(age, self.params)
            if refusal is not None:
                return refusal.result, refusal.reason
        if mode.behaviour is Behaviour.TAKEOFF:
            plan = self.flavour.takeoff_plan(mode, math.nan, self._altitude_amsl_m(), self.params)
            if isinstance(plan, Refusal):
                return plan.result, plan.reason
            self._start_takeoff(plan, t)
            return mavlink.MAV_RESULT_ACCEPTED, ""
        if mode is not self.mode:
            self._set_mode(mode, t, "command")
            if mode.behaviour is Behaviour.OFFBOARD and self._last_setpoint is not None:
                self._accept_target(self._last_setpoint)
        return mavlink.MAV_RESULT_ACCEPTED, ""

    def _takeoff(self, p7: float, t: float) -> tuple[int, str]:
        if not self.armed:
            return mavlink.MAV_RESULT_DENIED, "Takeoff denied: disarmed"
        plan = self.flavour.takeoff_plan(self.mode, p7, self._altitude_amsl_m(), self.params)
        if isinstance(plan, Refusal):
            return plan.result, plan.reason
        self._start_takeoff(plan, t)
        return mavlink.MAV_RESULT_ACCEPTED, ""

    def _start_takeoff(self, plan: TakeoffPlan, t: float) -> None:
        target_down = self.state.position_ned_m[2] - plan.altitude_m
        if plan.mode.behaviour is Behaviour.OFFBOARD:
            # ArduCopter: a GUIDED takeoff is a position target straight up.
            self._set_mode(plan.mode, t, "command")
            p = self.state.position_ned_m
            self._target = Setpoint(
                t, np.array([p[0], p[1], target_down]), None, self.state.yaw_deg, None, 1, 0
            )
        else:
            self._set_mode(plan.mode, t, "command")
            self._takeoff_target_down_m = target_down
        self._event("takeoff_command", {"altitude_m": round(plan.altitude_m, 3)})

    def _accept_target(self, sp: Setpoint) -> None:
        self._target = sp
        self._brake = None
        self._setpoint_lapsed = False

    # ------------------------------------------------------------------ outgoing messages

    def statustext(self, severity: int, text: str) -> None:
        self._send(self._mav.statustext_encode(severity, text[:50].encode("ascii", "replace")))

    def _event(self, name: str, fields: dict[str, Any]) -> None:
        self._events(name, {"t_s": round(self._sim_t_s, 4), **fields})

    def _send_heartbeat(self) -> None:
        base = self.flavour.base_mode(self.mode)
        if self.armed:
            base |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        status = self.flavour.system_status(self.armed, self.in_air, self.failsafe_active)
        self._send(
            self._mav.heartbeat_encode(
                mavlink.MAV_TYPE_QUADROTOR,
                self.flavour.mav_autopilot,
                base,
                self.mode.custom_mode,
                status,
            )
        )

    def _send_due_telemetry(self, now_s: float) -> None:
        if now_s >= self._next_heartbeat_s:
            self._send_heartbeat()
            self._next_heartbeat_s = max(self._next_heartbeat_s + 1.0, now_s + 0.5)
        for msg_id in self._streams.due(now_s):
            self._send_message(msg_id, now_s)

    def _send_message(self, msg_id: int, now_s: float) -> None:
        if msg_id == mavlink.MAVLINK_MSG_ID_HEARTBEAT:
            self._send_heartbeat()
            return
        if not self.config.gps and msg_id in GPS_ONLY_MESSAGES:
            return
        builder = BUILDERS.get(msg_id)
        if builder is not None:
            msg = builder(self, now_s)
            self._send(msg if self.config.gps else as_sent_without_gps(msg))
        elif msg_id == mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            self._send(self._autopilot_version())
