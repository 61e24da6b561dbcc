"""A filtering relay between the autopilot link and MAVSDK: only the autopilot is believed.

MAVSDK (4.x) takes every datagram on its ``udpin://`` port as MAVLink from a peer, adds any sender
as a peer and sends to it, and has no signing. So the service opens the autopilot link itself and
hands MAVSDK only what the autopilot said::

    autopilot <-- link.address (udpin/udpout/tcpout) --> LinkRelay <-- 127.0.0.1:P --> MAVSDK
                                                                       (udpout://127.0.0.1:P)

* **Source lock.** The relay locks onto the first source that sends an autopilot HEARTBEAT
  (component 1, ``autopilot`` not INVALID; with signing, correctly signed), or only onto
  ``link.allowed_source`` when configured. From then on it forwards to MAVSDK only what that
  source sends, and sends MAVSDK's traffic only to that source. Anything from another source is
  dropped before MAVSDK sees it; another source claiming the autopilot's system id is a
  **security event** (kept in :attr:`LinkRelay.events`, logged, shown by ``status``; the service
  then holds the vehicle and refuses ``start``). With signing only, a signed autopilot heartbeat
  from a new source moves the lock once the old source has been silent (:data:`RELOCK_AFTER_S`).
* **Signing** (when a :class:`~companion.vehicle.signing.Signer` is given): every packet from
  MAVSDK is signed on its way out; every packet from the autopilot must carry a valid signature
  (unsigned ones only for the message ids in ``allow_unsigned``, e.g. RADIO_STATUS, which a
  telemetry radio injects and cannot sign), and goes to MAVSDK with the signature removed.
* **MAVSDK's side** is a UDP socket on 127.0.0.1 with a kernel-chosen port; the relay answers only
  the first local sender (MAVSDK's heartbeat), so no other local process can take it over later.

The relay runs in its own thread (a ``selectors`` loop), so a busy or hung asyncio loop neither
delays nor stops the link, exactly as with MAVSDK alone (its own thread keeps re-sending the last
setpoint; the service's setpoint watchdog bounds that). Serial and ``tcpin://`` links are not
relayed (see :func:`relay_supported`).
"""

from __future__ import annotations

import collections
import contextlib
import logging
import math
import selectors
import socket
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import partial
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.config import LinkConfig
from companion.errors import VehicleError
from companion.vehicle.signing import (
    IFLAG_SIGNED,
    SIGNATURE_LEN,
    STX_V1,
    STX_V2,
    Packet,
    Signer,
    TimestampStore,
    Verdict,
    load_key,
    split_packets,
    strip_signature,
)

log = logging.getLogger(__name__)

__all__ = [
    "LinkRelay",
    "RelayStatus",
    "SecurityEvent",
    "build_relay",
    "parse_endpoint",
    "relay_supported",
]

Address = tuple[str, int]

_AUTOPILOT_COMPONENT = mavlink.MAV_COMP_ID_AUTOPILOT1
_AUTOPILOT_INVALID = mavlink.MAV_AUTOPILOT_INVALID
#: The relay's own heartbeat (sent only to bring a lagging autopilot's signing clock forward).
RELAY_SYSTEM_ID = 245
RELAY_COMPONENT_ID = mavlink.MAV_COMP_ID_ONBOARD_COMPUTER
_MAX_DATAGRAM = 65_535
_LOG_EVERY_S = 10.0
_LOG_KEYS_MAX = 256
_NUDGE_EVERY_S = 1.0
_TCP_RETRY_S = 1.0
#: With signing, a correctly signed autopilot heartbeat from a new source moves the lock there once
#: the locked source has been silent this long (ArduPilot's udpclient after a reboot sends from a
#: new port). Without signing a new source is indistinguishable from a spoofer: no move.
RELOCK_AFTER_S = 3.0
_LOCAL_HOSTS = frozenset({"127.0.0.1", "::1", "localhost"})


def parse_endpoint(text: str) -> Address:
    """``HOST:PORT`` (IPv6 as ``[::1]:PORT``) -> (host, port); ValueError naming what is wrong."""
    host, sep, port = text.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise ValueError(f"{text!r} is not HOST:PORT (e.g. 127.0.0.1:14580)")
    return host.strip("[]"), int(port)


def relay_supported(address: str) -> bool:
    """Whether the relay can open ``address`` (udpin, udpout, tcpout); serial and tcpin: not."""
    return address.split("://", 1)[0] in ("udpin", "udpout", "tcpout")


@dataclass(frozen=True, slots=True)
class SecurityEvent:
    """Something on the link that only an attacker (or a misconfiguration) produces."""

    t_s: float  # wall clock
    #: "spoofed_autopilot": another source sends as the autopilot while it is still heard;
    #: "autopilot_new_source": an autopilot heartbeat from a new source after the locked one fell
    #: silent (without signing: a restarted autopilot on a new port, or someone in its place).
    kind: str
    source: str  # HOST:PORT of the sender
    detail: str  # what happened
    advice: str = ""  # what the operator can do

    def as_dict(self) -> dict[str, Any]:
        return {"t_s": self.t_s, "kind": self.kind, "source": self.source, "detail": self.detail,
                "advice": self.advice}


@dataclass(frozen=True, slots=True)
class RelayStatus:
    """A snapshot for ``status`` and the flight log."""

    vehicle_address: str
    mavsdk_port: int
    locked_source: str | None
    autopilot_system_id: int | None
    signing: bool
    security_events: int
    last_event: SecurityEvent | None
    counters: dict[str, int] = field(default_factory=dict)

    def as_dict(self) -> dict[str, Any]:
        return {
            "vehicle_address": self.vehicle_address,
            "mavsdk_port": self.mavsdk_port,
            "locked_source": self.locked_source,
            "autopilot_system_id": self.autopilot_system_id,
            "signing": self.signing,
            "security_events": self.security_events,
            "last_event": None if self.last_event is None else self.last_event.as_dict(),
            "counters": dict(self.counters),
        }


def _show(addr: Address) -> str:
    host, port = addr[0], addr[1]
    return f"[{host}]:{port}" if ":" in host else f"{host}:{port}"


def _family(host: str) -> socket.AddressFamily:
    return socket.AF_INET6 if ":" in host else socket.AF_INET


class LinkRelay:
    """The filtering (and, with a ``signer``, signing) relay. :meth:`start`, then give MAVSDK
    :attr:`mavsdk_address`; :meth:`close` is idempotent. Thread-safe reads: :meth:`status`,
    :attr:`events`."""

    def __init__(
        self,
        address: str,
        *,
        allowed_source: Address | None = None,
        signer: Signer | None = None,
        allow_unsigned: frozenset[int] = frozenset(),
        clock: Callable[[], float] = time.time,
        on_event: Callable[[SecurityEvent], None] | None = None,
        relock_after_s: float = RELOCK_AFTER_S,
    ) -> None:
        scheme, _, rest = address.partition("://")
        if scheme not in ("udpin", "udpout", "tcpout"):
            raise VehicleError(
                "relay", f"{address!r}: the relay opens udpin://, udpout:// and tcpout:// links"
            )
        self._address = address
        self._scheme = scheme
        self._endpoint = parse_endpoint(rest)
        self._allowed = allowed_source
        if scheme in ("udpout", "tcpout"):
            self._allowed = self._endpoint  # we chose the peer: nobody else is believed
        self._signer = signer
        self._allow_unsigned = allow_unsigned
        self._clock = clock
        self._on_event = on_event
        self._lock = threading.Lock()
        self.events: collections.deque[SecurityEvent] = collections.deque(maxlen=100)
        self._event_count = 0
        self._counters: collections.Counter[str] = collections.Counter()
        self._locked: Address | None = None
        self._locked_heard_s = -math.inf  # monotonic time of the last datagram from it
        self._relock_after_s = relock_after_s
        self._sysid: int | None = None
        self._mavsdk_peer: Address | None = None
        self._last_log: dict[str, float] = {}
        self._last_nudge_s = -1e9
        self._vehicle_sock: socket.socket | None = None
        self._tcp_buffer = b""
        self._mavsdk_sock: socket.socket | None = None
        self._wake_r: socket.socket | None = None
        self._wake_w: socket.socket | None = None
        self._selector: selectors.BaseSelector | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._closed = False
        self._relay_mav = mavlink.MAVLink(
            None, srcSystem=RELAY_SYSTEM_ID, srcComponent=RELAY_COMPONENT_ID
        )

    # --- lifecycle -----------------------------------------------------------------------------

    @property
    def mavsdk_address(self) -> str:
        """Where MAVSDK connects: ``udpout://127.0.0.1:PORT`` (after :meth:`start`)."""
        if self._mavsdk_sock is None:
            raise VehicleError(
                "relay", "mavsdk_address is known only after start() (and before close())"
            )
        return f"udpout://127.0.0.1:{self._mavsdk_sock.getsockname()[1]}"

    def start(self, connect_timeout_s: float = 5.0) -> None:
        """Open both sides and start the thread. VehicleError if the link cannot be opened."""
        if self._thread is not None:
            return
        try:
            mavsdk_sock = self._mavsdk_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            mavsdk_sock.bind(("127.0.0.1", 0))
            mavsdk_sock.setblocking(False)
            vehicle_sock = self._open_vehicle(connect_timeout_s)
        except OSError as exc:
            self._close_sockets()
            raise VehicleError("connect", f"cannot open {self._address}: {exc}") from None
        self._wake_r, self._wake_w = socket.socketpair()
        self._wake_r.setblocking(False)
        selector = self._selector = selectors.DefaultSelector()
        selector.register(mavsdk_sock, selectors.EVENT_READ, partial(self._on_mavsdk, mavsdk_sock))
        selector.register(self._wake_r, selectors.EVENT_READ, None)
        self._watch_vehicle(selector, vehicle_sock)
        self._thread = threading.Thread(
            target=self._run, args=(selector,), name="link-relay", daemon=True
        )
        self._thread.start()
        log.info(
            "link relay: %s <-> MAVSDK on %s (signing %s)",
            self._address, self.mavsdk_address, "on" if self._signer else "off",
        )

    def _open_vehicle(self, timeout_s: float) -> socket.socket:
        host, port = self._endpoint
        if self._scheme == "udpin":
            sock = socket.socket(_family(host), socket.SOCK_DGRAM)
            sock.bind((host, port))
        elif self._scheme == "udpout":
            sock = socket.socket(_family(host), socket.SOCK_DGRAM)
            sock.connect((host, port))  # the kernel drops datagrams from any other source
        else:
            sock = socket.create_connection((host, port), timeout=timeout_s)
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        if self._scheme != "udpin":  # numeric, as recvfrom reports it ("localhost" -> 127.0.0.1)
            peer = sock.getpeername()
            self._endpoint = self._allowed = (peer[0], peer[1])
        sock.setblocking(False)
        self._vehicle_sock = sock
        return sock

    def _watch_vehicle(self, selector: selectors.BaseSelector, sock: socket.socket) -> None:
        selector.register(sock, selectors.EVENT_READ, partial(self._on_vehicle, selector, sock))

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        self._stop.set()
        if self._wake_w is not None:
            with contextlib.suppress(OSError):
                self._wake_w.send(b"x")
        if self._thread is not None:
            self._thread.join(timeout=5.0)
        self._close_sockets()

    def _close_sockets(self) -> None:
        for sock in (self._vehicle_sock, self._mavsdk_sock, self._wake_r, self._wake_w):
            if sock is not None:
                with contextlib.suppress(OSError):
                    sock.close()
        if self._selector is not None:
            with contextlib.suppress(Exception):
                self._selector.close()

    # --- status ------------------------------------------------------------------------------

    def status(self) -> RelayStatus:
        with self._lock:
            return RelayStatus(
                vehicle_address=self._address,
                mavsdk_port=self._mavsdk_sock.getsockname()[1] if self._mavsdk_sock else 0,
                locked_source=None if self._locked is None else _show(self._locked),
                autopilot_system_id=self._sysid,
                signing=self._signer is not None,
                security_events=self._event_count,
                last_event=self.events[-1] if self.events else None,
                counters=dict(self._counters),
            )

    # --- the thread --------------------------------------------------------------------------

    def _run(self, selector: selectors.BaseSelector) -> None:
        while not self._stop.is_set():
            try:
                ready = selector.select(timeout=_TCP_RETRY_S)
            except OSError:
                break
            for key, _mask in ready:
                if key.data is None:
                    return
                try:
                    key.data()
                except Exception:  # a hostile datagram must never stop the link
                    self._count("relay_errors")
                    log.exception("link relay: error handling traffic")
            if self._scheme == "tcpout" and self._vehicle_sock is None:
                self._reconnect_tcp(selector)

    def _count(self, name: str, n: int = 1) -> None:
        with self._lock:
            self._counters[name] += n

    def _warn(self, key: str, message: str, *args: Any) -> None:
        """Log at most once per :data:`_LOG_EVERY_S` per key. Keys name a source for the first
        :data:`_LOG_KEYS_MAX` sources; beyond that (a flood from many ports) they share one."""
        if key not in self._last_log and len(self._last_log) >= _LOG_KEYS_MAX:
            key = key.split(" ", 1)[0] + " *"
        now = self._clock()
        if now - self._last_log.get(key, -1e9) >= _LOG_EVERY_S:
            self._last_log[key] = now
            log.warning(message, *args)

    # --- vehicle side ------------------------------------------------------------------------

    def _on_vehicle(self, selector: selectors.BaseSelector, sock: socket.socket) -> None:
        if self._scheme == "tcpout":
            try:
                data = sock.recv(_MAX_DATAGRAM)
            except BlockingIOError:
                return
            except OSError:
                data = b""
            if not data:
                self._drop_tcp(selector, sock)
                return
            whole, self._tcp_buffer = _complete_packets(self._tcp_buffer + data)
            if whole:
                self._from_vehicle(whole, self._endpoint)
            return
        while True:
            try:
                data, addr = sock.recvfrom(_MAX_DATAGRAM)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:  # ICMP port unreachable (nobody listening yet) and friends
                return
            self._from_vehicle(data, (addr[0], addr[1]))

    def _drop_tcp(self, selector: selectors.BaseSelector, sock: socket.socket) -> None:
        with contextlib.suppress(Exception):
            selector.unregister(sock)
        with contextlib.suppress(OSError):
            sock.close()
        self._vehicle_sock = None
        self._tcp_buffer = b""
        self._count("tcp_disconnects")
        self._warn("tcp", "link relay: %s closed the connection; reconnecting", self._address)

    def _reconnect_tcp(self, selector: selectors.BaseSelector) -> None:
        try:
            sock = self._open_vehicle(_TCP_RETRY_S)
        except OSError:
            self._stop.wait(_TCP_RETRY_S)
            return
        self._watch_vehicle(selector, sock)

    def _from_vehicle(self, data: bytes, source: Address) -> None:
        self._count("datagrams_in")
        packets = list(split_packets(data))
        if (
            self._locked is not None
            and source != self._locked
            and not self._relock(packets, source)
        ):
            self._foreign(packets, source)
            return
        if source == self._locked:
            self._locked_heard_s = time.monotonic()
        if self._locked is None and self._allowed is not None and source != self._allowed:
            self._foreign(packets, source)
            return
        out: list[bytes] = []
        for packet in packets:
            if packet is None:
                self._count("invalid")
                continue
            accepted = self._accept(packet, source)
            if accepted is None:
                continue
            if self._locked is None:
                if not self._is_autopilot_heartbeat(packet):
                    self._count("dropped_before_lock")
                    continue
                with self._lock:
                    self._locked, self._sysid = source, packet.system_id
                self._locked_heard_s = time.monotonic()
                log.info(
                    "link relay: locked onto the autopilot at %s (system %d)",
                    _show(source), packet.system_id,
                )
            out.append(accepted)
        if out:
            self._to_mavsdk(b"".join(out))

    def _relock(self, packets: list[Packet | None], source: Address) -> bool:
        """Move the lock to ``source`` if it proves (a signed heartbeat) to be the autopilot and
        the locked source has gone silent; see :data:`RELOCK_AFTER_S`."""
        signer = self._signer
        if (
            signer is None
            or self._scheme != "udpin"
            or self._allowed is not None
            or time.monotonic() - self._locked_heard_s < self._relock_after_s
        ):
            return False
        for packet in packets:
            if (
                packet is not None
                and packet.system_id == self._sysid
                and self._is_autopilot_heartbeat(packet)
                and signer.verify(packet) is Verdict.OK
            ):
                old = self._locked
                with self._lock:
                    self._locked = source
                    self._counters["relocks"] += 1
                log.warning(
                    "link relay: the autopilot (system %s, signed) moved from %s to %s",
                    self._sysid, _show(old) if old else "?", _show(source),
                )
                return True
        return False

    @staticmethod
    def _is_autopilot_heartbeat(packet: Packet) -> bool:
        autopilot = packet.heartbeat_autopilot()
        return (
            autopilot is not None
            and autopilot != _AUTOPILOT_INVALID
            and packet.component_id == _AUTOPILOT_COMPONENT
        )

    def _accept(self, packet: Packet, source: Address) -> bytes | None:
        """The bytes to hand MAVSDK for a packet from the (candidate) autopilot, or None."""
        signer = self._signer
        if signer is None:
            return packet.raw
        verdict = signer.verify(packet)
        if verdict is Verdict.OK:
            return strip_signature(packet)
        if verdict is Verdict.UNSIGNED and packet.msg_id in self._allow_unsigned:
            self._count("unsigned_allowed")
            return packet.raw
        self._count(f"rejected_{verdict.value}")
        if verdict is Verdict.STALE:
            self._nudge(source)
        elif verdict is Verdict.BAD_SIGNATURE or verdict is Verdict.UNSIGNED:
            self._warn(
                "verify",
                "link relay: %s message(s) from %s rejected (%s); is the autopilot provisioned "
                "with this key (`companion signing provision`)?",
                "some", _show(source), verdict.value,
            )
        return None

    def _nudge(self, source: Address) -> None:
        """A correctly signed packet with an old timestamp: send a signed heartbeat, which moves
        the autopilot's signing clock up to ours (the C library adopts newer timestamps)."""
        now = time.monotonic()
        if now - self._last_nudge_s < _NUDGE_EVERY_S or self._signer is None:
            return
        self._last_nudge_s = now
        heartbeat = self._relay_mav.heartbeat_encode(
            mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0
        ).pack(self._relay_mav)
        packet = next(iter(split_packets(heartbeat)))
        if packet is None:  # our own heartbeat: pymavlink packed something we cannot frame
            raise VehicleError("relay", "the relay's own HEARTBEAT did not frame as MAVLink 2")
        signed = self._signer.sign(packet)
        if signed is not None:
            self._send_vehicle(signed, source)
            self._count("clock_nudges")

    def _foreign(self, packets: list[Packet | None], source: Address) -> None:
        self._count("dropped_foreign")
        claims = [p for p in packets if p is not None and p.checked and p.system_id == self._sysid]
        if self._sysid is None or not claims:
            self._warn(
                f"foreign {source}", "link relay: ignoring traffic from %s (locked onto %s)",
                _show(source), "nothing yet" if self._locked is None else _show(self._locked),
            )
            return
        event = self._security_event(claims, source)
        with self._lock:
            self.events.append(event)
            self._event_count += 1
        self._warn(f"spoof {source}", "SECURITY: %s: %s. %s", event.kind, event.detail,
                   event.advice)
        if self._on_event is not None:
            try:
                self._on_event(event)
            except Exception:
                log.exception("link relay: security event handler failed")

    def _security_event(self, claims: list[Packet], source: Address) -> SecurityEvent:
        """What happened and what to do, for the operator (``status``, the log, start refusal)."""
        names = ", ".join(sorted({_msg_name(p.msg_id) for p in claims}))
        sender, locked = _show(source), _show(self._locked) if self._locked else "?"
        silent_s = time.monotonic() - self._locked_heard_s
        heartbeat = any(self._is_autopilot_heartbeat(p) for p in claims)
        if heartbeat and self._signer is None and silent_s >= self._relock_after_s:
            return SecurityEvent(
                t_s=self._clock(),
                kind="autopilot_new_source",
                source=sender,
                detail=f"an autopilot HEARTBEAT for system {self._sysid} now comes from {sender}, "
                f"while {locked}, the autopilot until now, has been silent for {silent_s:.0f} s: "
                "either the autopilot restarted and sends from a new UDP port, or someone took "
                "its place. Without signing the two cannot be told apart, so the service ignores "
                f"{sender}, holds the vehicle and refuses start",
                advice="if it is your autopilot (it just rebooted): restart the service, which "
                "then locks onto the first autopilot it hears; or set link.allowed_source to the "
                "autopilot's address if it sends from a fixed port; or enable link.signing, with "
                "which a restarted autopilot is followed by itself. If it is not: find the sender "
                f"at {sender}",
            )
        return SecurityEvent(
            t_s=self._clock(),
            kind="spoofed_autopilot",
            source=sender,
            detail=f"{sender} claims system {self._sysid} ({names}); the autopilot is "
            f"at {locked}",
            advice=f"find the sender at {sender}: the service ignores it, holds the vehicle if it "
            "flew offboard and refuses start until restarted",
        )

    def _send_vehicle(self, data: bytes, dest: Address) -> None:
        sock = self._vehicle_sock
        if sock is None:
            self._count("dropped_no_vehicle")
            return
        try:
            if self._scheme == "udpin":
                sock.sendto(data, dest)
            else:
                sock.send(data)
        except (BlockingIOError, InterruptedError):
            self._count("dropped_busy")
        except OSError:
            self._count("send_errors")

    # --- MAVSDK side -------------------------------------------------------------------------

    def _to_mavsdk(self, data: bytes) -> None:
        sock, peer = self._mavsdk_sock, self._mavsdk_peer
        if sock is None or peer is None:
            self._count("dropped_no_mavsdk")
            return
        try:
            sock.sendto(data, peer)
            self._count("to_mavsdk")
        except OSError:
            self._count("send_errors")

    def _on_mavsdk(self, sock: socket.socket) -> None:
        while True:
            try:
                data, addr = sock.recvfrom(_MAX_DATAGRAM)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                return
            peer = (addr[0], addr[1])
            if self._mavsdk_peer is None and peer[0] in _LOCAL_HOSTS:
                self._mavsdk_peer = peer  # MAVSDK's first heartbeat
            if peer != self._mavsdk_peer:
                self._count("dropped_local_foreign")
                continue
            self._from_mavsdk(data)

    def _from_mavsdk(self, data: bytes) -> None:
        dest = self._locked if self._scheme == "udpin" else self._endpoint
        if dest is None:
            self._count("dropped_before_lock")
            return
        signer = self._signer
        if signer is None:
            self._send_vehicle(data, dest)
            self._count("to_vehicle")
            return
        out: list[bytes] = []
        for packet in split_packets(data):
            if packet is None:
                self._count("invalid_from_mavsdk")
                continue
            signed = signer.sign(packet)
            if signed is None:
                self._count("dropped_unsignable_from_mavsdk")
                self._warn("unsignable", "link relay: dropped MAVLink 1 or unknown message id %d "
                           "from MAVSDK (cannot be signed)", packet.msg_id)
                continue
            out.append(signed)
        if out:
            self._send_vehicle(b"".join(out), dest)
            self._count("to_vehicle")


def _msg_name(msg_id: int) -> str:
    cls = mavlink.mavlink_map.get(msg_id)
    return str(cls.msgname) if cls is not None else f"id {msg_id}"


def _complete_packets(buffer: bytes) -> tuple[bytes, bytes]:
    """Split a TCP stream buffer into (whole packets, incomplete tail)."""
    i, n = 0, len(buffer)
    while i < n:
        stx = buffer[i]
        if stx not in (STX_V1, STX_V2):
            i += 1  # garbage: split_packets counts it
            continue
        if stx == STX_V1:
            if i + 2 > n:
                break
            total = 6 + buffer[i + 1] + 2
        else:
            if i + 3 > n:
                break
            signed = buffer[i + 2] & IFLAG_SIGNED
            total = 10 + buffer[i + 1] + 2 + (SIGNATURE_LEN if signed else 0)
        if i + total > n:
            break
        i += total
    return buffer[:i], buffer[i:]


def build_relay(
    config: LinkConfig,
    *,
    clock: Callable[[], float] = time.time,
    on_event: Callable[[SecurityEvent], None] | None = None,
) -> LinkRelay | None:
    """The relay for ``config`` (not started), or None when MAVSDK opens the link itself
    (``link.relay: false``, or a serial / tcpin link: point to point, no relay; signing on those
    is refused by the config). Raises :class:`~companion.vehicle.signing.KeyFileError` for an
    unusable key."""
    if not config.relay or not relay_supported(config.address):
        return None
    signer = None
    signing = config.signing
    if signing.key_file is not None:
        signer = Signer(
            load_key(signing.key_file),
            TimestampStore(signing.timestamp_path(), clock=clock),
            link_id=signing.link_id,
            clock=clock,
        )
    allowed = None if config.allowed_source is None else parse_endpoint(config.allowed_source)
    names = {cls.msgname: msg_id for msg_id, cls in mavlink.mavlink_map.items()}
    return LinkRelay(
        config.address,
        allowed_source=allowed,
        signer=signer,
        allow_unsigned=frozenset(names[name] for name in signing.allow_unsigned),
        clock=clock,
        on_event=on_event,
    )
