"""MAVLink 2 message signing for the autopilot link: the key, the timestamp, sign and verify.

MAVLink 2 signing (https://mavlink.io/en/guide/message_signing.html) appends 13 bytes to a packet:
``link_id`` (1), ``timestamp`` (6, little-endian, units of 10 us since 2015-01-01 00:00 UTC) and
the first 6 bytes of ``SHA-256(secret_key + header + payload + crc + link_id + timestamp)``. The
header's ``incompat_flags`` bit 0 says the packet is signed; the CRC covers that flag, so adding or
removing a signature recomputes the CRC. Everything here works on raw packet bytes (no decode and
re-encode), so what MAVSDK sent is what the autopilot gets, byte for byte, plus the signature.

* :func:`load_key` reads the 32-byte secret (64 hex digits, or 32 raw bytes) and refuses a key
  file that anyone but its owner can read, or that belongs to another user.
* :class:`TimestampStore` never lets a timestamp be used twice, across restarts and crashes: it
  persists a high-water mark :data:`RESERVE_UNITS` ahead of the timestamps actually used, so a
  restart (even after ``kill -9``) starts past anything that was ever sent.
* :class:`Signer` signs outgoing packets and verifies incoming ones with the replay rules of the
  MAVLink C library: per stream (link id, system, component) a timestamp must grow; a new stream
  may start at most :data:`NEW_STREAM_WINDOW_UNITS` (60 s) behind our own clock.

The packet framing helpers (:func:`split_packets`, :class:`Packet`) are shared with the relay.
"""

from __future__ import annotations

import enum
import hashlib
import hmac
import os
import stat
import struct
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

from pymavlink.dialects.v20 import all as all_dialects
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.errors import CompanionError

__all__ = [
    "KEY_LEN",
    "KeyFileError",
    "Packet",
    "Signer",
    "TimestampStore",
    "Verdict",
    "generate_key_file",
    "load_key",
    "mavlink_timestamp_now",
    "split_packets",
]

KEY_LEN = 32
STX_V1 = 0xFE
STX_V2 = 0xFD
IFLAG_SIGNED = 0x01
SIGNATURE_LEN = 13
#: 2015-01-01 00:00:00 UTC as a Unix time: the MAVLink signing epoch.
EPOCH_2015_S = 1_420_070_400
UNITS_PER_S = 100_000  # timestamps count 10 us
#: A new stream may start this far behind our own timestamp (the C library's 60 s rule).
NEW_STREAM_WINDOW_UNITS = 60 * UNITS_PER_S
#: The persisted high-water mark runs this far ahead of the timestamps in use.
RESERVE_UNITS = 60 * UNITS_PER_S
_TIMESTAMP_MAX = (1 << 48) - 1


class KeyFileError(CompanionError):
    """The signing key (or its timestamp file) cannot be used; the message says why."""


def mavlink_timestamp_now(clock: Callable[[], float] = time.time) -> int:
    """The current MAVLink signing timestamp (10 us units since 2015-01-01 UTC)."""
    return max(0, int((clock() - EPOCH_2015_S) * UNITS_PER_S))


# --------------------------------------------------------------------------------------------
# The key file
# --------------------------------------------------------------------------------------------


def _check_private(path: Path, what: str) -> os.stat_result:
    try:
        st = path.stat()
    except FileNotFoundError:
        raise KeyFileError(
            f"{path}: no such {what}; create one with `companion signing keygen --key-file {path}`"
        ) from None
    except PermissionError:
        raise KeyFileError(f"{path}: permission denied reading the {what}") from None
    if not stat.S_ISREG(st.st_mode):
        raise KeyFileError(f"{path}: the {what} must be a regular file")
    if st.st_uid != os.geteuid():
        raise KeyFileError(
            f"{path}: the {what} belongs to uid {st.st_uid}, not to the service's user "
            f"(uid {os.geteuid()}); allowed: a file owned by the service's user, mode 0600 or 0400"
        )
    if st.st_mode & 0o077:
        raise KeyFileError(
            f"{path}: the {what} is accessible to group or others (mode "
            f"{stat.S_IMODE(st.st_mode):04o}); allowed: owner only, e.g. `chmod 600 {path}`"
        )
    return st


def load_key(path: str | Path) -> bytes:
    """The 32-byte secret from ``path`` (64 hex digits, whitespace allowed, or 32 raw bytes).

    Raises :class:`KeyFileError` if the file is missing, not the service user's, readable by
    group or others, or not a key.
    """
    path = Path(path)
    _check_private(path, "signing key file")
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise KeyFileError(f"{path}: cannot read the signing key file: {exc}") from None
    if len(data) == KEY_LEN and not _is_hex_text(data):
        key = data
    else:
        text = b"".join(data.split())
        try:
            key = bytes.fromhex(text.decode("ascii"))
        except (UnicodeDecodeError, ValueError):
            key = b""
        if len(key) != KEY_LEN:
            raise KeyFileError(
                f"{path}: not a signing key; allowed: 64 hexadecimal digits (32 bytes), e.g. "
                f"from `companion signing keygen --key-file {path}`"
            )
    if key == bytes(KEY_LEN):
        raise KeyFileError(f"{path}: an all-zero key disables signing on the autopilot; refused")
    return key


def _is_hex_text(data: bytes) -> bool:
    return all(c in b"0123456789abcdefABCDEF \t\r\n" for c in data)


def generate_key_file(path: str | Path) -> bytes:
    """Write a new random key to ``path`` (mode 0600, which must not exist yet); return it."""
    path = Path(path)
    key = os.urandom(KEY_LEN)
    try:
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    except FileExistsError:
        raise KeyFileError(f"{path}: already exists; refusing to overwrite a signing key") from None
    except OSError as exc:
        raise KeyFileError(f"{path}: cannot create the signing key file: {exc}") from None
    with os.fdopen(fd, "w", encoding="ascii") as f:
        f.write(key.hex() + "\n")
    return key


# --------------------------------------------------------------------------------------------
# The timestamp
# --------------------------------------------------------------------------------------------


class TimestampStore:
    """Outgoing signing timestamps that never repeat, across restarts.

    The file holds one decimal number: a timestamp larger than any ever used. :meth:`next` returns
    ``max(clock, last + 1, persisted mark at start)``; whenever the timestamps in use come within
    half of :data:`RESERVE_UNITS` of the mark, a new mark ``RESERVE_UNITS`` ahead is written
    (atomically: temporary file, fsync, rename). At most one write per 30 s at real time.
    """

    def __init__(self, path: str | Path, *, clock: Callable[[], float] = time.time) -> None:
        self.path = Path(path)
        self._clock = clock
        self._last = self._read()
        self._mark = self._last
        self._reserve(self._last)

    def _read(self) -> int:
        try:
            text = self.path.read_text(encoding="ascii").strip()
        except FileNotFoundError:
            return 0
        except (OSError, UnicodeDecodeError) as exc:
            raise KeyFileError(f"{self.path}: cannot read the signing timestamp: {exc}") from None
        try:
            value = int(text)
        except ValueError:
            raise KeyFileError(
                f"{self.path}: not a signing timestamp (expected one decimal number); delete it "
                "only if the key is replaced too (a reused timestamp lets old messages replay)"
            ) from None
        if not 0 <= value <= _TIMESTAMP_MAX:
            raise KeyFileError(f"{self.path}: signing timestamp {value} out of range")
        return value

    def _reserve(self, used: int) -> None:
        mark = min(max(used, mavlink_timestamp_now(self._clock)) + RESERVE_UNITS, _TIMESTAMP_MAX)
        tmp = self.path.with_name(self.path.name + ".tmp")
        try:
            fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
            with os.fdopen(fd, "w", encoding="ascii") as f:
                f.write(f"{mark}\n")
                f.flush()
                os.fsync(f.fileno())
            os.replace(tmp, self.path)
        except OSError as exc:
            raise KeyFileError(
                f"{self.path}: cannot persist the signing timestamp: {exc}"
            ) from None
        self._mark = mark

    @property
    def last(self) -> int:
        """The newest timestamp used (or the persisted mark at start)."""
        return self._last

    def observe(self, timestamp: int) -> None:
        """A verified incoming timestamp: ours must not fall behind it (the C library's rule)."""
        if timestamp > self._last:
            self._last = timestamp
            if self._last + RESERVE_UNITS // 2 >= self._mark:
                self._reserve(self._last)

    def next(self) -> int:
        """A timestamp larger than every one used before (persisting a new mark when needed)."""
        value = max(mavlink_timestamp_now(self._clock), self._last + 1)
        if value >= _TIMESTAMP_MAX:
            raise KeyFileError(f"{self.path}: the signing timestamp is exhausted")
        self._last = value
        if value + RESERVE_UNITS // 2 >= self._mark:
            self._reserve(value)
        return value


# --------------------------------------------------------------------------------------------
# Framing
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class Packet:
    """One MAVLink packet as raw bytes, with the header fields the relay needs."""

    raw: bytes
    version: int  # 1 or 2
    msg_id: int
    system_id: int
    component_id: int
    signed: bool
    #: False for a message id no pymavlink dialect knows (PX4's EVENT, 410, for one): framed by
    #: its length, CRC unchecked (the receiver checks it), and it cannot be re-signed or stripped.
    checked: bool = True

    @property
    def payload(self) -> bytes:
        start = 6 if self.version == 1 else 10
        return self.raw[start : start + self.raw[1]]

    def heartbeat_autopilot(self) -> int | None:
        """The HEARTBEAT's ``autopilot`` field, or None if this is not a HEARTBEAT."""
        if self.msg_id != mavlink.MAVLINK_MSG_ID_HEARTBEAT:
            return None
        payload = self.payload.ljust(9, b"\x00")  # MAVLink 2 trims trailing zeros
        return payload[5]


def _crc(data: bytes, crc_extra: int) -> int:
    crc = 0xFFFF
    for b in data + bytes((crc_extra,)):
        tmp = b ^ (crc & 0xFF)
        tmp = (tmp ^ (tmp << 4)) & 0xFF
        crc = ((crc >> 8) ^ (tmp << 8) ^ (tmp << 3) ^ (tmp >> 4)) & 0xFFFF
    return crc


def _crc_extra(msg_id: int) -> int | None:
    cls = all_dialects.mavlink_map.get(msg_id)
    return None if cls is None else int(cls.crc_extra)


def split_packets(data: bytes) -> Iterator[Packet | None]:
    """The packets in one datagram (or stream chunk that holds whole packets).

    Yields None for a stretch that is not a valid packet (bad CRC, truncated): the caller counts
    it. A message id that no dialect knows cannot be CRC-checked: it is framed by its length and
    yielded with ``checked=False``.
    """
    i, n = 0, len(data)
    while i < n:
        stx = data[i]
        if stx not in (STX_V1, STX_V2):
            j = _next_stx(data, i + 1)
            yield None
            i = j
            continue
        if i + 2 > n:
            yield None
            return
        length = data[i + 1]
        if stx == STX_V1:
            header, flags = 6, 0
            total = header + length + 2
            if i + total > n:
                yield None
                return
            msg_id = data[i + 5]
            sysid, compid = data[i + 3], data[i + 4]
        else:
            header = 10
            if i + header > n:
                yield None
                return
            flags = data[i + 2]
            total = header + length + 2 + (SIGNATURE_LEN if flags & IFLAG_SIGNED else 0)
            if i + total > n:
                yield None
                return
            msg_id = data[i + 7] | data[i + 8] << 8 | data[i + 9] << 16
            sysid, compid = data[i + 5], data[i + 6]
        extra = _crc_extra(msg_id)
        end_crc = i + header + length
        if extra is not None and _crc(data[i + 1 : end_crc], extra) != (
            data[end_crc] | data[end_crc + 1] << 8
        ):
            yield None
            i = _next_stx(data, i + 1)
            continue
        yield Packet(
            raw=bytes(data[i : i + total]),
            version=1 if stx == STX_V1 else 2,
            msg_id=msg_id,
            system_id=sysid,
            component_id=compid,
            signed=bool(flags & IFLAG_SIGNED),
            checked=extra is not None,
        )
        i += total


def _next_stx(data: bytes, start: int) -> int:
    hits = [p for p in (data.find(b"\xfd", start), data.find(b"\xfe", start)) if p >= 0]
    return min(hits) if hits else len(data)


def _with_flags(raw: bytes, flags: int, msg_id: int) -> bytes:
    """``raw`` (header + payload, without CRC) with new incompat flags and a fresh CRC."""
    body = bytearray(raw)
    body[2] = flags
    extra = _crc_extra(msg_id)
    if extra is None:
        raise ValueError(
            f"MAVLink message id {msg_id} is in no pymavlink dialect: without its CRC_EXTRA the "
            "packet cannot be re-framed (only packets with checked=True can be signed/stripped)"
        )
    crc = _crc(bytes(body[1:]), extra)
    return bytes(body) + struct.pack("<H", crc)


def strip_signature(packet: Packet) -> bytes:
    """The packet without its signature (flag cleared, CRC recomputed). An unknown message id
    (``checked`` False) stays signed: MAVLink receivers without a key accept signed packets."""
    if not packet.signed or not packet.checked:
        return packet.raw
    end = 10 + packet.raw[1]
    return _with_flags(packet.raw[:end], packet.raw[2] & ~IFLAG_SIGNED, packet.msg_id)


# --------------------------------------------------------------------------------------------
# Signing and verification
# --------------------------------------------------------------------------------------------


class Verdict(enum.Enum):
    """What :meth:`Signer.verify` found."""

    OK = "ok"
    UNSIGNED = "unsigned"  # no signature (MAVLink 1, or the flag clear)
    BAD_SIGNATURE = "bad_signature"  # wrong key or altered
    REPLAY = "replay"  # timestamp not newer than the stream's last
    #: Correctly signed, but a new stream more than 60 s behind our clock: a replay, or an
    #: autopilot whose clock lags (no GPS time yet). It catches up when it hears us (the C
    #: library adopts any newer timestamp), so the relay answers with a signed heartbeat.
    STALE = "stale"


class Signer:
    """Signs outgoing packets with the key and link id; verifies incoming ones."""

    def __init__(
        self,
        key: bytes,
        timestamps: TimestampStore,
        *,
        link_id: int = 0,
        clock: Callable[[], float] = time.time,
    ) -> None:
        if len(key) != KEY_LEN:
            raise KeyFileError(f"a signing key is {KEY_LEN} bytes, got {len(key)}")
        if not 0 <= link_id <= 255:
            raise KeyFileError(f"link_id {link_id}: allowed 0..255")
        self._key = key
        self._timestamps = timestamps
        self._link_id = link_id
        self._clock = clock
        self._streams: dict[tuple[int, int, int], int] = {}

    def _signature(self, signed_part: bytes, link_id: int, timestamp: int) -> bytes:
        tail = struct.pack("<BQ", link_id, timestamp)[:7]
        return hashlib.sha256(self._key + signed_part + tail).digest()[:6]

    def sign(self, packet: Packet) -> bytes | None:
        """``packet`` signed with the next timestamp; None for MAVLink 1 or an unknown message id
        (neither can be signed: the CRC, which covers the signed flag, needs the message's
        CRC_EXTRA)."""
        if packet.version != 2 or not packet.checked:
            return None
        end = 10 + packet.raw[1]
        body = _with_flags(packet.raw[:end], packet.raw[2] | IFLAG_SIGNED, packet.msg_id)
        timestamp = self._timestamps.next()
        tail = struct.pack("<BQ", self._link_id, timestamp)[:7]
        return body + tail + self._signature(body, self._link_id, timestamp)

    def verify(self, packet: Packet) -> Verdict:
        """Check the signature and the replay rules; on OK the stream's timestamp advances.

        A new stream (link id, system, component) may start at most 60 s behind the wall clock
        (:data:`NEW_STREAM_WINDOW_UNITS`); after that each timestamp must exceed the last.
        """
        if packet.version != 2 or not packet.signed:
            return Verdict.UNSIGNED
        raw = packet.raw
        end = len(raw) - SIGNATURE_LEN
        link_id = raw[end]
        timestamp = int.from_bytes(raw[end + 1 : end + 7], "little")
        expected = self._signature(raw[:end], link_id, timestamp)
        if not hmac.compare_digest(expected, raw[end + 7 :]):
            return Verdict.BAD_SIGNATURE
        stream = (link_id, packet.system_id, packet.component_id)
        last = self._streams.get(stream)
        if last is None:
            # Judged against the wall clock, not our outgoing timestamp: that one starts at the
            # persisted mark, up to RESERVE_UNITS ahead (as ArduPilot's does after a reboot).
            if timestamp + NEW_STREAM_WINDOW_UNITS < mavlink_timestamp_now(self._clock):
                return Verdict.STALE
        elif timestamp <= last:
            return Verdict.REPLAY
        self._streams[stream] = timestamp
        self._timestamps.observe(timestamp)
        return Verdict.OK
