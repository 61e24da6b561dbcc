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
from sitl.autopilot.modes import Behaviour, Mode
from sitl.autopilot.setpoints import Setpoint, SetpointError, decode_local_ned
from sitl.autopilot.telemetry import (
    INT16_MAX,
    SENSORS_OK,
    UINT16_MAX,
    GeoOrigin,
    StreamScheduler,
    euler_to_quaternion,
)
from sitl.dynamics import (
    Demand,
    DynamicsParams,
    VehicleState,
    gust_sample,
    pose_of,
    step,
    tilt_deg,
    wrap_deg,
)
from sitl.pose import Pose

EventSink = Callable[[str, dict[str, Any]], None]
Send = Callable[[Any], None]

FORCE_MAGIC = 21196  # MAV_CMD_COMPONENT_ARM_DISARM param2: force (disarm in the air)
HOLD_GAIN_PER_S = 1.2  # position-hold P gain (m/s per m)
YAW_GAIN_PER_S = 2.0  # heading-hold P gain (deg/s per deg)
HOLD_MAX_SPEED_M_S = 5.0
RTL_SPEED_M_S = 5.0
TAKEOFF_CLIMB_M_S = 1.5
MAX_CATCH_UP_STEPS = 50


@dataclass(frozen=True)
class AutopilotConfig:
    """Everything fixed for one run."""

    start_ned_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    start_yaw_deg: float = 0.0
    wind_ned_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    velocity_noise_m_s: float = 0.0
    battery_capacity_s: float = 1200.0
    step_hz: float = 100.0
    system_id: int = 1
    component_id: int = 1
    origin: GeoOrigin = GeoOrigin()
    dynamics: DynamicsParams = DynamicsParams()


class SimulatedAutopilot:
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
        self._streams = StreamScheduler(flavour.default_stream_rates_hz(), _DEFAULT_RATES_HZ)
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
        self._rtl_landing = False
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
        self.statustext(severity, f"Mode {mode.name}" + (f": {reason}" if reason else ""))
        self._send_heartbeat()

    def _arm(self, t: float) -> Refusal | None:
        if self.armed:
            return None
        refusal = self.flavour.arm_refusal(self.mode)
        if refusal is not None:
            return refusal
        self.armed = True
        self._falling = False
        self._armed_t_s = t
        self._took_off = False
        self._ground_since_s = t if self.state.on_ground else None
        self._capture_hold()
        self._event("armed", {})
        self.statustext(mavlink.MAV_SEVERITY_INFO, "Armed")
        self._send_heartbeat()
        return None

    def _disarm(self, t: float, reason: str, force: bool = False) -> Refusal | None:
        if not self.armed:
            return None
        if self.in_air and not force:
            return Refusal(mavlink.MAV_RESULT_DENIED, "Disarming denied: not landed")
        self.armed = False
        self._falling = self.in_air
        self._event("disarmed", {"reason": reason})
        self.statustext(mavlink.MAV_SEVERITY_INFO, f"Disarmed ({reason})")
        self._send_heartbeat()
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
        if self.mode.behaviour is not Behaviour.OFFBOARD or self._last_setpoint is None:
            return
        timeout = self.flavour.setpoint_timeout_s(self.params)
        age = t - self._last_setpoint.t_s
        if age <= timeout:
            return
        fs_mode = self.flavour.setpoint_timeout_mode(self.params)
        detail = {"last_setpoint_t_s": self._last_setpoint.t_s, "timeout_s": timeout}
        if fs_mode is not None:
            self._failsafe(t, self.flavour.setpoint_failsafe_kind, fs_mode, detail)
        elif (
            not self._setpoint_lapsed
            and self._target is not None
            and self._target.velocity_ned_m_s is not None
        ):
            # ArduCopter: the velocity target lapses; stop and hold, stay in GUIDED.
            self._setpoint_lapsed = True
            self._capture_hold()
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

    def handle(self, msg: Any, now_s: float) -> None:
        """Act on one decoded MAVLink message (replies go to its sender)."""
        msg_type = msg.get_type()
        target_system = getattr(msg, "target_system", 0)
        if target_system not in (0, self.config.system_id):
            return
        target_component = getattr(msg, "target_component", 0)
        if msg_type in ("COMMAND_LONG", "COMMAND_INT") and target_component not in (
            0,
            self.config.component_id,
        ):
            return
        handler = _HANDLERS.get(msg_type)
        if handler is not None:
            handler(self, msg, now_s)

    def _on_command(self, msg: Any, now_s: float) -> None:
        cmd = int(msg.command)
        p = [float(getattr(msg, f"param{i}")) for i in range(1, 5)]
        if msg.get_type() == "COMMAND_LONG":
            p += [float(msg.param5), float(msg.param6), float(msg.param7)]
        else:
            p += [float(msg.x), float(msg.y), float(msg.z)]
        try:
            result, reason = self._command(cmd, p, now_s, msg)
        except (ValueError, OverflowError) as exc:  # malformed parameters
            result, reason = mavlink.MAV_RESULT_DENIED, f"bad parameters: {exc}"
        self._send(
            self._mav.command_ack_encode(
                cmd, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()
            )
        )
        if reason:
            self.statustext(mavlink.MAV_SEVERITY_WARNING, reason)
        self._event(
            "command",
            {
                "command": cmd,
                "params": [_json_float(x) for x in p],
                "result": int(result),
                "reason": reason,
            },
        )

    def _command(self, cmd: int, p: list[float], now_s: float, msg: Any) -> tuple[int, str]:
        M = mavlink
        ok = (M.MAV_RESULT_ACCEPTED, "")
        t = self._sim_t_s
        if cmd == M.MAV_CMD_COMPONENT_ARM_DISARM:
            if p[0] == 1.0:
                refusal = self._arm(t)
            elif p[0] == 0.0:
                refusal = self._disarm(t, "command", force=int(p[1]) == FORCE_MAGIC)
            else:
                return M.MAV_RESULT_DENIED, f"arm/disarm: param1 must be 0 or 1, got {p[0]}"
            return ok if refusal is None else (refusal.result, refusal.reason)
        if cmd == M.MAV_CMD_DO_SET_MODE:
            mode = self.flavour.decode_set_mode(p[0], p[1], p[2])
            if mode is None:
                return M.MAV_RESULT_DENIED, f"unknown mode {p[1]:g}/{p[2]:g}"
            return self._request_mode(mode, t)
        if cmd == M.MAV_CMD_NAV_TAKEOFF:
            return self._takeoff(p[6], t)
        if cmd == M.MAV_CMD_NAV_LAND:
            return self._request_mode(self.flavour.modes.by_name("LAND"), t)
        if cmd == M.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            return self._request_mode(self.flavour.modes.by_name("RTL"), t)
        if cmd == M.MAV_CMD_SET_MESSAGE_INTERVAL:
            msg_id = int(p[0])
            if msg_id not in _BUILDERS and msg_id != M.MAVLINK_MSG_ID_HEARTBEAT:
                return M.MAV_RESULT_UNSUPPORTED, ""
            if msg_id == M.MAVLINK_MSG_ID_HEARTBEAT:
                return ok  # always 1 Hz
            self._streams.set_interval_us(msg_id, p[1], now_s)
            return ok
        if cmd == M.MAV_CMD_GET_MESSAGE_INTERVAL:
            msg_id = int(p[0])
            self._send(self._mav.message_interval_encode(msg_id, self._streams.interval_us(msg_id)))
            return ok
        if cmd == M.MAV_CMD_REQUEST_MESSAGE:
            msg_id = int(p[0])
            if msg_id not in _BUILDERS and msg_id not in (
                M.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
                M.MAVLINK_MSG_ID_HEARTBEAT,
            ):
                return M.MAV_RESULT_UNSUPPORTED, ""
            self._send_message(msg_id, now_s)
            return ok
        if cmd == M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            self._send_message(M.MAVLINK_MSG_ID_AUTOPILOT_VERSION, now_s)
            return ok
        return M.MAV_RESULT_UNSUPPORTED, ""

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

    def _on_setpoint(self, msg: Any, now_s: float) -> None:
        try:
            sp = decode_local_ned(
                int(msg.coordinate_frame),
                int(msg.type_mask),
                (msg.x, msg.y, msg.z),
                (msg.vx, msg.vy, msg.vz),
                msg.yaw,
                msg.yaw_rate,
                self.state.position_ned_m,
                self.state.yaw_deg,
                max(now_s, self._sim_t_s),  # arrival time (the physics may lag by a step)
            )
        except SetpointError as exc:
            self._event("setpoint_rejected", {"reason": str(exc)})
            return
        if self.flavour.name == "ardupilot" and self.mode.behaviour is not Behaviour.OFFBOARD:
            return  # ArduCopter ignores targets outside GUIDED
        self._last_setpoint = sp
        self.setpoint_count += 1
        if self.mode.behaviour is Behaviour.OFFBOARD:
            self._accept_target(sp)

    def _accept_target(self, sp: Setpoint) -> None:
        self._target = sp
        self._setpoint_lapsed = False

    def _on_param_request_list(self, msg: Any, now_s: float) -> None:
        for i in range(len(self.params)):
            self._send_param(self.params.spec(i).name)

    def _on_param_request_read(self, msg: Any, now_s: float) -> None:
        name = _param_name(msg.param_id)
        index = int(msg.param_index)
        if index >= 0:
            if index < len(self.params):
                self._send_param(self.params.spec(index).name)
            return
        if name in self.params:
            self._send_param(name)

    def _on_param_set(self, msg: Any, now_s: float) -> None:
        name = _param_name(msg.param_id)
        if name not in self.params:
            return
        try:
            value = self.params.decode(name, float(msg.param_value), int(msg.param_type))
            stored = self.params.set(name, value)
        except ValueError as exc:
            self.statustext(mavlink.MAV_SEVERITY_WARNING, f"Param {name} rejected: {exc}"[:50])
        else:
            self._event("param_set", {"name": name, "value": stored})
            for msg_id, rate in self.flavour.stream_rates_from_param(name, stored).items():
                self._streams.set_rate(msg_id, rate, now_s)
        self._send_param(name)

    def _on_request_data_stream(self, msg: Any, now_s: float) -> None:
        from sitl.autopilot.ardupilot import DATA_STREAM_GROUPS

        if self.flavour.name != "ardupilot":
            return
        rate = float(msg.req_message_rate) if msg.start_stop else 0.0
        for group in DATA_STREAM_GROUPS.get(int(msg.req_stream_id), ()):
            self.params.set(group, rate)
            for msg_id, r in self.flavour.stream_rates_from_param(group, rate).items():
                self._streams.set_rate(msg_id, r, now_s)

    def _on_timesync(self, msg: Any, now_s: float) -> None:
        if int(msg.tc1) == 0:
            self._send(self._mav.timesync_encode(int(now_s * 1e9) + 1, int(msg.ts1)))

    # ------------------------------------------------------------------ outgoing messages

    def statustext(self, severity: int, text: str) -> None:
        self._send(self._mav.statustext_encode(severity, text[:50].encode("ascii", "replace")))

    def _event(self, name: str, fields: dict[str, Any]) -> None:
        self._events(name, {"t_s": round(self._sim_t_s, 4), **fields})

    def _send_param(self, name: str) -> None:
        spec = self.params.spec(self.params.index_of(name))
        self._send(
            self._mav.param_value_encode(
                name.encode("ascii"),
                self.params.encode(name),
                spec.param_type,
                len(self.params),
                self.params.index_of(name),
            )
        )

    def _send_heartbeat(self) -> None:
        base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if self.armed:
            base |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        status = mavlink.MAV_STATE_ACTIVE if self.armed else mavlink.MAV_STATE_STANDBY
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
        builder = _BUILDERS.get(msg_id)
        if builder is not None:
            self._send(builder(self, now_s))
        elif msg_id == mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            self._send(self._autopilot_version())

    def _altitude_amsl_m(self) -> float:
        return self.config.origin.alt_amsl_m - float(self.state.position_ned_m[2])

    def _landed_state(self) -> int:
        M = mavlink
        if self.state.on_ground:
            return M.MAV_LANDED_STATE_ON_GROUND
        b = self.mode.behaviour
        if b is Behaviour.TAKEOFF:
            return M.MAV_LANDED_STATE_TAKEOFF
        if b is Behaviour.LAND or (b is Behaviour.RTL and self._rtl_landing):
            return M.MAV_LANDED_STATE_LANDING
        return M.MAV_LANDED_STATE_IN_AIR

    def _battery_voltage_mv(self) -> int:
        return int(1000 * (13.2 + 3.6 * self._battery_frac))

    def _current_ca(self) -> int:
        if not self.armed:
            return 50
        return 1800 if self.in_air else 300

    def _msg_sys_status(self, now_s: float) -> Any:
        return self._mav.sys_status_encode(
            SENSORS_OK,
            SENSORS_OK,
            SENSORS_OK,
            250,
            self._battery_voltage_mv(),
            self._current_ca(),
            int(round(100 * self._battery_frac)),
            0,
            0,
            0,
            0,
            0,
            0,
        )

    def _msg_global_position(self, now_s: float) -> Any:
        p, v = self.state.position_ned_m, self.state.velocity_ned_m_s
        lat, lon, alt = self.config.origin.to_global(float(p[0]), float(p[1]), float(p[2]))
        rel = float(self.home_ned_m[2] - p[2])
        hdg = int(round((self.state.yaw_deg % 360.0) * 100)) % 36000
        return self._mav.global_position_int_encode(
            int(now_s * 1000),
            int(round(lat * 1e7)),
            int(round(lon * 1e7)),
            int(round(alt * 1000)),
            int(round(rel * 1000)),
            int(round(v[0] * 100)),
            int(round(v[1] * 100)),
            int(round(v[2] * 100)),
            hdg,
        )

    def _msg_local_position(self, now_s: float) -> Any:
        p, v = self.state.position_ned_m, self.state.velocity_ned_m_s
        return self._mav.local_position_ned_encode(
            int(now_s * 1000),
            float(p[0]),
            float(p[1]),
            float(p[2]),
            float(v[0]),
            float(v[1]),
            float(v[2]),
        )

    def _attitude_rad(self) -> tuple[float, float, float]:
        pitch_deg, roll_deg = tilt_deg(self.state)
        return math.radians(roll_deg), math.radians(pitch_deg), math.radians(self.state.yaw_deg)

    def _msg_attitude(self, now_s: float) -> Any:
        roll, pitch, yaw = self._attitude_rad()
        return self._mav.attitude_encode(
            int(now_s * 1000), roll, pitch, yaw, 0.0, 0.0, math.radians(self.state.yaw_rate_deg_s)
        )

    def _msg_attitude_quaternion(self, now_s: float) -> Any:
        roll, pitch, yaw = self._attitude_rad()
        q = euler_to_quaternion(roll, pitch, yaw)
        return self._mav.attitude_quaternion_encode(
            int(now_s * 1000), *q, 0.0, 0.0, math.radians(self.state.yaw_rate_deg_s)
        )

    def _msg_extended_sys_state(self, now_s: float) -> Any:
        return self._mav.extended_sys_state_encode(
            mavlink.MAV_VTOL_STATE_UNDEFINED, self._landed_state()
        )

    def _msg_battery_status(self, now_s: float) -> Any:
        volts = [self._battery_voltage_mv()] + [UINT16_MAX] * 9
        capacity_mah = 3300.0
        consumed = int(capacity_mah * (1.0 - self._battery_frac))
        return self._mav.battery_status_encode(
            0,
            mavlink.MAV_BATTERY_FUNCTION_ALL,
            mavlink.MAV_BATTERY_TYPE_LIPO,
            INT16_MAX,
            volts,
            self._current_ca(),
            consumed,
            -1,
            int(round(100 * self._battery_frac)),
        )

    def _msg_home_position(self, now_s: float) -> Any:
        h = self.home_ned_m
        lat, lon, alt = self.config.origin.to_global(float(h[0]), float(h[1]), float(h[2]))
        return self._mav.home_position_encode(
            int(round(lat * 1e7)),
            int(round(lon * 1e7)),
            int(round(alt * 1000)),
            float(h[0]),
            float(h[1]),
            float(h[2]),
            [1.0, 0.0, 0.0, 0.0],
            0.0,
            0.0,
            0.0,
        )

    def _msg_gps_raw(self, now_s: float) -> Any:
        p, v = self.state.position_ned_m, self.state.velocity_ned_m_s
        lat, lon, alt = self.config.origin.to_global(float(p[0]), float(p[1]), float(p[2]))
        speed = math.hypot(v[0], v[1])
        cog = (
            int(round((math.degrees(math.atan2(v[1], v[0])) % 360.0) * 100)) % 36000
            if speed > 0.2
            else UINT16_MAX
        )
        return self._mav.gps_raw_int_encode(
            int(now_s * 1e6),
            3,
            int(round(lat * 1e7)),
            int(round(lon * 1e7)),
            int(round(alt * 1000)),
            80,
            120,
            int(round(speed * 100)),
            cog,
            14,
        )

    def _msg_vfr_hud(self, now_s: float) -> Any:
        v = self.state.velocity_ned_m_s
        speed = float(math.hypot(v[0], v[1]))
        throttle = 0 if not self.armed else (50 if self.in_air else 10)
        return self._mav.vfr_hud_encode(
            speed,
            speed,
            int(self.state.yaw_deg % 360.0),
            throttle,
            self._altitude_amsl_m(),
            float(-v[2]),
        )

    def _msg_ekf_status(self, now_s: float) -> Any:
        M = mavlink
        flags = (
            M.EKF_ATTITUDE
            | M.EKF_VELOCITY_HORIZ
            | M.EKF_VELOCITY_VERT
            | M.EKF_POS_HORIZ_REL
            | M.EKF_POS_HORIZ_ABS
            | M.EKF_POS_VERT_ABS
            | M.EKF_PRED_POS_HORIZ_REL
            | M.EKF_PRED_POS_HORIZ_ABS
        )
        return self._mav.ekf_status_report_encode(flags, 0.05, 0.05, 0.05, 0.05, 0.0)

    def _msg_system_time(self, now_s: float) -> Any:
        import time

        return self._mav.system_time_encode(int(time.time() * 1e6), int(now_s * 1000))

    def _autopilot_version(self) -> Any:
        M = mavlink
        caps = (
            M.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT
            | M.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
            | M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
            | M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
            | M.MAV_PROTOCOL_CAPABILITY_MAVLINK2
        )
        if self.flavour.name == "px4":
            caps |= M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
            version = (1 << 24) | (15 << 16) | (0 << 8) | 255
        else:
            caps |= M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
            version = (4 << 24) | (6 << 16) | (0 << 8) | 255
        return self._mav.autopilot_version_encode(
            caps, version, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, 0x5117_0000_0000_0001
        )


def _json_float(x: float) -> float | None:
    return round(x, 6) if math.isfinite(x) else None


def _param_name(raw: Any) -> str:
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", "replace")
    return str(raw).split("\x00", 1)[0].strip()


_DEFAULT_RATES_HZ = {
    mavlink.MAVLINK_MSG_ID_SYS_STATUS: 1.0,
    mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 1.0,
    mavlink.MAVLINK_MSG_ID_ATTITUDE: 20.0,
    mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: 10.0,
    mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 10.0,
    mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 10.0,
    mavlink.MAVLINK_MSG_ID_GPS_RAW_INT: 1.0,
    mavlink.MAVLINK_MSG_ID_BATTERY_STATUS: 1.0,
    mavlink.MAVLINK_MSG_ID_HOME_POSITION: 0.5,
    mavlink.MAVLINK_MSG_ID_VFR_HUD: 4.0,
    mavlink.MAVLINK_MSG_ID_SYSTEM_TIME: 1.0,
}

_BUILDERS: dict[int, Callable[[SimulatedAutopilot, float], Any]] = {
    mavlink.MAVLINK_MSG_ID_SYS_STATUS: SimulatedAutopilot._msg_sys_status,
    mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: SimulatedAutopilot._msg_global_position,
    mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED: SimulatedAutopilot._msg_local_position,
    mavlink.MAVLINK_MSG_ID_ATTITUDE: SimulatedAutopilot._msg_attitude,
    mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: SimulatedAutopilot._msg_attitude_quaternion,
    mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: SimulatedAutopilot._msg_extended_sys_state,
    mavlink.MAVLINK_MSG_ID_BATTERY_STATUS: SimulatedAutopilot._msg_battery_status,
    mavlink.MAVLINK_MSG_ID_HOME_POSITION: SimulatedAutopilot._msg_home_position,
    mavlink.MAVLINK_MSG_ID_GPS_RAW_INT: SimulatedAutopilot._msg_gps_raw,
    mavlink.MAVLINK_MSG_ID_VFR_HUD: SimulatedAutopilot._msg_vfr_hud,
    mavlink.MAVLINK_MSG_ID_SYSTEM_TIME: SimulatedAutopilot._msg_system_time,
    mavlink.MAVLINK_MSG_ID_EKF_STATUS_REPORT: SimulatedAutopilot._msg_ekf_status,
}

_HANDLERS: dict[str, Callable[[SimulatedAutopilot, Any, float], None]] = {
    "COMMAND_LONG": SimulatedAutopilot._on_command,
    "COMMAND_INT": SimulatedAutopilot._on_command,
    "SET_POSITION_TARGET_LOCAL_NED": SimulatedAutopilot._on_setpoint,
    "PARAM_REQUEST_LIST": SimulatedAutopilot._on_param_request_list,
    "PARAM_REQUEST_READ": SimulatedAutopilot._on_param_request_read,
    "PARAM_SET": SimulatedAutopilot._on_param_set,
    "REQUEST_DATA_STREAM": SimulatedAutopilot._on_request_data_stream,
    "TIMESYNC": SimulatedAutopilot._on_timesync,
}
