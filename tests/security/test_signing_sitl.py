"""MAVLink 2 signing end to end against the SITL vehicle (``python -m sitl --signing-key FILE``):
the service with ``link.signing`` flies it (arm, takeoff, start, land) through the signing relay,
and the SITL ignores a sender that does not sign with the key (unsigned, or signed with another
key), as a provisioned autopilot does.

Without signing in the SITL the service cannot even connect (the relay rejects every unsigned
autopilot message); without verification in the SITL the unsigned LAND below takes the vehicle
out of offboard (a pilot override).
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import os
import socket
import subprocess
import sys
from collections.abc import AsyncIterator
from pathlib import Path
from typing import Any

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.config import parse_config
from companion.service import run_service
from companion.vehicle.signing import generate_key_file, mavlink_timestamp_now
from tests.service.sitl_fixture import REPO, free_udp_port

pytestmark = [pytest.mark.sitl, pytest.mark.timeout(120)]

WRONG_KEY = bytes(range(1, 33))


@contextlib.asynccontextmanager
async def signing_sitl(tmp_path: Path, key_file: Path) -> AsyncIterator[dict[str, Any]]:
    """The SITL (PX4 persona, camera on) with ``--signing-key``; yields its ready line."""
    args = [
        sys.executable, "-m", "sitl", "--scenario", "sym2", "--autopilot", "px4",
        "--mavlink-port", str(free_udp_port()), "--bind-port", "0", "--camera-port", "0",
        "--control-port", "0", "--truth", str(tmp_path / "truth.jsonl"),
        "--signing-key", str(key_file),
    ]
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    proc = await asyncio.create_subprocess_exec(
        *args, cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL
    )
    try:
        assert proc.stdout is not None
        info = json.loads(await asyncio.wait_for(proc.stdout.readline(), 30.0))
        assert info["ready"] is True and info["signing"] is True
        yield info
    finally:
        if proc.returncode is None:
            proc.terminate()
            try:
                await asyncio.wait_for(proc.wait(), 10.0)
            except TimeoutError:
                proc.kill()
                await proc.wait()


def _land_commands() -> list[bytes]:
    """MAV_CMD_NAV_LAND for system 1 from a would-be GCS: unsigned, and signed with a wrong key."""
    unsigned = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    wrong = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    wrong.signing.secret_key, wrong.signing.sign_outgoing = WRONG_KEY, True
    wrong.signing.timestamp = mavlink_timestamp_now()
    out = []
    for mav in (unsigned, wrong):
        cmd = mav.command_long_encode(1, 1, mavlink.MAV_CMD_NAV_LAND, 0, 0, 0, 0, 0, 0, 0, 0)
        out.append(cmd.pack(mav))
    return out


async def test_signed_service_flies_the_signing_sitl_and_unsigned_senders_are_ignored(
    tmp_path: Path,
) -> None:
    key_file = tmp_path / "link.key"
    generate_key_file(key_file)
    async with signing_sitl(tmp_path, key_file) as info:
        cfg = parse_config(
            {
                "link": {"address": info["mavlink_url"], "connect_timeout_s": 20.0,
                         "health_timeout_s": 60.0, "arm_timeout_s": 60.0,
                         "signing": {"key_file": str(key_file)}},
                "camera": {"kind": "mjpeg", "url": info["camera_url"],
                           "width_px": 256, "height_px": 144},
                "recorder": {"enabled": False},
                "control_socket": {"enabled": False},
            },
            "<test>",
        )
        async with run_service(cfg) as svc:
            await svc.arm()
            await svc.takeoff(3.0)
            await svc.start()
            await asyncio.sleep(1.0)
            assert svc.status()["link"]["flight_mode"] == "offboard"

            # Someone on the vehicle's port without the key tells it to land: ignored.
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as attacker:
                for _ in range(10):
                    for packet in _land_commands():
                        attacker.sendto(packet, ("127.0.0.1", info["bind_port"]))
                    await asyncio.sleep(0.1)
            await asyncio.sleep(1.0)
            status = svc.status()
            assert status["link"]["flight_mode"] == "offboard", status["link"]
            assert status["loop"]["mode"] == "active", status["loop"]
            events = [e.name for e in svc.loop.events]  # type: ignore[union-attr]
            assert "pilot_override" not in events, events

            # Everything MAVSDK heard was signed by the SITL and verified by the relay, and
            # everything MAVSDK sent was signed (or the SITL would have ignored arm/takeoff).
            security = status["link_security"]
            assert security["signing"] is True and security["security_events"] == 0
            counters = security["counters"]
            assert counters.get("rejected_unsigned", 0) == 0, counters
            assert counters.get("rejected_bad_signature", 0) == 0, counters
            assert counters["to_mavsdk"] > 100 and counters["to_vehicle"] > 100, counters

            await svc.land()
            async with asyncio.timeout(30.0):
                while svc.status()["link"]["in_air"]:
                    await asyncio.sleep(0.2)


@pytest.mark.parametrize(
    ("content", "message"),
    [
        (None, "cannot read it"),
        (b"not a key\n", "allowed: 64 hexadecimal digits or 32 raw bytes"),
        (b"00" * 32 + b"\n", "all-zero key"),
    ],
)
def test_sitl_refuses_a_bad_signing_key(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], content: bytes | None, message: str
) -> None:
    from sitl.__main__ import main

    key_file = tmp_path / "bad.key"
    if content is not None:
        key_file.write_bytes(content)
    argv = ["--no-camera", "--mavlink-port", str(free_udp_port()), "--bind-port", "0",
            "--control-port", "0", "--truth", str(tmp_path / "t.jsonl"),
            "--signing-key", str(key_file)]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert f"--signing-key {key_file}" in err and message in err, err


def test_sitl_key_file_formats_match_the_companions(tmp_path: Path) -> None:
    from companion.vehicle.signing import load_key
    from sitl.signing import load_signing_key

    hex_file = tmp_path / "hex.key"
    generate_key_file(hex_file)  # what `companion signing keygen` writes
    assert load_signing_key(hex_file) == load_key(hex_file)
    raw_file = tmp_path / "raw.key"
    raw_file.write_bytes(WRONG_KEY)
    raw_file.chmod(0o600)
    assert load_signing_key(raw_file) == load_key(raw_file) == WRONG_KEY
