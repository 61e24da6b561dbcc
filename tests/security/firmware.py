"""Finding and starting the real ArduCopter SITL of ``../shared/firmware`` (firmware tests)."""

from __future__ import annotations

import contextlib
import os
import random
import signal
import socket
import subprocess
from collections.abc import Iterator
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]


def firmware_dir() -> Path | None:
    """``$COMPANION_FIRMWARE_DIR``, else ``../shared/firmware`` from the project root (also one
    level further up, for a git work tree kept next to the checkout: ``wt/NAME``)."""
    env = os.environ.get("COMPANION_FIRMWARE_DIR")
    candidates = [Path(env)] if env else []
    candidates += [REPO.parent / "shared" / "firmware", REPO.parent.parent / "shared" / "firmware"]
    for path in candidates:
        if (path / "README.md").is_file():
            return path
    return None


def require_arducopter() -> Path:
    fw = firmware_dir()
    binary = None if fw is None else fw / "arducopter" / "arducopter"
    if binary is None or not os.access(binary, os.X_OK):
        pytest.skip(
            "real ArduCopter SITL not found (../shared/firmware/arducopter from the project root, "
            "or COMPANION_FIRMWARE_DIR)"
        )
    return binary


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _tcp_free(port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return False
    return True


def free_instance() -> int:
    """An ArduPilot SITL instance whose TCP ports (5760+10 I ...) are free right now."""
    for _ in range(50):
        instance = random.randint(20, 200)
        if all(_tcp_free(5760 + 10 * instance + k) for k in range(4)) and _tcp_free(
            5501 + 10 * instance
        ):
            return instance
    raise RuntimeError("no free ArduPilot SITL instance")


@contextlib.contextmanager
def running_arducopter(work: Path, serials: dict[int, int]) -> Iterator[subprocess.Popen[bytes]]:
    """ArduCopter (fresh EEPROM) with ``--serialN udpclient:127.0.0.1:PORT`` for each entry,
    every one of them MAVLink 2; stopped with SIGTERM."""
    binary = require_arducopter()
    work.mkdir(parents=True, exist_ok=True)
    extra = work / "serials.parm"
    extra.write_text("".join(f"SERIAL{n}_PROTOCOL 2\n" for n in serials if n > 0))
    args = [
        str(binary), "--model", "quad", "--speedup", "1", "-I", str(free_instance()), "--wipe",
        "--defaults", f"{binary.parent / 'copter.parm'},{extra}",
    ]
    for n, port in sorted(serials.items()):
        args += [f"--serial{n}", f"udpclient:127.0.0.1:{port}"]
    with open(work / "arducopter.log", "wb") as out:
        proc = subprocess.Popen(args, cwd=work, stdout=out, stderr=subprocess.STDOUT)
    try:
        yield proc
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
            try:
                proc.wait(10.0)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()


def require_px4() -> Path:
    fw = firmware_dir()
    root = None if fw is None else fw / "px4-sih"
    if root is None or not os.access(root / "bin" / "px4", os.X_OK):
        pytest.skip(
            "real PX4 SIH SITL not found (../shared/firmware/px4-sih from the project root, or "
            "COMPANION_FIRMWARE_DIR)"
        )
    return root


def _udp_free(port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return False
    return True


def free_px4_instance() -> int:
    """A PX4 instance 1..9 whose UDP ports (onboard 14540+I / 14580+I, GCS 18570+I) are free.
    (Instances above 9 all send their onboard link to 14549.)"""
    for instance in random.sample(range(1, 10), 9):
        ports = (14540, 14580, 18570, 14280, 14030, 13030, 13280, 19410, 19450)
        if all(_udp_free(p + instance) for p in ports):
            return instance
    raise RuntimeError("no free PX4 SITL instance")


def px4_copy(root: Path, dest: Path) -> Path:
    """A private copy of the PX4 folder whose ``bin/px4-*`` commands are symbolic links again
    (the startup script runs them; a copy that lost the links fails with "Permission denied")."""
    import shutil

    shutil.copytree(root, dest, symlinks=True)
    for entry in (dest / "bin").iterdir():
        if entry.name.startswith("px4-") and entry.suffix != ".sh" and not entry.is_symlink():
            entry.chmod(0o644)
            entry.unlink()
            entry.symlink_to("px4")
    for path in dest.rglob("*"):
        if not path.is_symlink():
            path.chmod(path.stat().st_mode | 0o200)
    return dest


@contextlib.contextmanager
def running_px4(
    work: Path, instance: int, env: dict[str, str]
) -> Iterator[subprocess.Popen[bytes]]:
    """PX4 SIH (quadrotor) on ``instance`` in ``work``, with extra environment (PX4_PARAM_*)."""
    root = px4_copy(require_px4(), work / "px4")
    run_dir = work / "run"  # (the caller may have put files here already)
    run_dir.mkdir(parents=True, exist_ok=True)
    full_env = {
        **os.environ, "HEADLESS": "1", "PX4_SYS_AUTOSTART": "10040", "PX4_SIMULATOR": "sihsim",
        "PX4_SIM_MODEL": "sihsim_quadx", **env,
    }
    with open(work / "px4.log", "wb") as out:
        proc = subprocess.Popen(
            [str(root / "bin" / "px4"), "-d", "-i", str(instance), "-w", str(run_dir),
             str(root / "etc")],
            cwd=run_dir, env=full_env, stdout=out, stderr=subprocess.STDOUT,
        )
    try:
        yield proc
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
            try:
                proc.wait(10.0)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
