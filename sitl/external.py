"""A camera world that follows an external vehicle: real PX4 / ArduCopter SITL instead of our
simulated autopilot.

The world, the synthetic camera and the ground truth are posed from the firmware's own telemetry
on a second MAVLink link (PX4's GCS port, ArduCopter's ``--serial1``): LOCAL_POSITION_NED and
ATTITUDE (asked for at 30 Hz), the HEARTBEAT (polled at 10 Hz: mode and armed flag) and
EXTENDED_SYS_STATE (landed state). The link is only watched: it never sends a HEARTBEAT (the
firmware must not take it for a ground station) and never commands anything.

Frames: the scenario's world NED frame is tied to the firmware's local frame at the first pose
received: that local point is the scenario's start position and the firmware's heading there is
the scenario's start heading (a rotation about the vertical), so the targets sit in the
firmware's local frame where the scenario puts them relative to the vehicle. Each frame is
rendered at the pose of its capture time: the newest sample, carried forward by its velocity to
that instant (at most 0.2 s). The truth file has the same records as the simulated vehicle's
(``start``, ``state``, ``targets``, ``target_reached``, ``mode_change``, ``armed``/``disarmed``,
``takeoff``/``touchdown``, ``stop``); the firmware's own failsafes show as mode changes with
source ``autopilot``. Vehicle faults are not available (the camera ones are).

Never imports ``companion`` (as the rest of ``sitl``).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import time
from collections.abc import AsyncIterator
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sitl.autopilot.modes import ARDUCOPTER_MODES, PX4_MODES
from sitl.pose import Pose

log = logging.getLogger(__name__)

M = mavlink
LOOPBACK = "127.0.0.1"
POSE_RATE_HZ = 30.0
HEARTBEAT_POLL_S = 0.1
MAX_EXTRAPOLATION_S = 0.2
STATE_RATE_HZ = 10.0
#: EXTENDED_SYS_STATE.landed_state values that mean airborne.
_IN_AIR = {M.MAV_LANDED_STATE_IN_AIR, M.MAV_LANDED_STATE_TAKEOFF, M.MAV_LANDED_STATE_LANDING}


def parse_follow(spec: str) -> tuple[str, int]:
    """``listen:PORT`` (the firmware sends there: ArduCopter ``--serial1 udpclient``) or
    ``send:PORT`` (the firmware listens there: PX4's GCS port); ValueError otherwise."""
    how, _, port = spec.partition(":")
    if how not in ("listen", "send") or not port.isdigit() or not 0 < int(port) < 65536:
        raise ValueError(
            f"--follow {spec!r}: expected listen:PORT (the firmware sends to PORT, e.g. "
            "ArduCopter --serial1 udpclient:127.0.0.1:PORT) or send:PORT (the firmware listens "
            "on PORT, e.g. PX4's GCS port 18570+N)"
        )
    return how, int(port)


def mode_name(autopilot: str, custom_mode: int) -> str:
    """The firmware's mode name (as the personas name them) from HEARTBEAT.custom_mode."""
    if autopilot == "px4":
        main, sub = (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF
        key = main << 16 | ((sub << 24) if main == 4 else 0)
        table = {m.custom_mode: m.name for m in PX4_MODES}
        return table.get(key, f"PX4_{main}_{sub}")
    table = {m.custom_mode: m.name for m in ARDUCOPTER_MODES}
    return table.get(custom_mode, f"MODE_{custom_mode}")


@dataclass
class _Sample:
    t_s: float  # monotonic, when received
    value: tuple[float, ...]


@dataclass
class ExternalVehicle(asyncio.DatagramProtocol):
    """What the firmware says about itself, in the scenario's world frame."""

    autopilot: str
    start_ned_m: tuple[float, float, float]
    start_yaw_deg: float
    peer: tuple[str, int] | None = None
    target_system: int | None = None
    armed: bool = False
    mode_name: str = "UNKNOWN"
    landed_state: int | None = None
    battery_remaining_frac: float = math.nan
    position: _Sample | None = None  # local NED x, y, z, vx, vy, vz
    attitude: _Sample | None = None  # roll, pitch, yaw (deg)
    received: int = 0
    _origin_local: tuple[float, float] | None = None
    _yaw_offset_deg: float | None = None
    transport: Any = field(default=None, repr=False)
    mav: Any = field(default=None, repr=False)
    #: Set once :attr:`ready` (frames tied and the autopilot's system id known).
    became_ready: asyncio.Event = field(default_factory=asyncio.Event, repr=False)

    def __post_init__(self) -> None:
        self.mav = M.MAVLink(None, srcSystem=252, srcComponent=M.MAV_COMP_ID_ONBOARD_COMPUTER)

    # --- MAVLink in ----------------------------------------------------------------------------

    def connection_made(self, transport: Any) -> None:
        self.transport = transport

    def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:
        if self.peer is None:
            self.peer = addr
        parser = M.MAVLink(None)
        parser.robust_parsing = True
        now = time.monotonic()
        for msg in parser.parse_buffer(data) or []:
            if msg.get_type() == "BAD_DATA" or msg.get_srcComponent() != 1:
                continue
            self.received += 1
            self._on(msg, now)
        if self.ready:
            self.became_ready.set()

    def _on(self, msg: Any, now: float) -> None:
        kind = msg.get_type()
        if kind == "HEARTBEAT":
            self.target_system = msg.get_srcSystem()
            self.armed = bool(msg.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
            self.mode_name = mode_name(self.autopilot, int(msg.custom_mode))
        elif kind == "LOCAL_POSITION_NED":
            self.position = _Sample(
                now, (msg.x, msg.y, msg.z, msg.vx, msg.vy, msg.vz)
            )
        elif kind == "ATTITUDE":
            self.attitude = _Sample(
                now, tuple(math.degrees(v) for v in (msg.roll, msg.pitch, msg.yaw))
            )
            if self._yaw_offset_deg is None and self.position is not None:
                self._tie_frames()
        elif kind == "EXTENDED_SYS_STATE":
            self.landed_state = int(msg.landed_state)
        elif kind == "BATTERY_STATUS" and msg.battery_remaining >= 0:
            self.battery_remaining_frac = msg.battery_remaining / 100.0

    def _tie_frames(self) -> None:
        if self.position is None or self.attitude is None:
            raise RuntimeError("_tie_frames before the first position and attitude")
        self._origin_local = (self.position.value[0], self.position.value[1])
        self._yaw_offset_deg = self.start_yaw_deg - self.attitude.value[2]

    # --- MAVLink out ---------------------------------------------------------------------------

    def send(self, msg: Any) -> None:
        if self.transport is not None and self.peer is not None:
            self.transport.sendto(msg.pack(self.mav), self.peer)

    def _command(self, command: int, *params: float) -> None:
        values = list(params) + [0.0] * (7 - len(params))
        self.send(self.mav.command_long_encode(self.target_system or 1, 1, command, 0, *values))

    def request_streams(self) -> None:
        interval_us = 1e6 / POSE_RATE_HZ
        for msg_id, us in (
            (M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, interval_us),
            (M.MAVLINK_MSG_ID_ATTITUDE, interval_us),
            (M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, 5e5),
            (M.MAVLINK_MSG_ID_BATTERY_STATUS, 1e6),
        ):
            self._command(M.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, us)

    def poll_heartbeat(self) -> None:
        self._command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_HEARTBEAT)

    # --- views ---------------------------------------------------------------------------------

    @property
    def ready(self) -> bool:
        return self._yaw_offset_deg is not None and self.target_system is not None

    @property
    def in_air(self) -> bool:
        if self.landed_state is not None and self.landed_state != M.MAV_LANDED_STATE_UNDEFINED:
            return self.landed_state in _IN_AIR
        return self.armed and self.pose().position_ned_m[2] < self.start_ned_m[2] - 0.3

    def _to_world(self, north: float, east: float) -> tuple[float, float]:
        if self._origin_local is None or self._yaw_offset_deg is None:
            raise RuntimeError("_to_world before the frames were tied (no position yet)")
        dn, de = north - self._origin_local[0], east - self._origin_local[1]
        c, s = math.cos(math.radians(self._yaw_offset_deg)), math.sin(
            math.radians(self._yaw_offset_deg)
        )
        return self.start_ned_m[0] + c * dn - s * de, self.start_ned_m[1] + s * dn + c * de

    def velocity_ned_m_s(self) -> tuple[float, float, float]:
        if self.position is None or self._yaw_offset_deg is None:
            return (0.0, 0.0, 0.0)
        vx, vy, vz = self.position.value[3:6]
        c, s = math.cos(math.radians(self._yaw_offset_deg)), math.sin(
            math.radians(self._yaw_offset_deg)
        )
        return (c * vx - s * vy, s * vx + c * vy, vz)

    def pose(self) -> Pose:
        """The pose now (the newest sample carried forward by its velocity), world frame."""
        if self.position is None or self.attitude is None or self._yaw_offset_deg is None:
            return Pose(self.start_ned_m, self.start_yaw_deg)
        x, y, z, vx, vy, vz = self.position.value
        dt = min(MAX_EXTRAPOLATION_S, max(0.0, time.monotonic() - self.position.t_s))
        north, east = self._to_world(x + vx * dt, y + vy * dt)
        down = self.start_ned_m[2] + z + vz * dt
        roll, pitch, yaw = self.attitude.value
        return Pose(
            (north, east, down),
            (yaw + self._yaw_offset_deg) % 360.0,
            pitch_deg=pitch,
            roll_deg=roll,
        )


@dataclass
class FollowSitl:
    """A running follow-mode world (the counterpart of :class:`sitl.runner.Sitl`)."""

    options: Any
    scenario: Any
    vehicle: ExternalVehicle
    truth_path: Any
    control_port: int
    camera_url: str | None
    follow: str
    started_s: float = field(default_factory=time.monotonic)

    def t_s(self) -> float:
        return time.monotonic() - self.started_s

    def ready_info(self) -> dict[str, Any]:
        return {
            "ready": True,
            "scenario": self.scenario.name,
            "autopilot": self.vehicle.autopilot,
            "follow": self.follow,
            "mavlink_url": None,
            "mavlink_port": None,
            "bind_port": None,
            "camera_url": self.camera_url,
            "control_port": self.control_port,
            "truth_path": str(self.truth_path),
        }

    def status(self) -> dict[str, Any]:
        v = self.vehicle
        return {
            "t_s": round(self.t_s(), 4),
            "mode": v.mode_name,
            "armed": v.armed,
            "in_air": v.in_air,
            "position_ned_m": [round(float(x), 4) for x in v.pose().position_ned_m],
            "yaw_deg": round(v.pose().yaw_deg, 3),
            "battery_percent": None,
            "link_up": True,
            "active_faults": [],
        }


async def _talk(vehicle: ExternalVehicle) -> None:
    """Ask for the streams (again every 2 s until they come) and poll the heartbeat."""
    last_request = -math.inf
    while True:
        now = time.monotonic()
        fresh = vehicle.position is not None and now - vehicle.position.t_s < 0.5
        if vehicle.peer is not None and (not fresh and now - last_request > 2.0):
            vehicle.request_streams()
            last_request = now
        vehicle.poll_heartbeat()
        await asyncio.sleep(HEARTBEAT_POLL_S)


async def _truth_loop(world_sitl: FollowSitl, world: Any, truth: Any) -> None:
    v = world_sitl.vehicle
    reached: set[str] = set()
    previous: dict[str, Any] = {"mode": None, "armed": False, "in_air": False}
    period = 1.0 / STATE_RATE_HZ
    while True:
        t = round(world_sitl.t_s(), 4)
        pose = v.pose()
        p = np.array(pose.position_ned_m)
        in_air = v.in_air
        if v.mode_name != previous["mode"]:
            truth.write(
                "mode_change",
                {"t_s": t, "mode": v.mode_name, "previous": previous["mode"],
                 "source": "autopilot", "reason": "heartbeat"},
            )
        if v.armed != previous["armed"]:
            truth.write("armed" if v.armed else "disarmed",
                        {"t_s": t} if v.armed else {"t_s": t, "reason": "firmware"})
        if in_air != previous["in_air"]:
            truth.write("takeoff" if in_air else "touchdown", {"t_s": t})
        previous = {"mode": v.mode_name, "armed": v.armed, "in_air": in_air}
        battery = v.battery_remaining_frac
        truth.write(
            "state",
            {
                "t_s": t,
                "position_ned_m": [round(float(x), 4) for x in p],
                "velocity_ned_m_s": [round(float(x), 4) for x in v.velocity_ned_m_s()],
                "yaw_deg": round(pose.yaw_deg, 3),
                "pitch_deg": round(pose.pitch_deg, 3),
                "roll_deg": round(pose.roll_deg, 3),
                "armed": v.armed,
                "mode": v.mode_name,
                "in_air": in_air,
                "battery_percent": None if math.isnan(battery) else round(100 * battery, 1),
                "setpoint_count": None,
                "setpoint_rate_hz": None,
                "last_setpoint_t_s": None,
                "link_up": v.position is not None and time.monotonic() - v.position.t_s < 1.0,
            },
        )
        targets = world.targets_at(t)
        if targets:
            truth.write(
                "targets",
                {"t_s": t, "targets": [{"id": tg.id, "position_ned_m": list(tg.position_ned_m)}
                                       for tg in targets]},
            )
        if in_air:
            for tg in targets:
                if tg.id in reached:
                    continue
                d = float(np.linalg.norm(p - np.array(tg.position_ned_m)))
                if d <= tg.reach_radius_m:
                    reached.add(tg.id)
                    world.mark_reached(tg.id, t)
                    truth.write(
                        "target_reached", {"t_s": t, "id": tg.id, "distance_m": round(d, 3)}
                    )
        await asyncio.sleep(period)


class _Unlinked:
    """Stands in for the MAVLink endpoint's switches (never reached: vehicle faults refused)."""

    rx_up = True
    tx_up = True


class _NoVehicle:
    def pilot_switch(self, mode_name: str | None = None) -> Any:
        raise AssertionError("vehicle faults are refused in follow mode")

    def drain_battery_to(self, remaining_frac: float) -> None:
        raise AssertionError("vehicle faults are refused in follow mode")


def _follow_faults(clock: Any, events: Any, camera: Any) -> Any:
    from sitl.faults import CAMERA_FAULTS, FaultError, FaultInjector

    class FollowFaults(FaultInjector):
        """Camera faults only: the vehicle is real firmware (use a MAVLink relay, a ground
        station or the firmware's own shell for link loss, mode switches or the battery)."""

        def schedule(self, fault: Any) -> None:
            if fault.kind not in CAMERA_FAULTS:
                raise FaultError(
                    f"{fault.kind}: not available when following real firmware; allowed: "
                    f"{', '.join(sorted(CAMERA_FAULTS))}"
                )
            super().schedule(fault)

    return FollowFaults(_Unlinked(), _NoVehicle(), (), clock, events, camera)


@contextlib.asynccontextmanager
async def run_follow(options: Any, scenario: Any = None) -> AsyncIterator[FollowSitl]:
    """The world, camera and truth posed from the external vehicle of ``options.follow``,
    for the duration of the block. Ready once the first pose has arrived (SitlError after
    30 s without one)."""
    from sitl.camera import CameraLoop
    from sitl.render import Renderer
    from sitl.runner import SitlError, _Clock
    from sitl.scenario import ScenarioError, load_scenario
    from sitl.stream import MjpegServer
    from sitl.truth import TruthWriter
    from sitl.world import World

    if scenario is None:
        try:
            scenario = load_scenario(options.scenario)
        except ScenarioError as exc:
            raise SitlError(str(exc)) from None
    try:
        how, port = parse_follow(options.follow)
    except ValueError as exc:
        raise SitlError(str(exc)) from None
    autopilot = options.autopilot or scenario.autopilot
    v = scenario.vehicle
    vehicle = ExternalVehicle(autopilot, tuple(v.start_ned_m), float(v.start_yaw_deg))
    loop = asyncio.get_running_loop()
    local = (LOOPBACK, port) if how == "listen" else (LOOPBACK, 0)
    if how == "send":
        vehicle.peer = (LOOPBACK, port)
    try:
        transport, _ = await loop.create_datagram_endpoint(lambda: vehicle, local_addr=local)
    except OSError as exc:
        raise SitlError(
            f"cannot bind UDP {local[0]}:{local[1]} to follow the vehicle: {exc}"
        ) from None
    truth = TruthWriter(options.truth())
    clock = _Clock()
    server = None
    control = None
    talker = asyncio.create_task(_talk(vehicle), name="follow-talk")
    try:
        try:
            async with asyncio.timeout(30.0):
                await vehicle.became_ready.wait()
        except TimeoutError:
            raise SitlError(
                f"no pose from the vehicle on {options.follow} within 30 s "
                f"({vehicle.received} messages heard)"
            ) from None
        world = World(scenario)
        seed = scenario.seed if options.seed is None else options.seed
        camera_loop = None
        camera_url = None
        if options.camera:
            server = MjpegServer(
                LOOPBACK, options.port("camera_port"), jpeg_quality=scenario.camera.jpeg_quality
            )
            camera_loop = CameraLoop(
                scenario.camera, Renderer(scenario.camera, world), server, vehicle.pose, clock,
                rng=np.random.default_rng([seed, 1]),
            )
            try:
                await server.start()
            except OSError as exc:
                raise SitlError(f"cannot bind camera TCP: {exc}") from None
            camera_url = server.url
        from sitl.control import ControlServer
        from sitl.runner import _CameraFaults

        ref: list[FollowSitl] = []
        faults = _follow_faults(
            clock, truth.write, _CameraFaults(camera_loop) if camera_loop is not None else None
        )
        control = ControlServer(faults, lambda: ref[0].status(), port=options.port("control_port"))
        try:
            await control.start()
        except OSError as exc:
            raise SitlError(f"cannot bind control TCP: {exc}") from None
        sitl = FollowSitl(options, scenario, vehicle, truth.path, control.port, camera_url,
                          options.follow)
        ref.append(sitl)
        clock.restart()
        sitl.started_s = time.monotonic()
        truth.write(
            "start",
            {"t_s": 0.0, "scenario": scenario.name, "autopilot": autopilot, "seed": seed,
             "home_ned_m": list(vehicle.start_ned_m),
             **{k: val for k, val in sitl.ready_info().items() if k != "ready"}},
        )
        async with asyncio.TaskGroup() as tg:
            tasks = [
                tg.create_task(_truth_loop(sitl, world, truth)),
                tg.create_task(faults.run()),
            ]
            if camera_loop is not None:
                tasks.append(tg.create_task(camera_loop.run()))
            try:
                yield sitl
            finally:
                truth.write("stop", {"t_s": round(sitl.t_s(), 4), "reason": "shutdown"})
                for task in tasks:
                    task.cancel()
    finally:
        talker.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await talker
        if control is not None:
            await control.close()
        if server is not None:
            with contextlib.suppress(Exception):
                await server.stop()
        transport.close()
        truth.close()
