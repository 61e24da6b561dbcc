"""`companion signing keygen` and `companion signing provision`: MAVLink 2 signing keys.

``keygen`` writes a new random key (mode 0600). ``provision`` opens the autopilot link of a
service config (the service must be stopped: it owns that port), waits for the autopilot's
heartbeat, sends SETUP_SIGNING with the key and a fresh timestamp (from the key's persisted
timestamp, so it is never reused), and checks that the autopilot's heartbeats then verify with
the key. ArduPilot stores the key and checks signatures on every link but SERIAL0 (its USB port);
PX4: see docs/threat-model.md.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer

_CONFIG_HELP = "Service config file: the link address and link.signing.key_file."


def _fail(message: str, code: int = 1) -> typer.Exit:
    typer.echo(f"error: {message}", err=True)
    return typer.Exit(code)


def _mavutil_address(address: str) -> str:
    scheme, _, rest = address.partition("://")
    mapping = {"udpin": "udpin:", "udpout": "udpout:", "tcpout": "tcp:"}
    if scheme not in mapping:
        raise _fail(
            f"{address!r}: provisioning opens udpin://, udpout:// or tcpout:// links "
            "(for a serial link, provision over the autopilot's USB port with a ground station)",
            2,
        )
    return mapping[scheme] + rest


def provision(
    address: str, key: bytes, timestamp: int, *, timeout_s: float = 30.0,
    target_system: int | None = None,
) -> dict[str, Any]:
    """Send SETUP_SIGNING to the autopilot on ``address``; return what was seen.

    Raises ``TimeoutError`` when no autopilot heartbeat arrives, or when its heartbeats do not
    verify with ``key`` afterwards.
    """
    import time

    from pymavlink import mavutil

    from companion.vehicle.relay import RELAY_COMPONENT_ID, RELAY_SYSTEM_ID

    conn: Any = mavutil.mavlink_connection(
        _mavutil_address(address),
        source_system=RELAY_SYSTEM_ID,
        source_component=RELAY_COMPONENT_ID,
        autoreconnect=False,
    )
    try:
        deadline = time.monotonic() + timeout_s
        heartbeat = None
        while time.monotonic() < deadline:
            msg = conn.recv_match(type="HEARTBEAT", blocking=True, timeout=0.5)
            if msg is None:
                conn.mav.heartbeat_send(18, 8, 0, 0, 0)  # udpout / tcp: say hello first
                continue
            if msg.autopilot != 8 and msg.get_srcComponent() == 1:
                heartbeat = msg
                break
        if heartbeat is None:
            raise TimeoutError(f"no autopilot heartbeat on {address} within {timeout_s:g} s")
        system = heartbeat.get_srcSystem() if target_system is None else target_system
        # Unsigned (an autopilot without a key), then signed with the key (one that has it).
        conn.mav.setup_signing_send(system, 1, key, timestamp)
        conn.setup_signing(
            key, sign_outgoing=True, allow_unsigned_callback=lambda *_: False,
            initial_timestamp=timestamp + 1,
        )
        conn.mav.setup_signing_send(system, 1, key, timestamp + 1)
        while time.monotonic() < deadline:
            msg = conn.recv_match(type="HEARTBEAT", blocking=True, timeout=0.5)
            if msg is not None and msg.get_srcSystem() == system and msg.get_signed():
                return {"system_id": system, "autopilot": int(heartbeat.autopilot), "signed": True}
        raise TimeoutError(
            f"system {system} took SETUP_SIGNING but its heartbeats do not verify with the key "
            f"within {timeout_s:g} s (does this autopilot support MAVLink 2 signing? Was it "
            "provisioned with another key before? Then provision over its USB port)"
        )
    finally:
        conn.close()


def register(app: typer.Typer) -> None:
    signing_app = typer.Typer(help="MAVLink 2 signing of the autopilot link.", no_args_is_help=True)
    app.add_typer(signing_app, name="signing")

    @signing_app.command("keygen")
    def keygen(
        key_file: Annotated[Path, typer.Option("--key-file", help="Where to write the key.")],
    ) -> None:
        """Write a new random 32-byte signing key (hex, mode 0600; never overwrites)."""
        from companion.vehicle.signing import KeyFileError, generate_key_file

        try:
            generate_key_file(key_file)
        except KeyFileError as exc:
            raise _fail(str(exc), 2) from None
        typer.echo(f"wrote {key_file} (mode 0600); set link.signing.key_file to it")

    @signing_app.command("provision")
    def provision_cmd(
        config: Annotated[Path, typer.Option("--config", "-c", help=_CONFIG_HELP)],
        timeout_s: Annotated[float, typer.Option("--timeout", min=1.0, max=600.0)] = 60.0,
        target_system: Annotated[
            int | None, typer.Option("--target-system", min=1, max=255,
                                     help="Default: the system id of the first autopilot heard.")
        ] = None,
    ) -> None:
        """Put the config's signing key on the autopilot (SETUP_SIGNING); stop the service
        first (it owns the link)."""
        from companion.config import load_config
        from companion.errors import ConfigError
        from companion.vehicle.signing import KeyFileError, TimestampStore, load_key

        try:
            cfg = load_config(config)
        except ConfigError as exc:
            raise _fail(str(exc), 2) from None
        signing = cfg.link.signing
        if signing.key_file is None:
            raise _fail(f"{config}: link.signing.key_file is not set; allowed: a key file path", 2)
        try:
            key = load_key(signing.key_file)
            timestamp = TimestampStore(signing.timestamp_path()).next()
        except KeyFileError as exc:
            raise _fail(str(exc), 2) from None
        try:
            seen = provision(cfg.link.address, key, timestamp, timeout_s=timeout_s,
                             target_system=target_system)
        except OSError as exc:
            raise _fail(
                f"cannot open {cfg.link.address}: {exc} (is the service running?)"
            ) from None
        except TimeoutError as exc:
            raise _fail(str(exc)) from None
        typer.echo(
            f"provisioned system {seen['system_id']}: its heartbeats are signed with "
            f"{signing.key_file}"
        )
