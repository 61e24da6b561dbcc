"""The vehicle link over MAVSDK 4.x (the in-process native binding). The ONLY module that imports
``mavsdk``.

What it does (see docs/service.md): connect with a deadline (``first_autopilot(timeout_s)``);
request telemetry rates (ArduPilot sends little until asked); watch telemetry through MAVSDK's
subscriptions into one newest :class:`TelemetrySnapshot` (each part time-stamped on arrival);
judge the flight mode from the heartbeat (``subscribe_flight_mode``), never from
``offboard.is_active()`` (which flickers); read failsafe parameters; arm (first out of a mode the
autopilot cannot arm in: PX4 OFFBOARD -> HOLD, ArduCopter anything -> GUIDED, never BRAKE;
arming retried while the EKF settles; returns once the heartbeat shows armed); take off and wait
until airborne; send body velocity + yaw rate; start offboard (PX4 OFFBOARD, ArduPilot GUIDED);
hold; land; return.

MAVSDK is created as a COMPANION_COMPUTER (not a ground station, whose heartbeat would stand in
for the operator's). Setpoints, mode changes and arming go through ``mavlink_direct``
(:mod:`companion.vehicle.mavlink_wire`): each ``set_velocity_body`` is exactly one
SET_POSITION_TARGET_LOCAL_NED on the wire, so the stream is the service's keep-alive at the
configured rate, with no second re-send timer of MAVSDK's (that made ~26/s at 20 Hz, and kept
going while our event loop hung).

Every call has a deadline and maps failures to the typed errors: ``VehicleTimeoutError`` (missed
deadline or the autopilot's TIMEOUT), ``VehicleLinkLostError`` (no system / connection error),
``VehicleRejectedError`` (denied; ``.result`` is MAVSDK's result name, e.g. ``COMMAND_DENIED``).
"""

from __future__ import annotations

import asyncio
import contextlib
import functools
import logging
import math
import threading
import time
from collections.abc import AsyncIterator, Awaitable, Callable
from dataclasses import replace
from typing import Any, TypeVar

from mavsdk.asyncio import ComponentType, Configuration, Mavsdk, MavsdkError
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.param import ParamAsync
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync
from mavsdk.autopilot import Autopilot as MavAutopilot
from mavsdk.plugins.mavlink_direct import MavlinkDirect, MavlinkMessage

from companion.config import LinkConfig
from companion.errors import (
    VehicleError,
    VehicleLinkLostError,
    VehicleRejectedError,
    VehicleTimeoutError,
)
from companion.types import VelocityCommand
from companion.vehicle.base import Autopilot, FlightMode, TelemetrySnapshot
from companion.vehicle.mavlink_wire import (
    MAV_CMD_COMPONENT_ARM_DISARM,
    MAV_CMD_DO_SET_MODE,
    SHOWN_AS,
    TargetMode,
    ack_result,
    command_long,
    mode_before_arming,
    set_mode_params,
    velocity_body_setpoint,
)
from companion.vehicle.relay import LinkRelay, RelayStatus, build_relay

log = logging.getLogger(__name__)

T = TypeVar("T")

EARTH_RADIUS_M = 6_378_137.0
_LINK_LOST_RESULTS = {"NO_SYSTEM", "CONNECTION_ERROR"}
_TIMEOUT_RESULTS = {"TIMEOUT"}
_ARM_RETRY_RESULTS = {"COMMAND_DENIED", "BUSY", "TIMEOUT", "FAILED", "TEMPORARILY_REJECTED"}
#: How long arm() waits for the heartbeat to show armed after the autopilot accepted arming (both
#: firmwares send their heartbeat at a fixed 1 Hz, without an extra one on arming).
ARMED_CONFIRM_S = 3.0


def _result_name(exc: BaseException) -> str | None:
    result = getattr(exc, "result", None)
    return getattr(result, "name", None) if result is not None else None


def _autopilot(value: object) -> Autopilot:
    if value == MavAutopilot.PX4:
        return Autopilot.PX4
    if value == MavAutopilot.ARDUPILOT:
        return Autopilot.ARDUPILOT
    return Autopilot.UNKNOWN


def _flight_mode(value: object) -> FlightMode:
    name = getattr(value, "name", "UNKNOWN")
    try:
        return FlightMode[name]
    except KeyError:
        return FlightMode.OTHER


def route_mavsdk_logs(logger_name: str = "mavsdk") -> None:
    """Send MAVSDK's native log lines to Python logging (process-wide; the CLI calls it once)."""
    from mavsdk.logging import LogLevel, log_subscribe

    target = logging.getLogger(logger_name)
    levels = {
        LogLevel.DEBUG: logging.DEBUG,
        LogLevel.INFO: logging.INFO,
        LogLevel.WARN: logging.WARNING,
        LogLevel.ERROR: logging.ERROR,
    }

    def handler(level: LogLevel, message: str, file: str | None, line: int) -> bool:
        target.log(levels.get(level, logging.INFO), "%s", message)
        return True  # replaces MAVSDK's own stderr output

    log_subscribe(handler)


def ned_offset_m(
    lat_deg: float, lon_deg: float, home_lat: float, home_lon: float
) -> tuple[float, float]:
    """North/east metres of (lat, lon) from home (equirectangular; fine within kilometres)."""
    north = math.radians(lat_deg - home_lat) * EARTH_RADIUS_M
    east = math.radians(lon_deg - home_lon) * EARTH_RADIUS_M * math.cos(math.radians(home_lat))
    return north, east


class MavsdkLink:
    """:class:`~companion.vehicle.base.VehicleLink` over MAVSDK 4.x."""

    # link.position_source local: the local NED position (autopilot frame) the vehicle armed at
    _local_home: tuple[float, float, float] | None = None

    def __init__(self, config: LinkConfig, *, clock: Callable[[], float] = time.time) -> None:
        self._cfg = config
        self._clock = clock
        self._mavsdk: Mavsdk | None = None
        self._system: Any = None
        self._action: ActionAsync | None = None
        # mavlink_direct (native, not the asyncio wrapper): one message per call, usable from the
        # setpoint watchdog's thread too; the lock keeps that thread off an instance being
        # destroyed by close().
        self._direct: MavlinkDirect | None = None
        self._direct_lock = threading.Lock()
        self._target_system = 1
        self._t0 = time.monotonic()
        self._telemetry: TelemetryAsync | None = None
        self._param: ParamAsync | None = None
        self._tasks: set[asyncio.Task[None]] = set()
        self._tel = TelemetrySnapshot()
        self._home: tuple[float, float] | None = None
        self._health: Any = None
        self._texts: list[str] = []
        self._changed = asyncio.Event()
        self._closed = False
        self._relay: LinkRelay | None = None

    # --- plumbing ------------------------------------------------------------------------------

    async def _call(self, operation: str, make: Callable[[], Awaitable[T]], timeout_s: float) -> T:
        if self._mavsdk is None or self._closed:
            raise VehicleLinkLostError(operation, "not connected")
        try:
            async with asyncio.timeout(timeout_s):
                return await make()
        except TimeoutError:
            raise VehicleTimeoutError(operation, f"no answer within {timeout_s:g} s") from None
        except MavsdkError as exc:
            raise self._typed(operation, exc) from None

    @staticmethod
    def _typed(operation: str, exc: BaseException) -> VehicleError:
        name = _result_name(exc)
        message = str(exc) or type(exc).__name__
        if name in _TIMEOUT_RESULTS:
            return VehicleTimeoutError(operation, message, name)
        if name in _LINK_LOST_RESULTS:
            return VehicleLinkLostError(operation, message, name)
        return VehicleRejectedError(operation, message, name)

    def _connected_parts(self, operation: str) -> tuple[ActionAsync, MavlinkDirect]:
        action, direct = self._action, self._direct
        if action is None or direct is None or self._closed:
            raise VehicleLinkLostError(operation, "not connected (call connect() first)")
        return action, direct

    async def _command(self, operation: str, command: int, params: tuple[float, ...]) -> None:
        """Send a COMMAND_LONG and wait for its COMMAND_ACK (MAVSDK retransmits meanwhile);
        raise the typed error unless it is ACCEPTED."""
        _action, direct = self._connected_parts(operation)
        message = MavlinkMessage(
            "COMMAND_LONG", 0, 0, self._target_system, 1,
            command_long(self._target_system, command, params),
        )
        ack = await self._call(
            operation,
            lambda: asyncio.to_thread(direct.send_command, message),
            self._cfg.command_timeout_s,
        )
        result = ack_result(ack.fields_json)
        if result == "SUCCESS":
            return
        if result == "NO_ACK":
            raise VehicleTimeoutError(operation, "no COMMAND_ACK from the autopilot", "TIMEOUT")
        detail = self._last_text()
        raise VehicleRejectedError(
            operation,
            f"the autopilot answered {result}" + (f"; it said: {detail!r}" if detail else ""),
            result,
        )

    def _last_text(self) -> str:
        return self._texts[-1] if self._texts else ""

    async def _set_mode(self, operation: str, mode: TargetMode, *, confirm: bool) -> None:
        """Select ``mode`` (DO_SET_MODE); with ``confirm``, return once the heartbeat shows it."""
        autopilot = self._tel.autopilot
        try:
            params = set_mode_params(autopilot, mode, self._tel.armed)
        except ValueError as exc:
            raise VehicleRejectedError(operation, str(exc)) from None
        await self._command(operation, MAV_CMD_DO_SET_MODE, params)
        if not confirm:
            return
        shown = SHOWN_AS[mode]
        timeout_s = self._cfg.mode_confirm_timeout_s
        if not await self._wait_for(lambda: self._tel.flight_mode is shown, timeout_s):
            raise VehicleTimeoutError(
                operation,
                f"the autopilot accepted {mode.value} but its heartbeat did not show "
                f"{shown.value} within {timeout_s:g} s (mode: {self._tel.flight_mode.value})",
            )

    def _update(self, **fields: Any) -> None:
        self._tel = replace(self._tel, **fields)
        self._changed.set()
        self._changed.clear()

    def _watch(
        self, name: str, stream: Callable[[], AsyncIterator[Any]], on: Callable[[Any], None]
    ) -> None:
        async def run() -> None:
            try:
                async for value in stream():
                    on(value)
            except asyncio.CancelledError:
                raise
            except Exception as exc:  # a broken subscription must not kill the service
                log.warning("telemetry subscription %s ended: %s", name, exc)

        task = asyncio.get_running_loop().create_task(run(), name=f"mavsdk-{name}")
        self._tasks.add(task)
        task.add_done_callback(self._tasks.discard)

    # --- connect and telemetry ----------------------------------------------------------------

    async def connect(self) -> None:
        cfg = self._cfg
        if self._mavsdk is not None:
            return
        config = Configuration.create_with_component_type(ComponentType.COMPANION_COMPUTER)
        # The filtering (signing) relay opens cfg.address; MAVSDK hears only the autopilot.
        address = cfg.address
        self._relay = build_relay(cfg, clock=self._clock)
        if self._relay is not None:
            await asyncio.to_thread(self._relay.start, cfg.connect_timeout_s)
            address = self._relay.mavsdk_address
        self._mavsdk = Mavsdk(config)
        try:
            await self._mavsdk.add_any_connection(address)
        except MavsdkError as exc:
            await self.close()
            raise VehicleError("connect", f"cannot open {cfg.address}: {exc}") from None
        system = await self._mavsdk.first_autopilot(timeout_s=cfg.connect_timeout_s)
        if system is None:
            await self.close()
            raise VehicleTimeoutError(
                "connect",
                f"no autopilot heartbeat on {cfg.address} within {cfg.connect_timeout_s:g} s",
            )
        self._system = system
        self._target_system = int(system._system.get_system_id())
        self._action = ActionAsync(system)
        self._direct = MavlinkDirect(system._system)
        self._telemetry = TelemetryAsync(system)
        self._param = ParamAsync(system)
        now = self._clock()
        self._update(
            connected=True,
            autopilot=_autopilot(await system.autopilot_type()),
            t_connection_s=now,
        )
        await self._request_rates()
        self._start_watchers()

    async def _request_rates(self) -> None:
        tel = self._telemetry
        if tel is None:
            raise VehicleLinkLostError("telemetry rates", "not connected")
        fast, slow = self._cfg.telemetry_rate_hz, self._cfg.telemetry_slow_rate_hz
        for name, rate in (
            ("position", fast),
            ("attitude_euler", fast),
            ("velocity_ned", fast),
            ("in_air", slow),
            ("landed_state", slow),
            ("battery", slow),
            ("home", slow),
            ("health", slow),
        ):
            setter = getattr(tel, f"set_rate_{name}")
            try:
                await self._call(f"telemetry.set_rate_{name}", functools.partial(setter, rate), 3.0)
            except VehicleError as exc:  # PX4 sends most of these anyway; note and go on
                log.info("could not set %s rate: %s", name, exc)
        if self._cfg.position_source == "local":  # GPS-denied: LOCAL_POSITION_NED carries it all
            try:
                await self._call(
                    "telemetry.set_rate_position_velocity_ned",
                    lambda: tel.set_rate_position_velocity_ned(fast),
                    3.0,
                )
            except VehicleError as exc:
                log.info("could not set position_velocity_ned rate: %s", exc)

    def _start_watchers(self) -> None:
        tel, system = self._telemetry, self._system
        if tel is None or system is None:
            raise VehicleLinkLostError("telemetry", "not connected")
        clock = self._clock

        def on_connected(ok: bool) -> None:
            self._update(connected=bool(ok), t_connection_s=clock())

        def on_mode(mode: Any) -> None:
            flight_mode = _flight_mode(mode)
            if flight_mode is not self._tel.flight_mode:
                log.info("flight mode: %s", flight_mode.value)
            self._update(flight_mode=flight_mode, t_mode_s=clock())

        def on_armed(armed: Any) -> None:
            if bool(armed) is not self._tel.armed:
                log.info("armed: %s", bool(armed))
            self._update(armed=bool(armed))

        local = self._cfg.position_source == "local"  # then the global frame is not used at all

        def on_position(pos: Any) -> None:
            if local:
                return
            fields: dict[str, Any] = {
                "relative_altitude_m": float(pos.relative_altitude_m),
                "t_position_s": clock(),
            }
            if self._home is not None:
                north, east = ned_offset_m(pos.latitude_deg, pos.longitude_deg, *self._home)
                fields.update(north_m=north, east_m=east)
            self._update(**fields)

        def on_home(home: Any) -> None:
            if local:
                return
            if math.isfinite(home.latitude_deg) and math.isfinite(home.longitude_deg):
                self._home = (float(home.latitude_deg), float(home.longitude_deg))
                self._update(home_set=True)

        def on_attitude(att: Any) -> None:
            self._update(yaw_deg=float(att.yaw_deg) % 360.0, t_attitude_s=clock())

        def on_velocity(v: Any) -> None:
            if local:
                return
            velocity = (float(v.north_m_s), float(v.east_m_s), float(v.down_m_s))
            self._update(velocity_ned_m_s=velocity)

        def on_health(health: Any) -> None:
            self._health = health
            ok = bool(health.is_global_position_ok and health.is_local_position_ok)
            if local:
                ok = bool(health.is_local_position_ok) or self._local_position_fresh()
            self._update(health_ok=ok, armable=bool(health.is_armable))

        def on_battery(bat: Any) -> None:
            self._update(battery_remaining=float(bat.remaining_percent) / 100.0)

        def on_text(text: Any) -> None:
            log.info("autopilot: %s", text.text)  # its own words, for the service log
            self._texts = (self._texts + [str(text.text)])[-10:]
            self._update(status_texts=tuple(self._texts))

        self._watch("connection", system.is_connected_state, on_connected)
        self._watch("flight_mode", tel.subscribe_flight_mode, on_mode)
        self._watch("armed", tel.subscribe_armed, on_armed)
        self._watch("in_air", tel.subscribe_in_air, lambda v: self._update(in_air=bool(v)))
        self._watch("home", tel.subscribe_home, on_home)
        self._watch("position", tel.subscribe_position, on_position)
        self._watch("attitude", tel.subscribe_attitude_euler, on_attitude)
        self._watch("velocity", tel.subscribe_velocity_ned, on_velocity)
        self._watch("health", tel.subscribe_health, on_health)
        self._watch("battery", tel.subscribe_battery, on_battery)
        self._watch("status_text", tel.subscribe_status_text, on_text)
        if local:
            local_stream = tel.subscribe_position_velocity_ned
            self._watch("position_velocity_ned", local_stream, self._on_local_position)

    def _on_local_position(self, pv: Any) -> None:
        """link.position_source local: north/east/height relative to where the vehicle armed (the
        home follows the vehicle until it arms or is in the air, as PX4 sets home on arming)."""
        p, v = pv.position, pv.velocity
        here = (float(p.north_m), float(p.east_m), float(p.down_m))
        if not all(math.isfinite(x) for x in here):
            return  # no valid local estimate: t_position_s does not advance, so it goes stale
        if self._local_home is None or not (self._tel.armed or self._tel.in_air):
            self._local_home = here
        home_n, home_e, home_d = self._local_home
        self._update(
            north_m=here[0] - home_n,
            east_m=here[1] - home_e,
            relative_altitude_m=home_d - here[2],
            velocity_ned_m_s=(float(v.north_m_s), float(v.east_m_s), float(v.down_m_s)),
            home_set=True,
            t_position_s=self._clock(),
        )

    def _local_position_fresh(self, max_age_s: float = 1.0) -> bool:
        return self._local_home is not None and (
            self._clock() - self._tel.t_position_s <= max_age_s
        )

    def telemetry(self) -> TelemetrySnapshot:
        return self._tel

    async def _wait_for(self, predicate: Callable[[], bool], timeout_s: float) -> bool:
        try:
            async with asyncio.timeout(timeout_s):
                while not predicate():
                    await self._changed.wait()
        except TimeoutError:
            return predicate()
        return True

    async def wait_healthy(self) -> None:
        cfg = self._cfg

        def missing() -> list[str]:
            h = self._health
            out = []
            if h is None:
                return ["health telemetry (none received; stream rates?)"]
            if not h.is_global_position_ok:
                out.append("global position")
            if not h.is_local_position_ok:
                out.append("local position")
            if cfg.require_home and (not h.is_home_position_ok or self._home is None):
                out.append("home position")
            # A vehicle disarmed in a mode it cannot arm in (PX4 after a landing flown from
            # OFFBOARD) reports not armable; arm() selects an armable mode first.
            tel = self._tel
            in_armable_mode = mode_before_arming(tel.autopilot, tel.flight_mode) is None
            if not h.is_armable and (in_armable_mode or tel.armed):
                out.append(
                    "pre-arm checks (is_armable; the autopilot's status texts say which: "
                    f"{self._last_text()!r})"
                )
            return out

        if cfg.position_source == "local":
            missing_now = self._without_global_position(missing)
        else:
            missing_now = missing
        if not await self._wait_for(lambda: not missing_now(), cfg.health_timeout_s):
            absent = missing_now()
            hint = "; without GPS set link.position_source: local" if (
                "global position" in absent) else ""
            raise VehicleTimeoutError(
                "wait_healthy",
                f"not healthy after {cfg.health_timeout_s:g} s; missing: {', '.join(absent)}{hint}",
            )

    def _without_global_position(self, missing: Callable[[], list[str]]) -> Callable[[], list[str]]:
        """link.position_source local (GPS-denied): neither a global position nor a home position
        is needed, nor MAVSDK's local-position flag (it follows SYS_STATUS bits some autopilots
        never set); a fresh LOCAL_POSITION_NED is the evidence. The other checks stay."""
        not_needed = ("global position", "local position", "home position")

        def local_missing() -> list[str]:
            out = [m for m in missing() if m not in not_needed]
            if not self._local_position_fresh():
                out.insert(0, "local position (no fresh LOCAL_POSITION_NED; "
                              "link.position_source is local)")
            return out

        return local_missing

    async def read_params(self, names: tuple[str, ...]) -> dict[str, float | None]:
        param = self._param
        if param is None or self._closed:
            raise VehicleLinkLostError("read_params", "not connected (call connect() first)")
        out: dict[str, float | None] = {}
        timeout_s = self._cfg.command_timeout_s
        for name in names:
            value: float | None = None
            for getter in (param.get_param_float, param.get_param_int):
                try:
                    read = functools.partial(getter, name)
                    value = float(await self._call(f"param {name}", read, timeout_s))
                    break
                except VehicleRejectedError as exc:
                    if exc.result in ("WRONG_TYPE", "TYPE_MISMATCH"):
                        continue
                    break  # DOES_NOT_EXIST and friends: report as missing
            out[name] = value
        return out

    async def write_param(self, name: str, value: float) -> None:
        """Set one autopilot parameter (float, or int when the autopilot says it is one)."""
        param = self._param
        if param is None or self._closed:
            raise VehicleLinkLostError("write_param", "not connected (call connect() first)")
        timeout_s = self._cfg.command_timeout_s
        try:
            await self._call(
                f"param {name}", lambda: param.set_param_float(name, float(value)), timeout_s
            )
        except VehicleRejectedError as exc:
            if exc.result not in ("WRONG_TYPE", "TYPE_MISMATCH"):
                raise
            await self._call(
                f"param {name}", lambda: param.set_param_int(name, int(round(value))), timeout_s
            )

    # --- commands ------------------------------------------------------------------------------

    async def arm(self) -> None:
        """Arm, and return once the heartbeat shows armed.

        First leaves a mode the autopilot cannot arm in (PX4: OFFBOARD, RTL, LAND... -> HOLD;
        ArduCopter: anything but GUIDED -> GUIDED, never BRAKE). Refusals are retried until
        ``arm_timeout_s`` (ArduCopter accepts arming some seconds after its pre-arm bit turns
        healthy); the last refusal names the autopilot's own words (its newest status text).
        """
        self._connected_parts("arm")
        cfg = self._cfg
        if self._tel.armed:
            return
        deadline = time.monotonic() + cfg.arm_timeout_s
        while True:
            try:
                await self._select_armable_mode()
                await self._command("arm", MAV_CMD_COMPONENT_ARM_DISARM, (1.0,))
                break
            except (VehicleRejectedError, VehicleTimeoutError) as exc:
                if exc.result not in _ARM_RETRY_RESULTS or time.monotonic() + 2.0 > deadline:
                    raise type(exc)(
                        "arm",
                        f"the autopilot did not arm (retried up to link.arm_timeout_s = "
                        f"{cfg.arm_timeout_s:g} s); last answer: {exc}. Check its pre-arm messages "
                        "(status texts: `companion status`, or a ground station) and that it is "
                        "on the ground in a mode it arms in",
                        exc.result,
                    ) from None
                log.info("arming refused (%s); retrying", exc.result)
                await asyncio.sleep(2.0)
        confirm_s = max(ARMED_CONFIRM_S, min(deadline - time.monotonic(), cfg.command_timeout_s))
        if not await self._wait_for(lambda: self._tel.armed, confirm_s):
            raise VehicleTimeoutError(
                "arm",
                f"the autopilot accepted arming but its heartbeat did not show armed within "
                f"{confirm_s:g} s (mode {self._tel.flight_mode.value}; "
                f"last status text: {self._last_text()!r})",
            )

    async def _select_armable_mode(self) -> None:
        mode = mode_before_arming(self._tel.autopilot, self._tel.flight_mode)
        if mode is not None:
            log.info(
                "selecting %s before arming (the vehicle is in %s)",
                mode.value, self._tel.flight_mode.value,
            )
            await self._set_mode("arm: select mode", mode, confirm=True)

    async def takeoff(self, altitude_m: float) -> None:
        action, _direct = self._connected_parts("takeoff")
        cfg = self._cfg
        await self._call(
            "set_takeoff_altitude",
            lambda: action.set_takeoff_altitude(float(altitude_m)),
            cfg.command_timeout_s,
        )
        try:
            await self._call("takeoff", action.takeoff, cfg.command_timeout_s)
        except VehicleRejectedError as exc:
            raise VehicleRejectedError(
                "takeoff",
                f"the autopilot refused ({exc.result}; mode {self._tel.flight_mode.value}, "
                f"armed {self._tel.armed}, in_air {self._tel.in_air}); it said: "
                f"{self._last_text()!r}",
                exc.result,
            ) from None
        reached = await self._wait_for(
            lambda: self._tel.in_air and self._tel.relative_altitude_m >= 0.9 * altitude_m,
            cfg.takeoff_timeout_s,
        )
        if not reached:
            raise VehicleTimeoutError(
                "takeoff",
                f"not at {altitude_m:g} m within {cfg.takeoff_timeout_s:g} s "
                f"(altitude {self._tel.relative_altitude_m:.1f} m, in_air {self._tel.in_air})",
            )

    def _send_setpoint(self, operation: str, command: VelocityCommand) -> None:
        """Put exactly one SET_POSITION_TARGET_LOCAL_NED on the wire (no re-send timer)."""
        with self._direct_lock:
            direct = self._direct
            if direct is None or self._closed:
                raise VehicleLinkLostError(operation, "not connected")
            try:
                fields = velocity_body_setpoint(
                    self._target_system, command, int((time.monotonic() - self._t0) * 1000)
                )
            except ValueError as exc:
                raise VehicleRejectedError(operation, str(exc), "INVALID_SETPOINT") from None
            message = MavlinkMessage(
                "SET_POSITION_TARGET_LOCAL_NED", 0, 0, self._target_system, 1, fields
            )
            try:
                direct.send_message(message)
            except MavsdkError as exc:
                raise self._typed(operation, exc) from None

    async def set_velocity_body(self, command: VelocityCommand) -> None:
        # One native send of one message: no thread hop needed.
        self._send_setpoint("set_velocity_body", command)

    def zero_velocity_threadsafe(self) -> None:
        # Called from the setpoint watchdog's thread while the event loop may be stuck. Nothing
        # re-sends our setpoints any more, but ArduCopter keeps the last velocity for
        # GUID_TIMEOUT (3 s) and PX4 for COM_OF_LOSS_T: one zero makes that harmless.
        with contextlib.suppress(VehicleError):
            self._send_setpoint("zero_velocity", VelocityCommand.zero())

    async def stop_setpoints(self) -> None:
        # The stream is ours alone (one message per set_velocity_body call): when the service
        # stops calling, nothing more goes out. Nothing to end, nothing sent.
        return

    async def start_offboard(self) -> None:
        """PX4 OFFBOARD / ArduCopter GUIDED (DO_SET_MODE; PX4 denies it without a setpoint
        stream: ``COMMAND_DENIED``). The service confirms the mode from the heartbeat."""
        await self._set_mode("offboard.start", TargetMode.OFFBOARD, confirm=False)

    async def hold(self) -> None:
        """PX4 HOLD (AUTO.LOITER), ArduCopter BRAKE (what MAVSDK's ``offboard.stop()`` selects)."""
        await self._set_mode("hold", TargetMode.HOLD, confirm=False)

    async def land(self) -> None:
        action, _direct = self._connected_parts("land")
        await self._call("land", action.land, self._cfg.command_timeout_s)

    async def return_to_launch(self) -> None:
        action, _direct = self._connected_parts("return_to_launch")
        await self._call("return_to_launch", action.return_to_launch, self._cfg.command_timeout_s)

    async def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        for task in list(self._tasks):
            task.cancel()
        for task in list(self._tasks):
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await task
        with self._direct_lock:
            direct, self._direct = self._direct, None
        if direct is not None:
            direct.destroy()
        mavsdk, self._mavsdk = self._mavsdk, None
        if mavsdk is not None:
            mavsdk.destroy()
        if self._relay is not None:
            self._relay.close()
        self._update(connected=False)

    def link_security(self) -> RelayStatus | None:
        """The relay's view (locked source, signing, security events); None without a relay."""
        return None if self._relay is None else self._relay.status()
