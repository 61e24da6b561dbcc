"""One mission in SITL: the SITL subprocess, the in-process service, and the flight between.

::

    async with Flight(MissionSpec(scenario="sym2", out_dir=Path("out/demo"))) as flight:
        await flight.takeoff_and_start()
        await flight.wait_until(lambda f: len(f.truth().reached()) >= 1, timeout_s=60)
        await flight.land()
    result = flight.result()          # a MissionSummary (after the block: the log is closed)

:func:`run_mission` is that sequence with the scenario's profile (how many targets end the
mission, which evidence stage, how long it may take); ``companion demo``, the Monte-Carlo runs
and the end-to-end tests all fly through :class:`Flight`. Leaving the block always shuts the
service down first (zero velocity, hold, flush the log) and then the SITL (terminated, killed
after a grace period), whatever happened inside.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field

from companion.errors import CompanionError, MissionError
from companion.missions.config import build_service_config, deep_merge
from companion.missions.ports import SitlPorts, free_ports
from companion.missions.sitl_process import SitlProcess, SitlRequest
from companion.missions.summary import MissionSummary, summarise
from companion.missions.truth import Truth, TruthTail

StatusObserver = Callable[[dict[str, Any]], None]

# Settings every SITL mission uses: fly level at the targets' height (2.5 m in the shipped
# scenarios), and stop close enough that the SITL's truth counts the target reached (its reach
# radius is target radius + 0.5 m): with the service's default `behaviour.reached_share` 0.5 the
# first approach to asym2's 0.9 m sphere ended 1.39-1.43 m from its centre against a reach radius
# of 1.4 m (8 flights); at 0.6, 1.21-1.27 m (0.35 stopped 1.7 m out).
SITL_OVERRIDES: dict[str, Any] = {
    "link": {"takeoff_altitude_m": 2.5, "health_timeout_s": 30.0, "connect_timeout_s": 20.0},
    "behaviour": {"reached_share": 0.6},
}


class ScenarioProfile(BaseModel):
    """How a scenario is flown as a mission.

    ``targets_to_reach``: the mission succeeds when the truth reports this many distinct targets
    reached (0: a time-bounded mission, e.g. tracking); ``timeout_s``: seconds from the start of
    the mission to give up; ``start_at_sitl_s``: after take-off, wait (hovering) until this SITL
    time before starting (scripted targets move on scenario time); ``overrides``:
    service-config overrides for this scenario.
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    targets_to_reach: int = Field(1, ge=0, le=100)
    timeout_s: float = Field(90.0, gt=0.0, le=3600.0)
    start_at_sitl_s: float = Field(0.0, ge=0.0, le=3600.0)
    overrides: dict[str, Any] = Field(default_factory=dict)


PROFILES: dict[str, ScenarioProfile] = {
    "sym2": ScenarioProfile(targets_to_reach=1, timeout_s=60.0),
    "asym2": ScenarioProfile(targets_to_reach=1, timeout_s=60.0),
    "asym3": ScenarioProfile(targets_to_reach=1, timeout_s=60.0),
    # GPS-denied (vision / motion capture, no GPS): position from the autopilot's local frame
    "nogps": ScenarioProfile(
        targets_to_reach=1, timeout_s=60.0, overrides={"link": {"position_source": "local"}}
    ),
    # sequential navigation: after the turn away, search (turn in place) for the next target
    "six": ScenarioProfile(
        targets_to_reach=4,
        timeout_s=150.0,
        overrides={"behaviour": {"evidence_loss": {"action": "search"}}},
    ),
    # tracking: optical-flow evidence, no faster than the group, start as they set off
    "track3": ScenarioProfile(
        targets_to_reach=0,
        timeout_s=60.0,
        start_at_sitl_s=18.0,
        # no faster than the group (flow gives no range: at 0.75 m/s the vehicle closed in and
        # followed `c` when it broke off nearby), level (climbing put `a`, `b` on the horizon),
        # and deciding between groups 41.5 deg apart (kappa 3) rather than 62 deg (the default
        # 2): undecided, the vehicle heads between the groups, at neither
        overrides={
            "evidence": {"kind": "flow"},
            "controller": {"speed_m_s": 0.5, "vertical": False, "kappa": 3.0},
        },
    ),
}


def profile_for(scenario: str) -> ScenarioProfile:
    """The profile of a scenario; ``faults-*`` variants fly like ``sym2``."""
    name = Path(scenario).stem
    if name in PROFILES:
        return PROFILES[name]
    if name.startswith("faults-"):
        return PROFILES["sym2"]
    return ScenarioProfile()


class FaultAt(BaseModel):
    """A fault injected through the SITL's control endpoint ``at_s`` seconds after the start
    of the mission (``duration_s`` and ``params`` as the SITL takes them)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    kind: str = Field(min_length=1)
    at_s: float = Field(ge=0.0, le=3600.0)
    duration_s: float = Field(0.0, ge=0.0, le=600.0)
    params: dict[str, Any] = Field(default_factory=dict)

    @classmethod
    def parse(cls, text: str) -> FaultAt:
        """``KIND@AT_S`` or ``KIND:DURATION_S@AT_S``, optionally followed by the params as a
        JSON object, e.g. ``camera_freeze:3@6`` or ``corrupt_frames:60@2{"probability": 0.5}``."""
        params: dict[str, Any] = {}
        if "{" in text:
            text, brace, raw = text.partition("{")
            try:
                params = json.loads(brace + raw)
            except json.JSONDecodeError as exc:
                raise ValueError(f"--fault params {brace + raw!r}: not JSON ({exc})") from None
            if not isinstance(params, dict):
                raise ValueError(f"--fault params {brace + raw!r}: must be a JSON object")
        head, sep, at = text.partition("@")
        kind, _, duration = head.partition(":")
        try:
            return cls(kind=kind, at_s=float(at) if sep else 0.0, params=params,
                       duration_s=float(duration) if duration else 0.0)  # fmt: skip
        except ValueError as exc:
            raise ValueError(
                f"--fault {text!r}: expected KIND@SECONDS or KIND:DURATION@SECONDS, e.g. "
                f"camera_freeze:3@6 ({exc})"
            ) from None


class MissionSpec(BaseModel):
    """One mission: which scenario, autopilot, seed, where its files go, and the limits."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    scenario: str = "sym2"
    autopilot: Literal["px4", "ardupilot"] | None = None
    seed: int | None = None
    out_dir: Path = Path("out/demo")
    timeout_s: float | None = Field(None, gt=0.0, le=3600.0)
    targets_to_reach: int | None = Field(None, ge=0, le=100)
    land: bool = True
    config_path: Path | None = None
    overrides: dict[str, Any] = Field(default_factory=dict)
    faults: tuple[FaultAt, ...] = ()
    sitl_ready_timeout_s: float = Field(60.0, gt=0.0, le=600.0)
    #: Fly real firmware instead of the SITL's persona: the ``px4-sih`` or ``arducopter``
    #: folder (companion.missions.firmware); the SITL then only poses its world, camera and
    #: truth from the firmware's telemetry (``python -m sitl --follow``). Needs ``autopilot``.
    firmware: Path | None = None
    #: The simulated ArduCopter refuses arming this long after start (the real one needs ~41 s
    #: for its EKF): the service's arm retries are exercised on every ArduCopter mission.
    ardupilot_arming_delay_s: float = Field(5.0, ge=0.0, le=120.0)

    @property
    def profile(self) -> ScenarioProfile:
        return profile_for(self.scenario)

    @property
    def effective_timeout_s(self) -> float:
        return self.timeout_s if self.timeout_s is not None else self.profile.timeout_s

    @property
    def effective_targets(self) -> int:
        return (
            self.targets_to_reach
            if self.targets_to_reach is not None
            else self.profile.targets_to_reach
        )

    def service_overrides(self) -> dict[str, Any]:
        """SITL defaults, then the scenario profile, then the seed (the controller's noise),
        then the caller's overrides."""
        merged = deep_merge(SITL_OVERRIDES, self.profile.overrides)
        if self.seed is not None:
            merged = deep_merge(merged, {"controller": {"noise_seed": self.seed}})
        return deep_merge(merged, self.overrides)


def _event_key(event: Any) -> tuple[float, str]:
    """``(t_s, name)`` of a loop event (a ``LoopEvent`` or a plain ``(t_s, name)`` pair)."""
    t = getattr(event, "t_s", None)
    name = getattr(event, "name", None)
    if t is None or name is None:
        t, name = event[0], event[1]
    return float(t), str(name)


class Flight:
    """A running SITL + service pair (see the module docstring)."""

    def __init__(
        self, spec: MissionSpec, *, observer: StatusObserver | None = None, firmware: Any = None
    ) -> None:
        """``firmware``: an already running FirmwareProcess to fly (instead of starting the one
        ``spec.firmware`` names); it is left running."""
        self.spec = spec
        self.observer = observer
        self.out_dir = Path(spec.out_dir)
        self.truth_path = self.out_dir / "truth.jsonl"
        self.ports: SitlPorts | None = None
        self.sitl: SitlProcess | None = None
        self.firmware: Any = firmware  # a FirmwareProcess when flying real firmware
        self.svc: Any = None
        self.tail = TruthTail(self.truth_path)
        self.samples: list[tuple[float, dict[str, Any]]] = []  # (wall time, service status)
        self.loop_events: list[tuple[float, str]] = []
        self.log_path: Path | None = None
        self.t_mission_start_s: float | None = None
        self.t_mission_end_s: float | None = None
        self.failure: str | None = None
        self.latency_ms: dict[str, float | None] = {}
        self._stack = contextlib.AsyncExitStack()
        self._closed = False

    # --- lifecycle ---------------------------------------------------------------------------

    async def __aenter__(self) -> Flight:
        try:
            await self.open()
        except BaseException:
            await self.close()
            raise
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()

    async def open(self) -> None:
        """Start the SITL on free ports (retrying a lost port race) and the service against it."""
        from companion.service import run_service

        self.out_dir.mkdir(parents=True, exist_ok=True)
        extra_args: tuple[str, ...] = ()
        mavlink_url: str | None = None
        if self.firmware is not None or self.spec.firmware is not None:
            fw = self.firmware or await self._start_firmware()
            if fw.ports is None:
                raise RuntimeError("the firmware started but reported no ports")
            extra_args = ("--follow", f"{fw.ports.second_mode}:{fw.ports.second_port}")
            mavlink_url = fw.mavlink_url
        elif self.spec.autopilot == "ardupilot" and self.spec.ardupilot_arming_delay_s > 0:
            extra_args = ("--arming-delay", f"{self.spec.ardupilot_arming_delay_s:g}")
        last: Exception | None = None
        for _attempt in range(3):
            self.ports = free_ports()
            request = SitlRequest(
                scenario=self.spec.scenario,
                truth_path=self.truth_path,
                autopilot=self.spec.autopilot,
                seed=self.spec.seed,
                log_path=self.out_dir / "sitl.log",
                extra_args=extra_args,
            )
            sitl = SitlProcess(request, self.ports, ready_timeout_s=self.spec.sitl_ready_timeout_s)
            try:
                await sitl.start()
            except MissionError as exc:
                last = exc
                if "cannot bind" in str(exc):
                    continue
                raise
            self.sitl = sitl
            self._stack.push_async_callback(sitl.close)
            break
        else:
            raise MissionError(f"the SITL could not bind its ports three times: {last}")
        ready = self.sitl.ready
        if ready.camera_url is None:
            raise MissionError("the SITL runs without a camera; a mission needs one")
        config = build_service_config(
            mavlink_url=mavlink_url or ready.mavlink_url,
            camera_url=ready.camera_url,
            log_dir=self.out_dir / "logs",
            base_path=self.spec.config_path,
            overrides=self.spec.service_overrides(),
        )
        self.config = config
        self.svc = await self._stack.enter_async_context(run_service(config))
        self.log_path = self.svc.log_path

    async def _start_firmware(self) -> Any:
        from companion.missions.firmware import FirmwareProcess, FirmwareRequest

        if self.spec.autopilot is None:
            raise MissionError("--firmware needs --autopilot px4 or --autopilot ardupilot")
        fw = FirmwareProcess(
            FirmwareRequest(
                self.spec.autopilot, Path(self.spec.firmware or "."),
                workdir=self.out_dir / "firmware",
            )
        )
        self._stack.push_async_callback(fw.close)  # stopped after the SITL and the service
        await fw.start()
        self.firmware = fw
        return fw

    async def close(self) -> None:
        """Service first (zero velocity, hold, flush), then the SITL; idempotent."""
        if self._closed:
            return
        self._closed = True
        if self.svc is not None and self.svc.loop is not None:
            with contextlib.suppress(Exception):
                self.latency_ms = dict(self.svc.loop.latency_stats_ms())
            self._collect_events()
        try:
            await self._stack.aclose()
        finally:
            if self.sitl is not None:
                self.sitl.kill_now()
            self.tail.poll()

    # --- observing -----------------------------------------------------------------------------

    def truth(self) -> Truth:
        """The ground truth so far (reads what the SITL appended since the last call)."""
        self.tail.poll()
        return self.tail.truth()

    def status(self) -> dict[str, Any]:
        return self.svc.status() if self.svc is not None else {}

    def _collect_events(self) -> None:
        """Copy the loop's new events (its deque is bounded) as ``(t_s, name)``."""
        loop = getattr(self.svc, "loop", None)
        if loop is None:
            return
        events = [_event_key(e) for e in list(loop.events)]
        known = set(self.loop_events[-len(events) - 1 :])
        for event in events:
            if event not in known:
                self.loop_events.append(event)

    def sample(self) -> dict[str, Any]:
        """Take one status sample (kept in :attr:`samples`, passed to the observer)."""
        status = self.status()
        self.samples.append((time.time(), status))
        self._collect_events()
        if self.observer is not None:
            self.observer(status)
        return status

    def event_times(self, name: str) -> list[float]:
        """Wall times of the service's loop events with this name (e.g. ``committed``)."""
        self._collect_events()
        return [t for t, n in self.loop_events if n == name]

    async def wait_until(
        self,
        predicate: Callable[[Flight], bool],
        timeout_s: float,
        *,
        poll_s: float = 0.1,
        what: str = "condition",
    ) -> bool:
        """Poll (truth, status) until ``predicate(self)`` holds; False on timeout or when the
        service stopped running."""
        deadline = time.monotonic() + timeout_s
        while True:
            self.tail.poll()
            self.sample()
            if predicate(self):
                return True
            if self.svc is None or getattr(self.svc.phase, "value", "") != "running":
                self.failure = self.failure or f"the service stopped while waiting for {what}"
                return False
            if time.monotonic() >= deadline:
                return False
            await asyncio.sleep(poll_s)

    # --- the flight ----------------------------------------------------------------------------

    async def takeoff_and_start(self) -> None:
        """Arm, take off to the configured altitude, and start the mission (offboard/guided)."""
        svc = self.svc
        await svc.arm()
        await svc.takeoff()
        start_at = self.spec.profile.start_at_sitl_s
        if start_at > 0.0:
            await self.wait_until(
                lambda f: float((f.truth().last_state() or {}).get("t_s") or 0.0) >= start_at,
                start_at + 5.0,
                poll_s=0.2,
                what=f"SITL time {start_at:g} s",
            )
        self.t_mission_start_s = time.time()
        await svc.start()
        self.sample()

    async def land(self, timeout_s: float = 30.0) -> bool:
        """Land and wait for the touchdown in the truth (False on timeout)."""
        if self.t_mission_end_s is None:
            self.t_mission_end_s = time.time()
        t0 = time.time()
        try:
            await self.svc.land()
        except CompanionError as exc:
            self.failure = self.failure or f"land failed: {exc}"
            return False
        return await self.wait_until(
            lambda f: (
                f.truth().touchdown_wall_s(t0) is not None
                or (f.truth().last_state() or {}).get("in_air") is False
            ),
            timeout_s,
            poll_s=0.2,
            what="touchdown",
        )

    def result(self, *, report_paths: tuple[Path, ...] = ()) -> MissionSummary:
        """The mission's summary from truth, the service's events and its latencies."""
        truth = self.truth()
        return summarise(
            spec_scenario=self.spec.scenario,
            autopilot=self.sitl.ready.autopilot if self.sitl and self.sitl._ready else None,
            seed=self.spec.seed if self.spec.seed is not None else _truth_seed(truth),
            truth=truth,
            targets_to_reach=self.spec.effective_targets,
            mission_start_wall_s=self.t_mission_start_s,
            mission_end_wall_s=self.t_mission_end_s,
            loop_events=self.loop_events,
            samples=self.samples,
            latency_ms=self.latency_ms,
            log_path=self.log_path,
            truth_path=self.truth_path,
            report_paths=report_paths,
            failure=self.failure,
        )


def _truth_seed(truth: Truth) -> int | None:
    start = truth.first("start")
    seed = None if start is None else start.get("seed")
    return int(seed) if isinstance(seed, int) else None


async def fly_mission(flight: Flight) -> None:
    """The standard mission on an open flight: take off, start, wait, land (fills failure)."""
    spec = flight.spec
    await flight.takeoff_and_start()
    injector = asyncio.create_task(_inject_faults(flight), name="faults") if spec.faults else None
    try:
        await _fly_until_done(flight)
    finally:
        if injector is not None:
            injector.cancel()
            with contextlib.suppress(asyncio.CancelledError, CompanionError):
                await injector


async def _inject_faults(flight: Flight) -> None:
    start = flight.t_mission_start_s or time.time()
    for fault in sorted(flight.spec.faults, key=lambda f: f.at_s):
        await asyncio.sleep(max(0.0, start + fault.at_s - time.time()))
        if flight.sitl is None:
            raise RuntimeError("_inject_faults: expected flight.sitl is not None")
        try:
            await flight.sitl.inject(fault.kind, fault.duration_s, fault.params or None)
        except CompanionError as exc:
            flight.failure = flight.failure or f"fault injection failed: {exc}"
            raise


async def _fly_until_done(flight: Flight) -> None:
    spec = flight.spec
    wanted = spec.effective_targets
    if wanted > 0:
        ok = await flight.wait_until(
            lambda f: len(set(f.truth().reached_ids())) >= wanted,
            spec.effective_timeout_s,
            what=f"{wanted} target(s) reached",
        )
        if not ok and flight.failure is None:
            got = flight.truth().reached_ids()
            flight.failure = (
                f"{len(set(got))} of {wanted} target(s) reached within "
                f"{spec.effective_timeout_s:g} s ({got})"
            )
    else:
        await flight.wait_until(lambda f: False, spec.effective_timeout_s, what="the time limit")
    flight.t_mission_end_s = time.time()
    if spec.land and not await flight.land() and flight.failure is None:
        flight.failure = "no touchdown within 30 s of the land command"


async def run_mission(
    spec: MissionSpec,
    *,
    observer: StatusObserver | None = None,
    make_report: bool = True,
    firmware: Any = None,
) -> MissionSummary:
    """Fly one mission end to end and return its summary (failures land in ``failure``).
    ``firmware``: a running FirmwareProcess to fly (see :class:`Flight`)."""
    flight = Flight(spec, observer=observer, firmware=firmware)
    try:
        async with flight:
            await fly_mission(flight)
    except CompanionError as exc:
        flight.failure = flight.failure or f"{type(exc).__name__}: {exc}"
    report_paths: tuple[Path, ...] = ()
    if make_report:
        from companion.missions.figures import write_figures

        report_paths = tuple(write_figures(flight, spec.out_dir / "report"))
    return flight.result(report_paths=report_paths)
