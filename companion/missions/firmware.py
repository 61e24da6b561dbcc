"""Real autopilot firmware as a subprocess: PX4 SITL with its SIH simulator, or ArduCopter SITL.

::

    async with firmware_process(FirmwareRequest("px4", Path("../shared/firmware/px4-sih"))) as fw:
        fw.mavlink_url      # udpin://127.0.0.1:P: the API link, for MAVSDK (the service)
        fw.second_link      # a second MAVLink link for a watcher (the camera world, a GCS)

Each run gets a scratch working directory (both firmwares write parameters, logs and EEPROM
files into it; the firmware folder itself may be read-only) and free loopback ports:

- PX4: the ROMFS ``etc`` is copied into the scratch directory and its ``px4-rc.mavlink`` given
  our free ports (the stock one derives them from the instance number and, from instance 10 on,
  sends every instance's API link to the same port 14549); its GCS link sends to a fixed port of
  ours (the second link; stock PX4 answers only the first client it hears). The instance (which sets
  ``MAV_SYS_ID`` = instance + 1 and PX4's ``/tmp/px4_lock-N``) is the first one whose lock is
  free. ``bin/px4-*`` must be links to ``bin/px4`` (it picks its command by the name it was
  started as): the scratch ``bin`` holds such links, so a copy that lost them still runs.
  Ready when it prints "Ready for takeoff".
- ArduCopter: ``-I N`` with ``N`` whose TCP/sim ports (5760+10N, 5501+10N...) are free,
  ``--serial0`` to the API port, ``--serial1`` to the watcher's port, ``--serial2`` to a port the
  launcher itself watches until the EKF uses GPS ("EKF3 IMU0 is using GPS": arming works from
  then on, about 41 s after a cold start; its pre-arm bit turns healthy earlier).

Parameters are set at boot (PX4: ``PX4_PARAM_NAME`` environment overrides its startup script
reads; ArduCopter: appended to a copy of the defaults file). Stopped with SIGTERM, then SIGKILL.
"""

from __future__ import annotations

import asyncio
import contextlib
import fcntl
import math
import os
import re
import shutil
import signal
import socket
import sys
import tempfile
import time
from collections.abc import AsyncIterator, Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import BinaryIO, Literal

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.errors import MissionError
from companion.missions.ports import LOOPBACK

FirmwareKind = Literal["px4", "ardupilot"]

#: Environment variables that name a firmware location (the folders of ../shared/firmware).
ENV_VARS: dict[str, str] = {"px4": "COMPANION_PX4_SIH", "ardupilot": "COMPANION_ARDUCOPTER"}
#: Folder names under a firmware collection (../shared/firmware).
FOLDERS: dict[str, str] = {"px4": "px4-sih", "ardupilot": "arducopter"}

_MONITOR = mavlink.MAVLink(None, srcSystem=250, srcComponent=mavlink.MAV_COMP_ID_ONBOARD_COMPUTER)
_ACTIVATE = mavlink.MAVLink_param_request_read_message(1, 1, b"MAV_SYSID", -1)
PX4_READY = "Ready for takeoff"
ARDUCOPTER_READY = re.compile(rb"EKF3 IMU\d is using GPS")
_PX4_PORT_VARS = (
    "udp_offboard_port_local",
    "udp_offboard_port_remote",
    "udp_onboard_payload_port_local",
    "udp_onboard_payload_port_remote",
    "udp_onboard_gimbal_port_local",
    "udp_onboard_gimbal_port_remote",
    "udp_gcs_port_local",
    "udp_gcs_port_remote",
    "udp_sihsim_port_local",
    "udp_sihsim_port_remote",
)


def find_firmware(kind: FirmwareKind, explicit: Path | None = None) -> Path | None:
    """The firmware folder: ``explicit``, else the environment variable, else
    ``../shared/firmware/<folder>`` from the repository root; None when none exists."""
    repo = Path(__file__).resolve().parents[2]
    candidates = []
    if explicit is not None:
        candidates.append(Path(explicit))
    env = os.environ.get(ENV_VARS[kind])
    if env:
        candidates.append(Path(env))
    candidates.append(repo.parent / "shared" / "firmware" / FOLDERS[kind])
    for path in candidates:
        if check_firmware(kind, path) is None:
            return path.resolve()
    return None


def resolve_firmware_option(autopilot: str | None, value: str) -> Path:
    """The firmware folder for ``--firmware VALUE`` with ``--autopilot``: VALUE is the
    firmware's folder, a folder holding ``px4-sih``/``arducopter``, or "auto" (the environment
    variable, else ../shared/firmware). ValueError saying what is wrong and what is allowed."""
    if autopilot not in ("px4", "ardupilot"):
        raise ValueError("--firmware needs --autopilot px4 or --autopilot ardupilot")
    kind: FirmwareKind = "px4" if autopilot == "px4" else "ardupilot"
    if value == "auto":
        found = find_firmware(kind)
        if found is None:
            raise ValueError(
                f"--firmware auto: no {kind} firmware in ${ENV_VARS[kind]} or "
                f"../shared/firmware/{FOLDERS[kind]}; give its folder"
            )
        return found
    path = Path(value).expanduser()
    for candidate in (path, path / FOLDERS[kind]):
        if check_firmware(kind, candidate) is None:
            return candidate.resolve()
    raise ValueError(f"--firmware {value}: {check_firmware(kind, path)}")


def check_firmware(kind: FirmwareKind, path: Path) -> str | None:
    """None when ``path`` holds a usable firmware of ``kind``, else what is missing."""
    if kind == "px4":
        binary, etc = path / "bin" / "px4", path / "etc" / "init.d-posix" / "rcS"
        if not (binary.is_file() and os.access(binary, os.X_OK)):
            return f"{binary} is not an executable (expected a PX4 SITL build: bin/px4)"
        if not etc.is_file():
            return f"{etc} is missing (expected PX4's ROMFS etc/ next to bin/)"
        return None
    if kind == "ardupilot":
        binary = path / "arducopter"
        if not (binary.is_file() and os.access(binary, os.X_OK)):
            return f"{binary} is not an executable (expected an ArduCopter SITL build)"
        return None
    return f"unknown firmware {kind!r}; allowed: px4, ardupilot"


@dataclass(frozen=True, slots=True)
class FirmwareRequest:
    """What to run: which firmware, where it is, boot-time parameters, scratch directory
    (None: a fresh temporary one, removed afterwards)."""

    kind: FirmwareKind
    location: Path
    params: Mapping[str, float] = field(default_factory=dict)
    workdir: Path | None = None
    ready_timeout_s: float = 90.0
    speedup: float = 1.0  # ArduCopter only


@dataclass(frozen=True, slots=True)
class FirmwarePorts:
    """``api_port``: UDP, where the firmware sends its API link (MAVSDK: ``udpin://``).
    ``second_port``: UDP, the second link for a watcher; ``second_mode`` says how to use it:
    "listen" (ArduCopter sends to it: bind it) or "send" (PX4's GCS link listens on it: send a
    heartbeat from a fixed port, it answers there)."""

    api_port: int
    second_port: int
    second_mode: Literal["listen", "send"]


class FirmwareProcess:
    """One running firmware (see the module docstring). Use :func:`firmware_process`."""

    def __init__(self, request: FirmwareRequest) -> None:
        problem = check_firmware(request.kind, request.location)
        if problem is not None:
            raise MissionError(f"firmware {request.kind}: {problem}")
        self.request = request
        self.instance = -1
        self.ports: FirmwarePorts | None = None
        self.workdir = request.workdir
        self._own_workdir = request.workdir is None
        self._proc: asyncio.subprocess.Process | None = None
        self._log: Path | None = None
        self._drain: asyncio.Task[None] | None = None
        self._lock_fd: int | None = None
        self._lines: asyncio.Queue[bytes] = asyncio.Queue()
        self.system_id = 1

    @property
    def mavlink_url(self) -> str:
        if self.ports is None:
            raise MissionError("the firmware is not running")
        return f"udpin://{LOOPBACK}:{self.ports.api_port}"

    @property
    def log_path(self) -> Path | None:
        return self._log

    @property
    def pid(self) -> int | None:
        return self._proc.pid if self._proc is not None else None

    async def start(self) -> None:
        if self._proc is not None:
            return
        if self.workdir is None:
            self.workdir = Path(tempfile.mkdtemp(prefix=f"companion-{self.request.kind}-"))
        self.workdir.mkdir(parents=True, exist_ok=True)
        self._log = self.workdir / "firmware.log"
        try:
            if self.request.kind == "px4":
                await self._start_px4()
            else:
                await self._start_arducopter()
        except BaseException:
            await self.close()
            raise

    # --- PX4 -----------------------------------------------------------------------------------

    async def _start_px4(self) -> None:
        if self.workdir is None:  # set by start()
            raise RuntimeError("firmware: _start_px4 before start() made the working directory")
        loc = self.request.location.resolve()
        self.instance, self._lock_fd = _free_px4_instance()
        self.system_id = self.instance + 1
        bin_dir = self.workdir / "bin"
        bin_dir.mkdir(exist_ok=True)
        (bin_dir / "px4").unlink(missing_ok=True)
        (bin_dir / "px4").symlink_to(loc / "bin" / "px4")
        for entry in (loc / "bin").iterdir():
            if entry.name.startswith("px4-") and not (bin_dir / entry.name).exists():
                if entry.name.endswith(".sh"):
                    (bin_dir / entry.name).symlink_to(entry)
                else:
                    (bin_dir / entry.name).symlink_to("px4")
        etc = self.workdir / "etc"
        if etc.exists():
            shutil.rmtree(etc)
        shutil.copytree(loc / "etc", etc, symlinks=True)
        etc.chmod(0o755)
        for sub in etc.rglob("*"):
            sub.chmod(0o755 if sub.is_dir() else 0o644)
        rc = etc / "init.d-posix" / "px4-rc.mavlink"
        rc.chmod(0o644)
        ports = _free_udp_ports(len(_PX4_PORT_VARS))
        values = dict(zip(_PX4_PORT_VARS, ports, strict=True))
        rc.write_text(_patch_px4_mavlink_rc(rc.read_text(), values))
        self.ports = FirmwarePorts(
            values["udp_offboard_port_remote"], values["udp_gcs_port_remote"], "listen"
        )
        env = dict(os.environ)
        env.update(
            HEADLESS="1",
            PX4_SYS_AUTOSTART="10040",
            PX4_SIMULATOR="sihsim",
            PX4_SIM_MODEL="sihsim_quadx",
            PATH=f"{bin_dir}{os.pathsep}{env.get('PATH', '')}",
        )
        for name, value in self.request.params.items():
            env[f"PX4_PARAM_{name}"] = _param_text(value)
        argv = [str(bin_dir / "px4"), "-d", "-i", str(self.instance), "-w", str(self.workdir),
                str(etc)]
        await self._spawn(argv, env)
        await self._wait_for_output(lambda line: PX4_READY.encode() in line, "Ready for takeoff")

    # --- ArduCopter ----------------------------------------------------------------------------

    async def _start_arducopter(self) -> None:
        if self.workdir is None:  # set by start()
            raise RuntimeError("firmware: _start_arducopter before start() made the working "
                               "directory")
        loc = self.request.location.resolve()
        self.instance, self._lock_fd = _free_arducopter_instance()
        api, second, monitor = _free_udp_ports(3)
        self.ports = FirmwarePorts(api, second, "listen")
        defaults = self.workdir / "defaults.parm"
        text = (loc / "copter.parm").read_text() if (loc / "copter.parm").is_file() else ""
        extra = "".join(f"{n} {_param_text(v)}\n" for n, v in self.request.params.items())
        defaults.write_text(text + ("\n" if text and not text.endswith("\n") else "") + extra)
        argv = [
            str(loc / "arducopter"), "--model", "quad", "--speedup", f"{self.request.speedup:g}",
            "-I", str(self.instance), "--wipe", "--defaults", str(defaults),
            "--serial0", f"udpclient:{LOOPBACK}:{api}",
            "--serial1", f"udpclient:{LOOPBACK}:{second}",
            "--serial2", f"udpclient:{LOOPBACK}:{monitor}",
        ]
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as watch:
            watch.bind((LOOPBACK, monitor))
            watch.setblocking(False)
            await self._spawn(argv, dict(os.environ))
            await self._wait_for_datagram(watch)

    async def _wait_for_datagram(self, sock: socket.socket) -> None:
        loop = asyncio.get_running_loop()
        deadline = time.monotonic() + self.request.ready_timeout_s
        activated_s = -math.inf
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise MissionError(
                    f"ArduCopter did not report 'EKF3 IMU0 is using GPS' within "
                    f"{self.request.ready_timeout_s:g} s; its output: {self._log}"
                )
            self._check_alive()
            try:
                async with asyncio.timeout(min(1.0, remaining)):
                    data, addr = await loop.sock_recvfrom(sock, 65535)
            except TimeoutError:
                continue
            if time.monotonic() - activated_s > 3.0:
                # ArduPilot sends STATUSTEXT only on links it has heard a message on: a
                # parameter read now and then (not a heartbeat: that would count as a ground
                # station); once is not always enough while it boots.
                await loop.sock_sendto(sock, _ACTIVATE.pack(_MONITOR), addr)
                activated_s = time.monotonic()
            if ARDUCOPTER_READY.search(data):
                return

    # --- common --------------------------------------------------------------------------------

    async def _spawn(self, argv: list[str], env: dict[str, str]) -> None:
        if self._log is None or self.workdir is None:
            raise RuntimeError("firmware: _spawn before start() set the log and working directory")
        log = self._log.open("wb")
        try:
            self._proc = await asyncio.create_subprocess_exec(
                *argv,
                cwd=str(self.workdir),
                env=env,
                stdin=asyncio.subprocess.DEVNULL,
                stdout=asyncio.subprocess.PIPE,
                stderr=asyncio.subprocess.STDOUT,
                start_new_session=True,
                preexec_fn=_die_with_parent,
            )
        except OSError as exc:
            log.close()
            raise MissionError(f"cannot start {argv[0]}: {exc}") from None
        self._drain = asyncio.create_task(self._drain_output(log), name="firmware-output")

    async def _drain_output(self, out: BinaryIO) -> None:
        proc = self._proc
        if proc is None or proc.stdout is None:
            return
        try:
            while raw := await proc.stdout.readline():
                out.write(raw)
                out.flush()
                self._lines.put_nowait(raw)
        finally:
            out.close()
            self._lines.put_nowait(b"")

    async def _wait_for_output(self, check: Callable[[bytes], bool], what: str) -> None:
        try:
            async with asyncio.timeout(self.request.ready_timeout_s):
                while True:
                    line = await self._lines.get()
                    if not line:
                        raise MissionError(
                            f"{self.request.kind} exited before it was ready "
                            f"(code {self._proc.returncode if self._proc else None}); "
                            f"its output: {self._log}"
                        )
                    if check(line):
                        return
        except TimeoutError:
            raise MissionError(
                f"{self.request.kind} did not print {what!r} within "
                f"{self.request.ready_timeout_s:g} s; its output: {self._log}"
            ) from None

    def _check_alive(self) -> None:
        if self._proc is not None and self._proc.returncode is not None:
            raise MissionError(
                f"{self.request.kind} exited (code {self._proc.returncode}); "
                f"its output: {self._log}"
            )

    async def close(self, grace_s: float = 5.0) -> None:
        """SIGTERM, then SIGKILL after ``grace_s``; removes a temporary working directory.
        Idempotent."""
        proc, self._proc = self._proc, None
        if proc is not None and proc.returncode is None:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(proc.pid, signal.SIGTERM)
            try:
                async with asyncio.timeout(grace_s):
                    await proc.wait()
            except TimeoutError:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(proc.pid, signal.SIGKILL)
                await proc.wait()
        if self._drain is not None:
            with contextlib.suppress(asyncio.CancelledError, Exception):
                async with asyncio.timeout(2.0):
                    await self._drain
            self._drain = None
        if self._lock_fd is not None:
            os.close(self._lock_fd)
            self._lock_fd = None
        if self._own_workdir and self.workdir is not None and self.workdir.exists():
            shutil.rmtree(self.workdir, ignore_errors=True)


@contextlib.asynccontextmanager
async def firmware_process(request: FirmwareRequest) -> AsyncIterator[FirmwareProcess]:
    """Start the firmware, wait until it is ready to arm, stop it at the end of the block."""
    fw = FirmwareProcess(request)
    try:
        await fw.start()
        yield fw
    finally:
        await fw.close()


# --- helpers ---------------------------------------------------------------------------------


def _die_with_parent() -> None:
    """In the child before exec: SIGTERM it when we die, even by SIGKILL (Linux)."""
    if sys.platform.startswith("linux"):
        import ctypes

        ctypes.CDLL(None, use_errno=True).prctl(1, int(signal.SIGTERM))  # PR_SET_PDEATHSIG


def _param_text(value: float) -> str:
    return str(int(value)) if float(value).is_integer() else repr(float(value))


def _patch_px4_mavlink_rc(text: str, ports: Mapping[str, int]) -> str:
    """PX4's px4-rc.mavlink with each port variable set to ours (and no shared port for
    instances above 9)."""
    out = []
    for line in text.splitlines():
        stripped = line.strip()
        if stripped.startswith('[ "$px4_instance" -gt 9 ]'):
            continue
        name = stripped.split("=", 1)[0]
        if "=" in stripped and name in ports:
            indent = line[: len(line) - len(line.lstrip())]
            line = f"{indent}{name}={ports[name]}"
        elif stripped.startswith("mavlink start") and "$udp_gcs_port_local" in stripped and (
            " -o " not in stripped
        ):
            # The GCS link sends to a fixed port of ours (stock: 14550 until it hears a client,
            # then only to the first client): watchers listen there, one after the other.
            line = f"{line} -o {ports['udp_gcs_port_remote']}"
        out.append(line)
    text_out = "\n".join(out)
    missing = [n for n in ("udp_offboard_port_remote", "udp_gcs_port_local")
               if f"{n}={ports[n]}" not in text_out]
    if f"-o {ports['udp_gcs_port_remote']}" not in text_out:
        missing.append("GCS 'mavlink start'")
    if missing:
        raise MissionError(f"PX4's px4-rc.mavlink has no {', '.join(missing)} line to patch")
    return "\n".join(out) + "\n"


def _free_udp_ports(count: int) -> list[int]:
    with contextlib.ExitStack() as stack:
        ports = []
        for _ in range(count):
            sock = stack.enter_context(socket.socket(socket.AF_INET, socket.SOCK_DGRAM))
            sock.bind((LOOPBACK, 0))
            ports.append(int(sock.getsockname()[1]))
        return ports


def _free_px4_instance(limit: int = 100) -> tuple[int, int]:
    """The first PX4 instance whose lock (/tmp/px4_lock-N) is free, and the fd of our own marker
    lock on it (held until the instance stops)."""
    for instance in range(limit):
        path = f"/tmp/px4_lock-{instance}"
        try:
            fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o666)
        except OSError:
            continue
        try:  # PX4 holds a POSIX record lock on it while it runs
            fcntl.lockf(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            os.close(fd)
            continue
        # PX4 takes this lock itself: let go of it, but keep a marker of ours (flock) so that
        # a second launcher of ours does not pick the instance before PX4 has locked it.
        fcntl.lockf(fd, fcntl.LOCK_UN)
        marker = f"/tmp/companion_px4_instance-{instance}"
        mfd = os.open(marker, os.O_RDWR | os.O_CREAT, 0o666)
        os.close(fd)
        try:
            fcntl.flock(mfd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            os.close(mfd)
            continue
        return instance, mfd
    raise MissionError(f"no free PX4 instance in 0-{limit - 1} (all /tmp/px4_lock-N are taken)")


def _port_free(kind: int, port: int) -> bool:
    with socket.socket(socket.AF_INET, kind) as sock:
        try:
            sock.bind((LOOPBACK, port))
        except OSError:
            return False
    return True


def _free_arducopter_instance(limit: int = 60) -> tuple[int, int]:
    """An ArduCopter ``-I`` whose TCP (5760..5763 + 10N) and sim UDP (5501..5503 + 10N, 9002 +
    10N) ports are free, and the fd of our marker lock on it (so that two launchers of ours
    starting together do not pick the same one)."""
    for instance in range(1, limit):
        base = 10 * instance
        tcp = [5760 + base + k for k in range(4)]
        udp = [5501 + base + k for k in range(3)] + [9002 + base, 9003 + base]
        if not (
            all(_port_free(socket.SOCK_STREAM, p) for p in tcp)
            and all(_port_free(socket.SOCK_DGRAM, p) for p in udp)
        ):
            continue
        fd = os.open(f"/tmp/companion_arducopter_instance-{instance}", os.O_RDWR | os.O_CREAT,
                     0o666)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            os.close(fd)
            continue
        return instance, fd
    raise MissionError(f"no ArduCopter instance in 1-{limit - 1} with free ports")
