"""Assembles one SITL run: simulated autopilot + world + camera + faults + truth + control.

``async with run_sitl(SitlOptions(...)) as sitl:`` starts everything, binds every socket, and
yields a :class:`Sitl` handle; leaving the block shuts it all down and closes the truth file.
``python -m sitl`` / ``companion sitl`` wrap the same context manager (:func:`serve`).

Ports (loopback only), for instance N: the vehicle binds UDP 14580+N and sends to 14540+N
(MAVSDK: ``udpin://127.0.0.1:14540+N``), the camera serves
``http://127.0.0.1:5600+N/stream.mjpg``, the control endpoint listens on TCP 14600+N. Explicit
ports override; port 0 (bind, camera, control) means "any free port", reported in the ready
line.
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import logging
import math
import time
from collections.abc import AsyncIterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

from sitl.autopilot.ardupilot import ArduCopter
from sitl.autopilot.flavour import Flavour
from sitl.autopilot.link import LOOPBACK, MavlinkEndpoint
from sitl.autopilot.px4 import Px4
from sitl.autopilot.vehicle import AutopilotConfig, SimulatedAutopilot
from sitl.faults import ALL_FAULTS, Fault, FaultError, FaultInjector
from sitl.signing import SigningKeyError, load_signing_key
from sitl.truth import TruthWriter

log = logging.getLogger(__name__)

DEFAULT_SCENARIO = "sym2"
MAVLINK_BASE_PORT = 14540
BIND_BASE_PORT = 14580
CAMERA_BASE_PORT = 5600
CONTROL_BASE_PORT = 14600
STATE_RATE_HZ = 10.0
MAX_INSTANCE = BIND_BASE_PORT - MAVLINK_BASE_PORT - 1  # 39


class SitlError(RuntimeError):
    """The SITL could not start as asked (bad option, port in use, bad scenario)."""


@dataclass(frozen=True)
class SitlOptions:
    """How to run. ``None`` ports derive from ``instance``; 0 means any free port."""

    scenario: str = DEFAULT_SCENARIO
    autopilot: Literal["px4", "ardupilot"] | None = None  # None: the scenario's
    instance: int = 0
    mavlink_port: int | None = None  # where the vehicle sends (MAVSDK listens there)
    bind_port: int | None = None  # where the vehicle listens
    camera_port: int | None = None
    control_port: int | None = None
    rtp_port: int | None = None  # also send the camera as H.264 RTP to UDP 127.0.0.1:N (RTCP N+1)
    truth_path: Path | None = None  # default out/sitl/truth-<instance>.jsonl
    signing_key: Path | None = None  # MAVLink 2 signing key file (sitl.signing); None: unsigned
    seed: int | None = None  # None: the scenario's
    camera: bool = True
    arming_delay_s: float = 0.0  # arming refused for this long after start
    # Follow an external vehicle (real firmware) instead of simulating one: "listen:PORT" or
    # "send:PORT" (sitl.external); the MAVLink port options are then unused.
    follow: str | None = None

    def __post_init__(self) -> None:
        if not (math.isfinite(self.arming_delay_s) and self.arming_delay_s >= 0):
            raise SitlError(f"arming_delay_s must be >= 0, got {self.arming_delay_s}")
        if not 0 <= self.instance <= MAX_INSTANCE:
            # From 40 on, instance N would send to 14540+N = 14580+(N-40): another instance's
            # vehicle.
            raise SitlError(
                f"instance must be 0-{MAX_INSTANCE} (ports 14540+N and 14580+N must not "
                f"overlap), got {self.instance}"
            )
        if self.autopilot not in (None, "px4", "ardupilot"):
            raise SitlError(f"autopilot must be 'px4' or 'ardupilot', got {self.autopilot!r}")
        if self.rtp_port is not None and not 1 <= self.rtp_port <= 65534:
            raise SitlError(f"rtp_port must be 1-65534 (RTCP on rtp_port + 1), got {self.rtp_port}")
        for name in ("mavlink_port", "bind_port", "camera_port", "control_port"):
            port = getattr(self, name)
            if port is not None and not 0 <= port <= 65535:
                raise SitlError(f"{name} must be 0-65535, got {port}")
        if self.mavlink_port == 0:
            raise SitlError("mavlink_port must be a real port (where MAVSDK listens), not 0")

    def port(self, name: str) -> int:
        explicit = getattr(self, name)
        if explicit is not None:
            return int(explicit)
        base = {
            "mavlink_port": MAVLINK_BASE_PORT,
            "bind_port": BIND_BASE_PORT,
            "camera_port": CAMERA_BASE_PORT,
            "control_port": CONTROL_BASE_PORT,
        }[name]
        return base + self.instance

    def truth(self) -> Path:
        return self.truth_path or Path("out") / "sitl" / f"truth-{self.instance}.jsonl"


def make_flavour(name: str) -> Flavour:
    if name == "px4":
        return Px4()
    if name == "ardupilot":
        return ArduCopter()
    raise SitlError(f"unknown autopilot {name!r}; allowed: px4, ardupilot")


class _Clock:
    """SITL time: monotonic seconds since :meth:`restart` (the start of the run)."""

    def __init__(self) -> None:
        self._origin = time.monotonic()

    def restart(self) -> None:
        self._origin = time.monotonic()

    def __call__(self) -> float:
        return time.monotonic() - self._origin


@dataclass
class Sitl:
    """A running SITL. ``ready_info()`` is what the ready line carries."""

    options: SitlOptions
    scenario: Any
    autopilot: SimulatedAutopilot
    endpoint: MavlinkEndpoint
    faults: FaultInjector
    truth_path: Path
    control_port: int
    camera_url: str | None
    camera: Any = None  # the camera loop (None with camera=False)
    _clock: _Clock = field(default_factory=lambda: _Clock())

    def t_s(self) -> float:
        """SITL time: monotonic seconds since the run started (scenario time)."""
        return self._clock()

    @property
    def mavlink_url(self) -> str:
        return f"udpin://{LOOPBACK}:{self.endpoint.peer_port}"

    def ready_info(self) -> dict[str, Any]:
        return {
            "ready": True,
            "scenario": self.scenario.name,
            "autopilot": self.autopilot.flavour.name,
            "mavlink_url": self.mavlink_url,
            "mavlink_port": self.endpoint.peer_port,
            "bind_port": self.endpoint.bind_port,
            "camera_url": self.camera_url,
            "control_port": self.control_port,
            "truth_path": str(self.truth_path),
            "signing": self.options.signing_key is not None,
        }

    def status(self) -> dict[str, Any]:
        ap = self.autopilot
        p = ap.state.position_ned_m
        return {
            "t_s": round(self.t_s(), 4),
            "mode": ap.mode.name,
            "armed": ap.armed,
            "in_air": ap.in_air,
            "position_ned_m": [round(float(x), 4) for x in p],
            "yaw_deg": round(ap.state.yaw_deg, 3),
            "battery_percent": round(100 * ap.battery_remaining_frac, 2),
            "link_up": self.endpoint.link_up,
            "active_faults": [f.kind for f in self.faults.active],
        }

    def inject(
        self, kind: str, duration_s: float = 0.0, params: dict[str, Any] | None = None
    ) -> Fault:
        """Apply a fault now (as the control endpoint does)."""
        return self.faults.trigger(kind, duration_s, params)


class _CameraFaults:
    """Adapts the camera loop's ``inject(FaultSpec)`` to :class:`sitl.faults.CameraFaults`."""

    def __init__(self, camera_loop: Any) -> None:
        self._camera = camera_loop

    def _spec(self, fault: Fault) -> Any:
        from sitl.scenario import FaultSpec

        try:
            return FaultSpec.model_validate(
                {"kind": fault.kind, "at_s": fault.at_s, "duration_s": fault.duration_s,
                 "params": fault.params}
            )  # fmt: skip
        except ValueError as exc:
            raise FaultError(f"{fault.kind}: {exc}") from None

    def validate(self, fault: Fault) -> None:
        self._spec(fault)

    def inject(self, fault: Fault) -> None:
        self._camera.inject(self._spec(fault))


@contextlib.asynccontextmanager
async def run_sitl(options: SitlOptions, *, scenario: Any = None) -> AsyncIterator[Sitl]:
    """Run a SITL for the duration of the block. ``scenario``: an already-loaded Scenario
    (otherwise ``options.scenario`` is loaded by name or path)."""
    if scenario is None:
        from sitl.scenario import ScenarioError, load_scenario

        try:
            scenario = load_scenario(options.scenario)
        except ScenarioError as exc:
            raise SitlError(str(exc)) from None
    flavour = make_flavour(options.autopilot or scenario.autopilot)
    seed = scenario.seed if options.seed is None else options.seed
    rng = np.random.default_rng(seed)
    truth = TruthWriter(options.truth())
    clock = _Clock()

    endpoint: MavlinkEndpoint | None = None
    control = None
    server = None
    rtp_sender: Any = None
    try:
        v = scenario.vehicle
        config = AutopilotConfig(
            gps=v.gps,
            start_ned_m=tuple(v.start_ned_m),
            start_yaw_deg=v.start_yaw_deg,
            wind_ned_m_s=tuple(v.wind_ned_m_s),
            velocity_noise_m_s=v.velocity_noise_m_s,
            battery_capacity_s=v.battery_capacity_s,
            arming_delay_s=options.arming_delay_s,
            # PX4 SITL: MAV_SYS_ID = instance + 1; ArduCopter keeps MAV_SYSID 1 whatever -I is.
            system_id=options.instance + 1 if flavour.name == "px4" else 1,
        )
        box: list[MavlinkEndpoint] = []
        autopilot = SimulatedAutopilot(
            flavour, config, rng, send=lambda msg: box[0].send(msg), events=truth.write
        )
        endpoint = MavlinkEndpoint(
            options.port("bind_port"),
            options.port("mavlink_port"),
            on_message=lambda msg: autopilot.handle(msg, clock()),
            system_id=config.system_id,
        )
        box.append(endpoint)
        if options.signing_key is not None:
            try:
                endpoint.enable_signing(load_signing_key(options.signing_key))
            except SigningKeyError as exc:
                raise SitlError(str(exc)) from None
        try:
            await endpoint.start()
        except OSError as exc:
            raise SitlError(
                f"cannot bind MAVLink UDP {LOOPBACK}:{options.port('bind_port')}: {exc}"
            ) from None

        from sitl.world import World

        world = World(scenario)
        camera_loop = None
        camera_url = None
        if options.camera:
            camera_loop, server, rtp_sender = _make_camera(
                scenario, world, autopilot, clock, options, seed
            )
            try:
                await server.start()
            except OSError as exc:
                raise SitlError(
                    f"cannot bind camera TCP {LOOPBACK}:{options.port('camera_port')}: {exc}"
                ) from None
            camera_url = server.url
        faults = FaultInjector(
            endpoint,
            autopilot,
            flavour.modes.names,
            clock,
            truth.write,
            _CameraFaults(camera_loop) if camera_loop is not None else None,
        )
        for f in scenario.faults:
            try:
                faults.schedule(Fault(f.kind, f.at_s, f.duration_s, dict(f.params)))
            except FaultError as exc:
                if f.kind in ALL_FAULTS and not options.camera:
                    log.warning("scenario fault skipped: %s", exc)
                else:
                    raise SitlError(f"scenario {scenario.name}: {exc}") from None

        from sitl.control import ControlServer

        sitl_ref: list[Sitl] = []
        control = ControlServer(
            faults, lambda: sitl_ref[0].status(), port=options.port("control_port")
        )
        try:
            await control.start()
        except OSError as exc:
            raise SitlError(
                f"cannot bind control TCP {LOOPBACK}:{options.port('control_port')}: {exc}"
            ) from None
        sitl = Sitl(
            options,
            scenario,
            autopilot,
            endpoint,
            faults,
            truth.path,
            control.port,
            camera_url,
            camera=camera_loop,
            _clock=clock,
        )
        sitl_ref.append(sitl)
        # Scenario time 0 is now: everything is built and bound (building the renderer can
        # take a while), so a fault scheduled at t = 0.5 s happens 0.5 s after "ready".
        clock.restart()
        truth.write(
            "start",
            {
                "t_s": 0.0,
                "scenario": scenario.name,
                "autopilot": flavour.name,
                "seed": seed,
                "home_ned_m": autopilot.home_ned_m,
                **{k: v for k, v in sitl.ready_info().items() if k != "ready"},
            },
        )
        async with asyncio.TaskGroup() as tg:
            tasks = [
                tg.create_task(_vehicle_loop(autopilot, clock)),
                tg.create_task(_truth_loop(sitl, world, truth, clock)),
                tg.create_task(faults.run()),
            ]
            if camera_loop is not None:
                tasks.append(tg.create_task(camera_loop.run()))
            try:
                yield sitl
            finally:
                truth.write("stop", {"t_s": round(clock(), 4), "reason": "shutdown"})
                for task in tasks:
                    task.cancel()
    finally:
        if control is not None:
            await control.close()
        if server is not None:
            with contextlib.suppress(Exception):
                await server.stop()
        if rtp_sender is not None:
            rtp_sender.close()
        if endpoint is not None:
            endpoint.close()
        truth.close()


def _make_camera(
    scenario: Any,
    world: Any,
    autopilot: SimulatedAutopilot,
    clock: Any,
    options: SitlOptions,
    seed: int,
) -> tuple[Any, Any, Any]:
    from sitl.camera import CameraLoop
    from sitl.render import Renderer
    from sitl.stream import MjpegServer

    server = MjpegServer(
        LOOPBACK, options.port("camera_port"), jpeg_quality=scenario.camera.jpeg_quality
    )
    publisher: Any = server
    rtp_sender = None
    if options.rtp_port is not None:
        from sitl.rtp import H264RtpSender, TeePublisher

        rtp_sender = H264RtpSender(LOOPBACK, options.rtp_port, fps_hz=scenario.camera.rate_hz)
        publisher = TeePublisher(server, rtp_sender)
    loop = CameraLoop(
        scenario.camera,
        Renderer(scenario.camera, world),
        publisher,
        autopilot.pose,
        clock,
        rng=np.random.default_rng([seed, 1]),
    )
    return loop, server, rtp_sender


async def _vehicle_loop(autopilot: SimulatedAutopilot, clock: Any) -> None:
    period = 1.0 / autopilot.config.step_hz
    next_t = clock()
    while True:
        now = clock()
        autopilot.advance(now)
        next_t += period
        if next_t < now:
            next_t = now + period
        await asyncio.sleep(max(0.0, next_t - clock()))


async def _truth_loop(sitl: Sitl, world: Any, truth: TruthWriter, clock: Any) -> None:
    period = 1.0 / STATE_RATE_HZ
    reached: set[str] = set()
    next_t = clock()
    ap = sitl.autopilot
    counts: collections.deque[tuple[float, int]] = collections.deque()
    while True:
        t = clock()
        counts.append((t, ap.setpoint_count))
        while counts[0][0] < t - 1.0:
            counts.popleft()
        span = t - counts[0][0]
        rate = (ap.setpoint_count - counts[0][1]) / span if span > 0.5 else 0.0
        pose = ap.pose()
        p = np.array(pose.position_ned_m)
        truth.write(
            "state",
            {
                "t_s": round(t, 4),
                "position_ned_m": [round(float(x), 4) for x in p],
                "velocity_ned_m_s": [round(float(x), 4) for x in ap.state.velocity_ned_m_s],
                "yaw_deg": round(pose.yaw_deg, 3),
                "pitch_deg": round(pose.pitch_deg, 3),
                "roll_deg": round(pose.roll_deg, 3),
                "armed": ap.armed,
                "mode": ap.mode.name,
                "in_air": ap.in_air,
                "battery_percent": round(100 * ap.battery_remaining_frac, 2),
                "setpoint_count": ap.setpoint_count,
                "setpoint_rate_hz": round(rate, 1),
                "last_setpoint_t_s": ap.last_setpoint_t_s,
                "link_up": sitl.endpoint.link_up,
            },
        )
        targets = world.targets_at(t)
        if targets:
            truth.write(
                "targets",
                {
                    "t_s": round(t, 4),
                    "targets": [
                        {"id": tg.id, "position_ned_m": list(tg.position_ned_m)} for tg in targets
                    ],
                },
            )
        if ap.in_air:
            for tg in targets:
                if tg.id in reached:
                    continue
                d = float(np.linalg.norm(p - np.array(tg.position_ned_m)))
                if d <= tg.reach_radius_m:
                    reached.add(tg.id)
                    world.mark_reached(tg.id, t)
                    truth.write(
                        "target_reached",
                        {"t_s": round(t, 4), "id": tg.id, "distance_m": round(d, 3)},
                    )
        next_t += period
        if next_t < t:
            next_t = t + period
        await asyncio.sleep(max(0.0, next_t - clock()))


def describe(info: dict[str, Any]) -> list[str]:
    """Human-readable lines for a ready-info mapping (the CLIs print them)."""
    if info.get("follow"):
        return [
            f"SITL world following real {info['autopilot']} firmware on {info['follow']}, "
            f"scenario {info['scenario']}",
            f"  camera:  {info['camera_url'] or 'off'}",
            f"  control: tcp://127.0.0.1:{info['control_port']}  (camera faults only)",
            f"  truth:   {info['truth_path']}",
        ]
    return [
        f"SITL {info['autopilot']} vehicle, scenario {info['scenario']}",
        f"  MAVSDK:  {info['mavlink_url']}   (vehicle listens on UDP {info['bind_port']})",
        f"  camera:  {info['camera_url'] or 'off'}",
        f"  control: tcp://127.0.0.1:{info['control_port']}  (JSON lines, e.g. "
        '{"fault": "link_loss", "duration_s": 2})',
        f"  truth:   {info['truth_path']}",
    ]
