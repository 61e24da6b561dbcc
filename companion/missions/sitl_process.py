"""The SITL as a subprocess: ``python -m sitl ...`` on explicit free ports.

::

    async with SitlProcess(SitlRequest(scenario="sym2", truth_path=p), ports) as sitl:
        sitl.ready.mavlink_url      # udpin://127.0.0.1:P for MAVSDK
        await sitl.inject("link_loss", duration_s=2.0)

The product never imports ``sitl``; it launches it like any external program, with ``cwd`` and
``PYTHONPATH`` at the repository root (derived from this file). On Linux the child gets
``PR_SET_PDEATHSIG`` so it dies with us even when we are SIGKILLed; :meth:`SitlProcess.close`
(idempotent) terminates it, then kills it after a grace period. It runs in its own session, so a
Ctrl-C in the terminal reaches only us: we shut the service down first (zero velocity, hold),
then the vehicle.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import os
import signal
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from companion.errors import MissionError
from companion.missions.ports import LOOPBACK, SitlPorts

REPO_ROOT = Path(__file__).resolve().parents[2]

# Runs ``sitl`` as __main__ after asking the kernel to SIGTERM it when its parent dies.
_LAUNCHER = (
    "import sys, runpy\n"
    "if sys.platform.startswith('linux'):\n"
    "    import ctypes, signal\n"
    "    ctypes.CDLL(None, use_errno=True).prctl(1, int(signal.SIGTERM))\n"
    "sys.argv = ['sitl'] + sys.argv[1:]\n"
    "runpy.run_module('sitl', run_name='__main__', alter_sys=True)\n"
)


@dataclass(frozen=True, slots=True)
class SitlRequest:
    """What to run: scenario name or path, autopilot flavour (None: the scenario's), seed
    (None: the scenario's), where the truth file and the SITL's own output go."""

    scenario: str = "sym2"
    truth_path: Path = Path("out/sitl/truth.jsonl")
    autopilot: Literal["px4", "ardupilot"] | None = None
    seed: int | None = None
    log_path: Path | None = None  # the SITL's stdout/stderr; default next to the truth file
    extra_args: tuple[str, ...] = ()


@dataclass(frozen=True, slots=True)
class SitlReady:
    """The SITL's ready line, parsed."""

    mavlink_url: str
    camera_url: str
    control_port: int
    truth_path: Path
    scenario: str
    autopilot: str
    raw: dict[str, Any] = field(default_factory=dict)


def sitl_command(request: SitlRequest, ports: SitlPorts) -> list[str]:
    """The argv that starts the SITL (a Python launcher around ``python -m sitl``)."""
    argv = [
        sys.executable,
        "-c",
        _LAUNCHER,
        "--scenario",
        request.scenario,
        "--mavlink-port",
        str(ports.mavlink_port),
        "--bind-port",
        str(ports.bind_port),
        "--camera-port",
        str(ports.camera_port),
        "--control-port",
        str(ports.control_port),
        "--truth",
        str(request.truth_path),
    ]
    if request.autopilot is not None:
        argv += ["--autopilot", request.autopilot]
    if request.seed is not None:
        argv += ["--seed", str(request.seed)]
    return argv + list(request.extra_args)


def child_env() -> dict[str, str]:
    """Our environment with the repository root first on PYTHONPATH."""
    env = dict(os.environ)
    path = env.get("PYTHONPATH", "")
    env["PYTHONPATH"] = str(REPO_ROOT) + (os.pathsep + path if path else "")
    env.setdefault("PYTHONUNBUFFERED", "1")
    return env


def parse_ready_line(line: str, ports: SitlPorts, request: SitlRequest) -> SitlReady | None:
    """The ready record if ``line`` is the SITL's JSON ready line, else None."""
    text = line.strip()
    if not text.startswith("{"):
        return None
    try:
        data = json.loads(text)
    except json.JSONDecodeError:
        return None
    if not isinstance(data, dict) or not data.get("ready"):
        return None
    return SitlReady(
        mavlink_url=str(data.get("mavlink_url") or ports.mavlink_url),
        camera_url=str(data.get("camera_url") or ports.camera_url),
        control_port=int(data.get("control_port") or ports.control_port),
        truth_path=Path(data.get("truth_path") or request.truth_path),
        scenario=str(data.get("scenario") or request.scenario),
        autopilot=str(data.get("autopilot") or request.autopilot or ""),
        raw=data,
    )


class SitlProcess:
    """One SITL subprocess (an async context manager; :meth:`close` is idempotent)."""

    def __init__(
        self, request: SitlRequest, ports: SitlPorts, *, ready_timeout_s: float = 60.0
    ) -> None:
        self.request = request
        self.ports = ports
        self.ready_timeout_s = ready_timeout_s
        self.log_path = request.log_path or request.truth_path.with_suffix(".sitl.log")
        self._proc: asyncio.subprocess.Process | None = None
        self._drain: asyncio.Task[None] | None = None
        self._log: Any = None
        self._ready: SitlReady | None = None

    @property
    def ready(self) -> SitlReady:
        if self._ready is None:
            raise MissionError("the SITL is not running (call start() first)")
        return self._ready

    @property
    def pid(self) -> int | None:
        return self._proc.pid if self._proc is not None else None

    @property
    def returncode(self) -> int | None:
        return self._proc.returncode if self._proc is not None else None

    async def __aenter__(self) -> SitlProcess:
        await self.start()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()

    async def start(self) -> SitlReady:
        """Start the subprocess and wait for its ready line (MissionError on failure/timeout)."""
        if self._proc is not None:
            return self.ready
        self.request.truth_path.parent.mkdir(parents=True, exist_ok=True)
        self.log_path.parent.mkdir(parents=True, exist_ok=True)
        self._log = self.log_path.open("w", encoding="utf-8", buffering=1)
        self._proc = await asyncio.create_subprocess_exec(
            *sitl_command(self.request, self.ports),
            cwd=str(REPO_ROOT),
            env=child_env(),
            stdin=asyncio.subprocess.DEVNULL,
            stdout=asyncio.subprocess.PIPE,
            stderr=self._log,
            start_new_session=True,
        )
        try:
            async with asyncio.timeout(self.ready_timeout_s):
                self._ready = await self._wait_ready()
        except TimeoutError:
            await self.close()
            raise MissionError(
                f"the SITL ({self.request.scenario}) printed no ready line within "
                f"{self.ready_timeout_s:g} s; its output: {self.log_path}"
                f"{self._tail()}"
            ) from None
        except BaseException:
            await self.close()
            raise
        self._drain = asyncio.create_task(self._drain_stdout(), name="sitl-stdout")
        return self._ready

    async def _wait_ready(self) -> SitlReady:
        if self._proc is None or self._proc.stdout is None:
            raise RuntimeError(
                "_wait_ready: expected self._proc is not None and self._proc.stdout is not None"
            )
        while True:
            raw = await self._proc.stdout.readline()
            if not raw:
                code = await self._proc.wait()
                raise MissionError(
                    f"the SITL ({self.request.scenario}) exited with code {code} before it was "
                    f"ready; its output: {self.log_path}{self._tail()}"
                )
            line = raw.decode("utf-8", "replace")
            self._log.write(line)
            ready = parse_ready_line(line, self.ports, self.request)
            if ready is not None:
                return ready

    async def _drain_stdout(self) -> None:
        if self._proc is None or self._proc.stdout is None:
            raise RuntimeError(
                "_drain_stdout: expected self._proc is not None and self._proc.stdout is not None"
            )
        with contextlib.suppress(Exception):
            while raw := await self._proc.stdout.readline():
                self._log.write(raw.decode("utf-8", "replace"))

    def _tail(self, lines: int = 15) -> str:
        with contextlib.suppress(OSError):
            if self._log is not None:
                self._log.flush()
            text = self.log_path.read_text(encoding="utf-8", errors="replace").splitlines()
            if text:
                return "\n  | " + "\n  | ".join(text[-lines:])
        return ""

    async def request_control(self, payload: dict[str, Any], timeout_s: float = 5.0) -> dict:
        """Send one JSON request to the SITL's control endpoint and return its reply."""
        port = self.ready.control_port
        async with asyncio.timeout(timeout_s):
            reader, writer = await asyncio.open_connection(LOOPBACK, port)
            try:
                writer.write((json.dumps(payload) + "\n").encode())
                await writer.drain()
                line = await reader.readline()
            finally:
                writer.close()
                with contextlib.suppress(Exception):
                    await writer.wait_closed()
        if not line:
            raise MissionError(f"the SITL control endpoint closed without answering {payload}")
        reply = json.loads(line)
        if not isinstance(reply, dict):
            raise MissionError(f"the SITL control endpoint answered {reply!r} to {payload}")
        return reply

    async def inject(
        self, kind: str, duration_s: float = 0.0, params: dict[str, Any] | None = None
    ) -> dict[str, Any]:
        """Trigger a fault now; MissionError when the SITL refuses it."""
        payload: dict[str, Any] = {"fault": kind, "duration_s": duration_s}
        if params:
            payload["params"] = params
        reply = await self.request_control(payload)
        if not reply.get("ok"):
            raise MissionError(f"the SITL refused fault {kind!r}: {reply.get('error')}")
        return reply

    async def status(self) -> dict[str, Any]:
        """The SITL's own view (mode, armed, position, active faults)."""
        return await self.request_control({"cmd": "status"})

    async def close(self, grace_s: float = 3.0) -> None:
        """Terminate (SIGTERM), then kill after ``grace_s``; idempotent."""
        proc = self._proc
        if proc is not None and proc.returncode is None:
            with contextlib.suppress(ProcessLookupError):
                proc.send_signal(signal.SIGTERM)
            try:
                async with asyncio.timeout(grace_s):
                    await proc.wait()
            except TimeoutError:
                with contextlib.suppress(ProcessLookupError):
                    proc.kill()
                await proc.wait()
        if self._drain is not None:
            with contextlib.suppress(asyncio.CancelledError, Exception):
                async with asyncio.timeout(1.0):
                    await self._drain
            self._drain = None
        if self._log is not None:
            self._log.close()
            self._log = None

    def kill_now(self) -> None:
        """Synchronous last resort (for ``finally`` blocks outside the event loop)."""
        if self._proc is not None and self._proc.returncode is None:
            with contextlib.suppress(ProcessLookupError):
                os.kill(self._proc.pid, signal.SIGKILL)
