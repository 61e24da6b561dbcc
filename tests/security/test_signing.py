"""MAVLink 2 signing on raw packets: the key file, the timestamp store, sign and verify.

Cross-checked against pymavlink's own implementation (``MAVLink.signing``), which is what the
SITL persona and many ground stations use: what we sign pymavlink accepts, what pymavlink signs we
accept, and a wrong key, an unsigned packet or a replay are refused.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.vehicle.signing import (
    RESERVE_UNITS,
    KeyFileError,
    Packet,
    Signer,
    TimestampStore,
    Verdict,
    generate_key_file,
    load_key,
    mavlink_timestamp_now,
    split_packets,
    strip_signature,
)

KEY = bytes(range(1, 33))
OTHER_KEY = bytes(range(2, 34))


def _heartbeat(mav: mavlink.MAVLink) -> bytes:
    return mav.heartbeat_encode(2, 3, 81, 4, 3).pack(mav)


def _packet(raw: bytes) -> Packet:
    (packet,) = list(split_packets(raw))
    assert packet is not None
    return packet


def _signer(tmp_path: Path, key: bytes = KEY, **kw: object) -> Signer:
    return Signer(key, TimestampStore(tmp_path / "ts"), **kw)  # type: ignore[arg-type]


def _pymavlink(key: bytes, *, sign: bool, system: int = 1) -> mavlink.MAVLink:
    mav = mavlink.MAVLink(None, srcSystem=system, srcComponent=1)
    mav.signing.secret_key = key
    mav.signing.link_id = 3
    mav.signing.timestamp = mavlink_timestamp_now()
    mav.signing.sign_outgoing = sign
    return mav


# --- the key file -----------------------------------------------------------------------------


def test_generated_key_file_is_owner_only_and_loads(tmp_path: Path) -> None:
    path = tmp_path / "link.key"
    key = generate_key_file(path)
    assert os.stat(path).st_mode & 0o777 == 0o600
    assert load_key(path) == key
    with pytest.raises(KeyFileError, match="already exists"):
        generate_key_file(path)


@pytest.mark.parametrize("mode", [0o640, 0o604, 0o644, 0o660])
def test_group_or_world_readable_key_is_refused(tmp_path: Path, mode: int) -> None:
    path = tmp_path / "link.key"
    generate_key_file(path)
    path.chmod(mode)
    with pytest.raises(KeyFileError, match=rf"group or others \(mode {mode:04o}\).*chmod 600"):
        load_key(path)


def test_key_file_errors_name_the_problem(tmp_path: Path) -> None:
    with pytest.raises(KeyFileError, match="no such signing key file.*keygen"):
        load_key(tmp_path / "missing.key")
    bad = tmp_path / "bad.key"
    bad.write_text("not hex at all\n")
    bad.chmod(0o600)
    with pytest.raises(KeyFileError, match="64 hexadecimal digits"):
        load_key(bad)
    zero = tmp_path / "zero.key"
    zero.write_text("00" * 32)
    zero.chmod(0o600)
    with pytest.raises(KeyFileError, match="all-zero"):
        load_key(zero)


# --- timestamps ---------------------------------------------------------------------------------


def test_timestamps_grow_and_never_repeat_across_restarts(tmp_path: Path) -> None:
    frozen = [1.7e9]
    store = TimestampStore(tmp_path / "ts", clock=lambda: frozen[0])
    first = [store.next() for _ in range(1000)]
    assert all(b > a for a, b in zip(first, first[1:], strict=False))
    # A restart (even after kill -9: nothing written at exit) with the clock stepped BACK an hour.
    frozen[0] -= 3600.0
    again = TimestampStore(tmp_path / "ts", clock=lambda: frozen[0])
    assert again.next() > first[-1]


def test_the_mark_is_persisted_ahead_of_use(tmp_path: Path) -> None:
    now = [1.7e9]
    store = TimestampStore(tmp_path / "ts", clock=lambda: now[0])
    used = store.next()
    mark = int((tmp_path / "ts").read_text())
    assert mark >= used + RESERVE_UNITS - 1
    now[0] += 45.0  # past half the reserve: a new mark goes out before it could be overtaken
    later = store.next()
    assert int((tmp_path / "ts").read_text()) > later


def test_corrupt_timestamp_file_is_an_error_not_a_reset(tmp_path: Path) -> None:
    (tmp_path / "ts").write_text("garbage")
    with pytest.raises(KeyFileError, match="not a signing timestamp"):
        TimestampStore(tmp_path / "ts")


# --- sign and verify, against pymavlink ---------------------------------------------------------


def test_what_we_sign_pymavlink_accepts(tmp_path: Path) -> None:
    signer = _signer(tmp_path)
    plain = _heartbeat(mavlink.MAVLink(None, srcSystem=245, srcComponent=190))
    signed = signer.sign(_packet(plain))
    assert signed is not None and len(signed) == len(plain) + 13
    receiver = _pymavlink(KEY, sign=False)
    receiver.signing.allow_unsigned_callback = lambda *_: False
    (msg,) = receiver.parse_buffer(signed)
    assert msg.get_type() == "HEARTBEAT" and msg.get_signed()
    wrong = _pymavlink(OTHER_KEY, sign=False)
    wrong.signing.allow_unsigned_callback = lambda *_: False
    wrong.robust_parsing = True
    assert [m.get_type() for m in wrong.parse_buffer(signed) or []] != ["HEARTBEAT"]


def test_what_pymavlink_signs_we_accept_once(tmp_path: Path) -> None:
    signer = _signer(tmp_path)
    mav = _pymavlink(KEY, sign=True)
    raw = _heartbeat(mav)
    packet = _packet(raw)
    assert packet.signed
    assert signer.verify(packet) is Verdict.OK
    assert signer.verify(packet) is Verdict.REPLAY  # the same packet again
    stripped = strip_signature(packet)
    plain = _packet(stripped)
    assert not plain.signed and len(stripped) == len(raw) - 13
    (msg,) = mavlink.MAVLink(None).parse_buffer(stripped)
    assert msg.get_type() == "HEARTBEAT" and msg.autopilot == 3


def test_wrong_key_and_unsigned_are_rejected(tmp_path: Path) -> None:
    signer = _signer(tmp_path)
    assert signer.verify(_packet(_heartbeat(_pymavlink(OTHER_KEY, sign=True)))) is (
        Verdict.BAD_SIGNATURE
    )
    assert signer.verify(_packet(_heartbeat(_pymavlink(KEY, sign=False)))) is Verdict.UNSIGNED
    v1 = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    v1.WIRE_PROTOCOL_VERSION = "1.0"
    assert signer.verify(_packet(_heartbeat(v1))) is Verdict.UNSIGNED


def test_altered_signed_packet_is_rejected(tmp_path: Path) -> None:
    signer = _signer(tmp_path)
    raw = bytearray(_heartbeat(_pymavlink(KEY, sign=True)))
    raw[-1] ^= 0x01  # the signature itself (the CRC does not cover it)
    assert signer.verify(_packet(bytes(raw))) is Verdict.BAD_SIGNATURE


def test_new_stream_far_behind_the_clock_is_stale(tmp_path: Path) -> None:
    signer = _signer(tmp_path)
    old = _pymavlink(KEY, sign=True)
    old.signing.timestamp = mavlink_timestamp_now() - 120 * 100_000  # two minutes ago
    assert signer.verify(_packet(_heartbeat(old))) is Verdict.STALE


def test_garbage_and_bad_crc_are_not_packets() -> None:
    raw = bytearray(_heartbeat(mavlink.MAVLink(None, srcSystem=1, srcComponent=1)))
    raw[12] ^= 0xFF  # payload byte: CRC mismatch
    assert list(split_packets(bytes(raw))) == [None]
    assert None in list(split_packets(b"\x00\x01\x02hello"))
    two = _heartbeat(mavlink.MAVLink(None, srcSystem=1, srcComponent=1)) * 2
    assert [p is not None for p in split_packets(two)] == [True, True]


def test_unknown_message_ids_are_framed_unchecked_and_never_signed(tmp_path: Path) -> None:
    """PX4 sends ids no pymavlink dialect knows (EVENT, 410): they pass (the receiver checks
    their CRC), verify when signed, stay signed (the CRC covers the flag), and cannot be signed."""
    mav = _pymavlink(KEY, sign=True)
    raw = bytearray(_heartbeat(mav))
    # Re-label it as id 410 and re-sign: a well-formed signed packet of an unknown id.
    raw[7:10] = (410).to_bytes(3, "little")
    from companion.vehicle.signing import SIGNATURE_LEN

    body = bytes(raw[: -SIGNATURE_LEN])
    tail = bytes(raw[-SIGNATURE_LEN : -6])
    import hashlib

    signature = hashlib.sha256(KEY + body + tail).digest()[:6]
    packet = _packet(body + tail + signature)
    assert not packet.checked and packet.msg_id == 410 and packet.signed
    signer = _signer(tmp_path)
    assert signer.verify(packet) is Verdict.OK
    assert strip_signature(packet) == packet.raw
    assert signer.sign(packet) is None
