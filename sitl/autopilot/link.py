"""MAVLink 2 over UDP on loopback, with switches that cut either direction (link-loss fault).

The endpoint binds ``bind_port`` and sends to ``peer_port`` on 127.0.0.1 (PX4 SITL's layout:
bind 14580+N, send to 14540+N where MAVSDK listens with ``udpin://127.0.0.1:14540+N``). Each
datagram is parsed on its own (a damaged datagram never eats the start of the next); garbage is
counted and dropped.
"""

from __future__ import annotations

import asyncio
import logging
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

log = logging.getLogger(__name__)

LOOPBACK = "127.0.0.1"


@dataclass
class LinkStats:
    datagrams_in: int = 0
    messages_in: int = 0
    bad_in: int = 0
    dropped_in: int = 0
    messages_out: int = 0
    dropped_out: int = 0


class MavlinkEndpoint(asyncio.DatagramProtocol):
    """UDP MAVLink endpoint. ``on_message(msg)`` is called for each decoded message."""

    def __init__(
        self,
        bind_port: int,
        peer_port: int,
        on_message: Callable[[Any], None],
        system_id: int = 1,
        component_id: int = 1,
        host: str = LOOPBACK,
    ) -> None:
        self.bind_port = bind_port
        self.peer_port = peer_port
        self.host = host
        self._on_message = on_message
        self._codec = mavlink.MAVLink(None, srcSystem=system_id, srcComponent=component_id)
        self._transport: asyncio.DatagramTransport | None = None
        self.rx_up = True  # datagrams from the peer are processed
        self.tx_up = True  # datagrams to the peer are sent
        self.stats = LinkStats()

    @property
    def link_up(self) -> bool:
        """Both directions up."""
        return self.rx_up and self.tx_up

    async def start(self) -> None:
        loop = asyncio.get_running_loop()
        transport, _ = await loop.create_datagram_endpoint(
            lambda: self, local_addr=(self.host, self.bind_port)
        )
        self._transport = transport
        self.bind_port = transport.get_extra_info("sockname")[1]

    def enable_signing(self, key: bytes, link_id: int = 0) -> None:
        """MAVLink 2 signing (pymavlink's): every message sent is signed with ``key``; a received
        message that is unsigned or wrongly signed is dropped (counted in ``bad_in``)."""
        signing = self._codec.signing
        signing.secret_key, signing.sign_outgoing, signing.link_id = key, True, link_id
        # 10 us units since 2015-01-01, as mavutil.setup_signing and the autopilots start.
        signing.timestamp = max(0, int((time.time() - 1_420_070_400) * 100_000))

    def close(self) -> None:
        if self._transport is not None:
            self._transport.close()
            self._transport = None

    # asyncio.DatagramProtocol
    def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:
        self.stats.datagrams_in += 1
        if not self.rx_up:
            self.stats.dropped_in += 1
            return
        parser = mavlink.MAVLink(None)
        parser.robust_parsing = True
        parser.signing = self._codec.signing  # one signing state: key, replay streams
        try:
            msgs = parser.parse_buffer(data) or []
        except Exception:  # pymavlink raises assorted errors on hostile input
            self.stats.bad_in += 1
            return
        for msg in msgs:
            if msg.get_type() == "BAD_DATA":
                self.stats.bad_in += 1
                continue
            self.stats.messages_in += 1
            try:
                self._on_message(msg)
            except Exception:
                # A message that breaks a handler must never take the vehicle down.
                self.stats.bad_in += 1
                log.exception("error handling %s", msg.get_type())

    def error_received(self, exc: Exception) -> None:
        # ICMP port unreachable when nobody listens yet: normal before MAVSDK starts.
        log.debug("udp error: %s", exc)

    def send(self, msg: Any) -> None:
        """Pack and send one message to the peer (dropped while the link is down)."""
        if not self.tx_up or self._transport is None:
            self.stats.dropped_out += 1
            return
        self._transport.sendto(msg.pack(self._codec), (self.host, self.peer_port))
        self.stats.messages_out += 1
