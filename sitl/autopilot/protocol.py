"""Handling of incoming MAVLink messages: commands, setpoints, parameters, stream requests.

:class:`MavlinkHandlers` is mixed into :class:`sitl.autopilot.vehicle.SimulatedAutopilot`; it
decodes and validates what arrives, answers (COMMAND_ACK to the sender, PARAM_VALUE, ...), and
calls the vehicle's mode/arming logic (``_arm``, ``_disarm``, ``_request_mode``, ``_takeoff``,
``_accept_target``). Unknown commands get ``MAV_RESULT_UNSUPPORTED``; malformed ones
``MAV_RESULT_DENIED``; messages for other systems are ignored.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sitl.autopilot.ardupilot import DATA_STREAM_GROUPS
from sitl.autopilot.messages import BUILDERS
from sitl.autopilot.modes import Behaviour
from sitl.autopilot.setpoints import SetpointError, decode_local_ned
from sitl.autopilot.telemetry import MAX_STREAM_RATE_HZ

FORCE_MAGIC = 21196  # MAV_CMD_COMPONENT_ARM_DISARM param2: force (disarm in the air)


class MavlinkHandlers:
    """Incoming-message handlers (mixin)."""

    # Provided by SimulatedAutopilot:
    _mav: Any
    _send: Any
    _streams: Any
    _sim_t_s: float
    _last_setpoint: Any
    config: Any
    flavour: Any
    mode: Any
    params: Any
    state: Any
    setpoint_count: int
    statustext: Any
    _event: Any
    _arm: Any
    _disarm: Any
    _request_mode: Any
    _takeoff: Any
    _accept_target: Any
    _send_message: Any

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
        handler = HANDLERS.get(msg_type)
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
                refusal = self._disarm(t, "command", force=p[1] == FORCE_MAGIC)  # NaN: not forced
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
            if msg_id not in BUILDERS and msg_id != M.MAVLINK_MSG_ID_HEARTBEAT:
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
            if msg_id not in BUILDERS and msg_id not in (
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
        if self.flavour.name != "ardupilot" or int(msg.start_stop) not in (0, 1):
            return  # start_stop other than 0 (stop) / 1 (start) is ignored, as ArduPilot does
        rate = min(float(msg.req_message_rate), MAX_STREAM_RATE_HZ) if msg.start_stop else 0.0
        for group in DATA_STREAM_GROUPS.get(int(msg.req_stream_id), ()):
            self.params.set(group, rate)
            for msg_id, r in self.flavour.stream_rates_from_param(group, rate).items():
                self._streams.set_rate(msg_id, r, now_s)

    def _on_timesync(self, msg: Any, now_s: float) -> None:
        if int(msg.tc1) == 0:
            self._send(self._mav.timesync_encode(int(now_s * 1e9) + 1, int(msg.ts1)))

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


def _json_float(x: float) -> float | None:
    return round(x, 6) if math.isfinite(x) else None


def _param_name(raw: Any) -> str:
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", "replace")
    return str(raw).split("\x00", 1)[0].strip()


HANDLERS: dict[str, Callable[[MavlinkHandlers, Any, float], None]] = {
    "COMMAND_LONG": MavlinkHandlers._on_command,
    "COMMAND_INT": MavlinkHandlers._on_command,
    "SET_POSITION_TARGET_LOCAL_NED": MavlinkHandlers._on_setpoint,
    "PARAM_REQUEST_LIST": MavlinkHandlers._on_param_request_list,
    "PARAM_REQUEST_READ": MavlinkHandlers._on_param_request_read,
    "PARAM_SET": MavlinkHandlers._on_param_set,
    "REQUEST_DATA_STREAM": MavlinkHandlers._on_request_data_stream,
    "TIMESYNC": MavlinkHandlers._on_timesync,
}
