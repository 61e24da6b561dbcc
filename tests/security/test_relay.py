"""The filtering relay on loopback, with raw UDP sockets standing in for the autopilot, a
spoofer and MAVSDK (the real-MAVSDK path is in test_spoofing_sitl.py)."""

from __future__ import annotations

import logging
import socket
from collections.abc import Iterator
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.config import parse_config
from companion.errors import ConfigError, VehicleError
from companion.vehicle.relay import LinkRelay, build_relay
from companion.vehicle.signing import (
    Signer,
    TimestampStore,
    generate_key_file,
    mavlink_timestamp_now,
)

KEY = bytes(range(1, 33))
WRONG = bytes(range(5, 37))


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class Peer:
    """A UDP socket speaking MAVLink as ``system``/``component`` (optionally signing)."""

    def __init__(self, system: int, component: int = 1, key: bytes | None = None) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.3)
        self.mav = mavlink.MAVLink(None, srcSystem=system, srcComponent=component)
        self.parser = mavlink.MAVLink(None)
        self.parser.robust_parsing = True
        if key is not None:
            self.mav.signing.secret_key = key
            self.mav.signing.link_id = 1
            self.mav.signing.timestamp = mavlink_timestamp_now()
            self.mav.signing.sign_outgoing = True

    @property
    def address(self) -> tuple[str, int]:
        return ("127.0.0.1", int(self.sock.getsockname()[1]))

    def heartbeat(self, autopilot: int = mavlink.MAV_AUTOPILOT_PX4) -> bytes:
        return self.mav.heartbeat_encode(2, autopilot, 81, 0x00060000, 4).pack(self.mav)

    def send(self, data: bytes, port: int) -> None:
        self.sock.sendto(data, ("127.0.0.1", port))

    def received(self, timeout_s: float = 0.3) -> list[object]:
        self.sock.settimeout(timeout_s)
        out: list[object] = []
        while True:
            try:
                data, _ = self.sock.recvfrom(65535)
            except TimeoutError:
                return out
            out += [m for m in self.parser.parse_buffer(data) or [] if m.get_type() != "BAD_DATA"]
            self.sock.settimeout(0.05)

    def close(self) -> None:
        self.sock.close()


@pytest.fixture
def peers() -> Iterator[dict[str, Peer]]:
    made = {
        "autopilot": Peer(1),
        "spoofer": Peer(1),
        "other": Peer(7),
        "mavsdk": Peer(245, 190),
    }
    yield made
    for p in made.values():
        p.close()


def _start(relay: LinkRelay, mavsdk: Peer) -> int:
    relay.start()
    port = int(relay.mavsdk_address.rsplit(":", 1)[1])
    mavsdk.send(mavsdk.heartbeat(mavlink.MAV_AUTOPILOT_INVALID), port)  # MAVSDK says hello
    return port


def _types(msgs: list[object]) -> list[str]:
    return [m.get_type() for m in msgs]  # type: ignore[attr-defined]


def test_locks_onto_the_first_autopilot_and_drops_everyone_else(peers: dict[str, Peer]) -> None:
    vehicle_port = _free_port()
    relay = LinkRelay(f"udpin://127.0.0.1:{vehicle_port}")
    ap, spoofer, other, mavsdk = (peers[k] for k in ("autopilot", "spoofer", "other", "mavsdk"))
    try:
        mav_port = _start(relay, mavsdk)
        assert relay.mavsdk_address.startswith("udpout://127.0.0.1:")
        ap.send(ap.heartbeat(), vehicle_port)
        assert _types(mavsdk.received()) == ["HEARTBEAT"]
        assert relay.status().locked_source == f"127.0.0.1:{ap.address[1]}"
        assert relay.status().security_events == 0

        # A second source claiming system 1: dropped, and a security event.
        spoofer.send(spoofer.heartbeat(), vehicle_port)
        gpi = spoofer.mav.global_position_int_encode(0, 0, 0, 0, 0, 0, 0, 0, 0).pack(spoofer.mav)
        spoofer.send(gpi, vehicle_port)
        # Another system from another source: dropped, no event.
        other.send(other.heartbeat(), vehicle_port)
        assert mavsdk.received() == []
        status = relay.status()
        assert status.security_events == 2
        assert status.last_event is not None and status.last_event.kind == "spoofed_autopilot"
        assert status.last_event.source == f"127.0.0.1:{spoofer.address[1]}"
        assert "GLOBAL_POSITION_INT" in status.last_event.detail

        # MAVSDK's traffic goes to the autopilot only.
        mavsdk.send(
            mavsdk.mav.command_long_encode(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0).pack(mavsdk.mav),
            mav_port,
        )
        assert _types(ap.received()) == ["COMMAND_LONG"]
        assert spoofer.received(0.1) == [] and other.received(0.1) == []
    finally:
        relay.close()
        relay.close()  # idempotent


def test_no_lock_on_a_non_autopilot_heartbeat(peers: dict[str, Peer]) -> None:
    vehicle_port = _free_port()
    relay = LinkRelay(f"udpin://127.0.0.1:{vehicle_port}")
    gcs, mavsdk, ap = peers["other"], peers["mavsdk"], peers["autopilot"]
    try:
        _start(relay, mavsdk)
        gcs.send(gcs.heartbeat(mavlink.MAV_AUTOPILOT_INVALID), vehicle_port)  # a GCS, not an AP
        assert mavsdk.received() == [] and relay.status().locked_source is None
        ap.send(ap.heartbeat(), vehicle_port)
        assert _types(mavsdk.received()) == ["HEARTBEAT"]
    finally:
        relay.close()


def test_configured_source_only(peers: dict[str, Peer]) -> None:
    vehicle_port = _free_port()
    ap, spoofer, mavsdk = peers["autopilot"], peers["spoofer"], peers["mavsdk"]
    relay = LinkRelay(f"udpin://127.0.0.1:{vehicle_port}", allowed_source=ap.address)
    try:
        _start(relay, mavsdk)
        spoofer.send(spoofer.heartbeat(), vehicle_port)  # first, but not the configured source
        assert mavsdk.received() == []
        ap.send(ap.heartbeat(), vehicle_port)
        assert _types(mavsdk.received()) == ["HEARTBEAT"]
        assert relay.status().locked_source == f"127.0.0.1:{ap.address[1]}"
    finally:
        relay.close()


def _signing_relay(tmp_path: Path, port: int) -> LinkRelay:
    signer = Signer(KEY, TimestampStore(tmp_path / "ts"))
    return LinkRelay(
        f"udpin://127.0.0.1:{port}",
        signer=signer,
        allow_unsigned=frozenset({mavlink.MAVLINK_MSG_ID_RADIO_STATUS}),
    )


def test_signing_relay_verifies_in_and_signs_out(tmp_path: Path) -> None:
    vehicle_port = _free_port()
    ap, wrong, mavsdk = Peer(1, key=KEY), Peer(1, key=WRONG), Peer(245, 190)
    ap_plain = Peer(1)
    ap_plain.sock.close()
    ap_plain.sock = ap.sock  # the same source, sending unsigned
    relay = _signing_relay(tmp_path, vehicle_port)
    try:
        mav_port = _start(relay, mavsdk)
        ap.send(ap_plain.heartbeat(), vehicle_port)  # unsigned: no lock, nothing forwarded
        ap.send(wrong.mav.heartbeat_encode(2, 12, 81, 0, 4).pack(wrong.mav), vehicle_port)
        assert mavsdk.received() == []
        assert relay.status().locked_source is None
        ap.send(ap.heartbeat(), vehicle_port)  # correctly signed
        got = mavsdk.received()
        assert _types(got) == ["HEARTBEAT"] and not got[0].get_signed()  # type: ignore[attr-defined]
        radio = ap_plain.mav.radio_status_encode(200, 190, 100, 10, 20, 0, 0).pack(ap_plain.mav)
        ap.send(radio, vehicle_port)  # unsigned but on the allow-list
        ap.send(ap_plain.mav.global_position_int_encode(0, 0, 0, 0, 0, 0, 0, 0, 0).pack(
            ap_plain.mav), vehicle_port)  # unsigned, not allowed
        assert _types(mavsdk.received()) == ["RADIO_STATUS"]
        counters = relay.status().counters
        assert counters["rejected_unsigned"] == 2 and counters["rejected_bad_signature"] == 1

        # What MAVSDK sends arrives signed, and the autopilot's key verifies it.
        mavsdk.send(
            mavsdk.mav.command_long_encode(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0).pack(mavsdk.mav),
            mav_port,
        )
        verifier = mavlink.MAVLink(None)
        verifier.signing.secret_key = KEY
        verifier.signing.timestamp = mavlink_timestamp_now()
        verifier.signing.allow_unsigned_callback = lambda *_: False
        data, _ = ap.sock.recvfrom(65535)
        (msg,) = verifier.parse_buffer(data)
        assert msg.get_type() == "COMMAND_LONG" and msg.get_signed()
    finally:
        relay.close()
        for p in (ap, wrong, mavsdk):
            p.close()


def test_a_lagging_autopilot_clock_is_brought_forward(tmp_path: Path) -> None:
    vehicle_port = _free_port()
    ap, mavsdk = Peer(1, key=KEY), Peer(245, 190)
    ap.mav.signing.timestamp = mavlink_timestamp_now() - 300 * 100_000  # five minutes behind
    relay = _signing_relay(tmp_path, vehicle_port)
    try:
        _start(relay, mavsdk)
        ap.send(ap.heartbeat(), vehicle_port)
        assert mavsdk.received() == []  # too old for a new stream
        ap.parser.signing.secret_key = KEY
        ap.parser.signing.timestamp = ap.mav.signing.timestamp
        nudges = ap.received()
        assert _types(nudges) == ["HEARTBEAT"] and nudges[0].get_signed()  # type: ignore[attr-defined]
        # The autopilot adopts the newer timestamp (as the MAVLink C library does) and is heard.
        ap.mav.signing.timestamp = max(ap.mav.signing.timestamp, ap.parser.signing.timestamp)
        ap.send(ap.heartbeat(), vehicle_port)
        assert _types(mavsdk.received()) == ["HEARTBEAT"]
    finally:
        relay.close()
        ap.close()
        mavsdk.close()


def test_build_relay_from_config(tmp_path: Path) -> None:
    port = _free_port()
    assert build_relay(parse_config({"link": {"relay": False}}).link) is None
    serial = parse_config({"link": {"address": "serial:///dev/ttyAMA0:921600"}}).link
    assert build_relay(serial) is None  # point to point: MAVSDK opens it
    key = tmp_path / "link.key"
    generate_key_file(key)
    cfg = parse_config(
        {"link": {"address": f"udpin://127.0.0.1:{port}", "signing": {"key_file": str(key)}}}
    ).link
    relay = build_relay(cfg)
    assert relay is not None
    try:
        relay.start()
        assert relay.status().signing is True
        assert (tmp_path / "link.key.timestamp").exists()
    finally:
        relay.close()
    key.chmod(0o644)
    with pytest.raises(Exception, match="group or others"):
        build_relay(cfg)



def test_misuse_is_a_clear_error_not_an_assert() -> None:
    """Holds under ``python -O`` too: typed errors, not asserts."""
    relay = LinkRelay(f"udpin://127.0.0.1:{_free_port()}")
    with pytest.raises(VehicleError, match=r"mavsdk_address is known only after start\(\)"):
        _ = relay.mavsdk_address
    relay.start()
    try:
        assert relay.mavsdk_address.startswith("udpout://127.0.0.1:")
    finally:
        relay.close()
    with pytest.raises(ConfigError, match="link.signing.key_file is not set"):
        parse_config({}).link.signing.timestamp_path()

def test_tcpout_link_frames_a_byte_stream(peers: dict[str, Peer]) -> None:
    """ArduPilot's SITL serves MAVLink on TCP (5760): packets arrive split and glued together."""
    import time

    server = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    server.bind(("127.0.0.1", 0))
    server.listen(1)
    ap, mavsdk = peers["autopilot"], peers["mavsdk"]
    relay = LinkRelay(f"tcpout://localhost:{server.getsockname()[1]}")
    try:
        relay.start()
        conn, _ = server.accept()
        conn.settimeout(1.0)
        mav_port = int(relay.mavsdk_address.rsplit(":", 1)[1])
        mavsdk.send(mavsdk.heartbeat(mavlink.MAV_AUTOPILOT_INVALID), mav_port)
        time.sleep(0.1)
        data = ap.heartbeat() + ap.mav.attitude_encode(1, 0.1, 0.2, 0.3, 0, 0, 0).pack(ap.mav)
        conn.sendall(data[:7])  # half a header
        time.sleep(0.05)
        conn.sendall(data[7:])
        assert _types(mavsdk.received()) == ["HEARTBEAT", "ATTITUDE"]
        assert relay.status().locked_source == f"127.0.0.1:{server.getsockname()[1]}"
        mavsdk.send(
            mavsdk.mav.command_long_encode(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0).pack(mavsdk.mav),
            mav_port,
        )
        time.sleep(0.2)
        got = mavlink.MAVLink(None).parse_buffer(conn.recv(65535))
        assert [m.get_type() for m in got or []] == ["HEARTBEAT", "COMMAND_LONG"]  # hello first
        conn.close()
    finally:
        relay.close()
        server.close()


def test_udpout_link_believes_only_its_peer(peers: dict[str, Peer]) -> None:
    """PX4's GCS port answers whoever spoke first: the relay speaks first, from a fixed port."""
    ap, spoofer, mavsdk = peers["autopilot"], peers["spoofer"], peers["mavsdk"]
    relay = LinkRelay(f"udpout://127.0.0.1:{ap.address[1]}")
    try:
        mav_port = _start(relay, mavsdk)
        hello = ap.sock.recvfrom(65535)  # MAVSDK's heartbeat, through the relay
        ap.sock.sendto(ap.heartbeat(), hello[1])
        spoofer.sock.sendto(spoofer.heartbeat(), hello[1])  # the kernel drops it (connected)
        assert _types(mavsdk.received()) == ["HEARTBEAT"]
        assert relay.status().counters.get("dropped_foreign", 0) == 0
        assert mav_port > 0
    finally:
        relay.close()


def test_with_signing_a_rebooted_autopilot_on_a_new_port_is_followed(tmp_path: Path) -> None:
    """ArduPilot's udpclient sends from a new port after a reboot: with signing, its signed
    heartbeat moves the lock once the old source is silent; an unsigned claim stays an event."""
    import time

    vehicle_port = _free_port()
    first, moved, spoofer, mavsdk = Peer(1, key=KEY), Peer(1, key=KEY), Peer(1), Peer(245, 190)
    moved.mav.signing.timestamp = first.mav.signing.timestamp + 1000  # the same key and clock
    signer = Signer(KEY, TimestampStore(tmp_path / "ts"))
    relay = LinkRelay(f"udpin://127.0.0.1:{vehicle_port}", signer=signer, relock_after_s=0.5)
    try:
        _start(relay, mavsdk)
        first.send(first.heartbeat(), vehicle_port)
        assert _types(mavsdk.received()) == ["HEARTBEAT"]
        moved.send(moved.heartbeat(), vehicle_port)  # too soon: the old source was just heard
        assert mavsdk.received() == [] and relay.status().security_events == 1
        time.sleep(0.6)
        spoofer.send(spoofer.heartbeat(), vehicle_port)  # unsigned: never moves the lock
        assert mavsdk.received() == [] and relay.status().security_events == 2
        moved.send(moved.heartbeat(), vehicle_port)  # signed, old source silent: move
        moved.send(moved.heartbeat(), vehicle_port)
        assert _types(mavsdk.received()) == ["HEARTBEAT"]
        status = relay.status()
        assert status.locked_source == f"127.0.0.1:{moved.address[1]}"
        assert status.counters["relocks"] == 1 and status.security_events == 2
    finally:
        relay.close()
        for p in (first, moved, spoofer, mavsdk):
            p.close()


def test_without_signing_a_rebooted_autopilot_is_held_and_the_event_says_what_to_do() -> None:
    """Safe default kept: a new source is never believed without signing. The event tells a
    spoofer next to a live autopilot apart from an autopilot that fell silent and came back."""
    import time

    vehicle_port = _free_port()
    first, moved, mavsdk = Peer(1), Peer(1), Peer(245, 190)
    relay = LinkRelay(f"udpin://127.0.0.1:{vehicle_port}", relock_after_s=0.3)
    try:
        _start(relay, mavsdk)
        first.send(first.heartbeat(), vehicle_port)
        assert _types(mavsdk.received()) == ["HEARTBEAT"]
        moved.send(moved.heartbeat(), vehicle_port)  # the autopilot is still heard: a spoofer
        assert mavsdk.received() == []
        spoof = relay.status().last_event
        assert spoof is not None and spoof.kind == "spoofed_autopilot"
        assert f"find the sender at 127.0.0.1:{moved.address[1]}" in spoof.advice
        time.sleep(0.4)
        moved.send(moved.heartbeat(), vehicle_port)  # the autopilot fell silent: rebooted?
        assert mavsdk.received() == []  # still not believed
        status = relay.status()
        assert status.locked_source == f"127.0.0.1:{first.address[1]}"
        event = status.last_event
        assert event is not None and event.kind == "autopilot_new_source"
        assert f"now comes from 127.0.0.1:{moved.address[1]}" in event.detail
        assert f"127.0.0.1:{first.address[1]}, the autopilot until now, has been silent" in (
            event.detail)
        assert "restarted" in event.detail
        assert "restart the service" in event.advice and "link.allowed_source" in event.advice
        assert "link.signing" in event.advice
        assert event.as_dict()["advice"] == event.advice
    finally:
        relay.close()
        for p in (first, moved, mavsdk):
            p.close()

def _wait_for_datagrams(relay: LinkRelay, n: int, timeout_s: float = 5.0) -> None:
    import time

    deadline = time.monotonic() + timeout_s
    while relay.status().counters.get("datagrams_in", 0) < n and time.monotonic() < deadline:
        time.sleep(0.005)


def test_a_flood_from_many_ports_is_dropped_and_logs_stay_bounded(
    peers: dict[str, Peer], caplog: pytest.LogCaptureFixture
) -> None:
    vehicle_port = _free_port()
    relay = LinkRelay(f"udpin://127.0.0.1:{vehicle_port}")
    ap, mavsdk = peers["autopilot"], peers["mavsdk"]
    try:
        _start(relay, mavsdk)
        ap.send(ap.heartbeat(), vehicle_port)
        assert _types(mavsdk.received()) == ["HEARTBEAT"]
        with caplog.at_level("WARNING", logger="companion.vehicle.relay"):
            for i in range(400):  # 400 spoofers, each from its own port
                s = Peer(1)
                s.send(s.heartbeat(), vehicle_port)
                s.close()
                if i % 50 == 49:  # in bursts the socket buffer holds (no kernel drops on a
                    _wait_for_datagrams(relay, i + 2)  # loaded machine: 1 + i + 1 so far)
            mavsdk.received(0.5)
        assert relay.status().security_events == 400
        # The relay's warnings (an INFO record of its start can be captured too when an earlier
        # test in this process configured logging at INFO): one per source for the first 256,
        # then one shared.
        warnings = [
            r for r in caplog.records
            if r.name == "companion.vehicle.relay" and r.levelno >= logging.WARNING
        ]
        assert len(warnings) <= 257
        assert mavsdk.received(0.1) == []
    finally:
        relay.close()
