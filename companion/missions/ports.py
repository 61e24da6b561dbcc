"""Free loopback ports for one SITL run (MAVLink UDP pair, camera and control TCP).

A port is found by binding port 0 on 127.0.0.1 and reading the number the kernel chose. All the
sockets of one allocation are held open together, so the four numbers are distinct, then closed
right before the caller hands them to the SITL (a small race remains: the caller retries a start
that fails to bind).
"""

from __future__ import annotations

import contextlib
import socket
from dataclasses import dataclass

LOOPBACK = "127.0.0.1"


@dataclass(frozen=True, slots=True)
class SitlPorts:
    """The ports of one SITL run.

    ``mavlink_port``: UDP, where the vehicle sends and MAVSDK listens (``udpin://``);
    ``bind_port``: UDP, where the vehicle listens; ``camera_port``: TCP, the MJPEG stream;
    ``control_port``: TCP, the SITL's fault-injection endpoint.
    """

    mavlink_port: int
    bind_port: int
    camera_port: int
    control_port: int

    @property
    def mavlink_url(self) -> str:
        return f"udpin://{LOOPBACK}:{self.mavlink_port}"

    @property
    def camera_url(self) -> str:
        return f"http://{LOOPBACK}:{self.camera_port}/stream.mjpg"


def _bind(kind: int) -> socket.socket:
    sock = socket.socket(socket.AF_INET, kind)
    sock.bind((LOOPBACK, 0))
    return sock


def free_ports() -> SitlPorts:
    """Four distinct free loopback ports: two UDP (MAVLink pair), two TCP (camera, control).

    The UDP ports are also checked free for TCP and vice versa, which costs nothing and avoids
    surprises with tools that bind both.
    """
    with contextlib.ExitStack() as stack:
        numbers: list[int] = []
        for kind in (socket.SOCK_DGRAM, socket.SOCK_DGRAM, socket.SOCK_STREAM, socket.SOCK_STREAM):
            while True:
                sock = stack.enter_context(_bind(kind))
                port = int(sock.getsockname()[1])
                other = socket.SOCK_STREAM if kind == socket.SOCK_DGRAM else socket.SOCK_DGRAM
                try:
                    stack.enter_context(_bind_exact(other, port))
                except OSError:
                    continue
                if port not in numbers:
                    numbers.append(port)
                    break
        return SitlPorts(*numbers)


def _bind_exact(kind: int, port: int) -> socket.socket:
    sock = socket.socket(socket.AF_INET, kind)
    try:
        sock.bind((LOOPBACK, port))
    except OSError:
        sock.close()
        raise
    return sock
