"""``python -m sitl``: run the SITL vehicle, world and camera until interrupted.

Prints human-readable addresses on stderr and, once every socket is bound, one JSON "ready" line
on stdout, e.g.::

    {"ready": true, "scenario": "sym2", "autopilot": "px4",
     "mavlink_url": "udpin://127.0.0.1:14540", "mavlink_port": 14540, "bind_port": 14580,
     "camera_url": "http://127.0.0.1:5600/stream.mjpg", "control_port": 14600,
     "truth_path": "out/sitl/truth-0.jsonl"}
"""

from __future__ import annotations

import argparse
import asyncio
import json
import logging
import sys
from pathlib import Path

from sitl.runner import DEFAULT_SCENARIO, SitlError, SitlOptions, describe
from sitl.serve import run_until_stopped


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m sitl",
        description="Simulated PX4/ArduCopter vehicle (MAVLink UDP), world and MJPEG camera.",
    )
    p.add_argument("--scenario", default=DEFAULT_SCENARIO, help="scenario name or YAML path")
    p.add_argument("--autopilot", choices=("px4", "ardupilot"), help="default: the scenario's")
    p.add_argument("--instance", type=int, default=0, help="shifts all default ports by N")
    p.add_argument("--mavlink-port", type=int, help="UDP port the vehicle sends to (MAVSDK udpin)")
    p.add_argument("--bind-port", type=int, help="UDP port the vehicle listens on (0: any)")
    p.add_argument("--camera-port", type=int, help="HTTP port of the MJPEG stream (0: any)")
    p.add_argument(
        "--control-port", type=int, help="TCP port of the fault/control endpoint (0: any)"
    )
    p.add_argument("--truth", type=Path, help="ground-truth JSON-lines file")
    p.add_argument(
        "--signing-key", type=Path, metavar="FILE",
        help="MAVLink 2 signing key (64 hex digits, as `companion signing keygen` writes): sign "
        "everything sent, drop whatever is not signed with it",
    )
    p.add_argument("--seed", type=int, help="default: the scenario's")
    p.add_argument("--no-camera", action="store_true", help="vehicle only, no renderer/stream")
    p.add_argument("--rtp-port", type=int,
                   help="also send the camera as H.264 RTP to UDP 127.0.0.1:N (RTCP N+1)")
    p.add_argument(
        "--arming-delay", type=float, default=0.0, help="refuse arming for S s after start"
    )
    p.add_argument(
        "--follow",
        metavar="listen:PORT|send:PORT",
        help="pose the world, camera and truth from real firmware's MAVLink on a second link "
        "(ArduCopter --serial1 udpclient to PORT: listen:PORT; PX4's GCS port: send:PORT) "
        "instead of simulating the vehicle",
    )
    p.add_argument("--duration", type=float, help="stop after this many seconds")
    p.add_argument(
        "--die-with-parent", action="store_true", help="stop when the launching process dies"
    )
    p.add_argument("-v", "--verbose", action="store_true")
    return p


def options_from_args(args: argparse.Namespace) -> SitlOptions:
    return SitlOptions(
        scenario=args.scenario,
        autopilot=args.autopilot,
        instance=args.instance,
        mavlink_port=args.mavlink_port,
        bind_port=args.bind_port,
        camera_port=args.camera_port,
        control_port=args.control_port,
        truth_path=args.truth,
        signing_key=args.signing_key,
        seed=args.seed,
        rtp_port=args.rtp_port,
        camera=not args.no_camera,
        arming_delay_s=args.arming_delay,
        follow=args.follow,
    )


def print_ready(info: dict[str, object]) -> None:
    for line in describe(info):
        print(line, file=sys.stderr)
    print(json.dumps(info), flush=True)


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    if args.die_with_parent:
        from sitl.process import die_with_parent

        die_with_parent()
    logging.basicConfig(
        level=logging.INFO if args.verbose else logging.WARNING,
        format="%(asctime)s %(name)s %(levelname)s %(message)s",
        stream=sys.stderr,
    )
    try:
        options = options_from_args(args)
        reason = asyncio.run(run_until_stopped(options, print_ready, args.duration))
    except SitlError as exc:
        print(f"sitl: {exc}", file=sys.stderr)
        return 2
    print(f"sitl: stopped ({reason})", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
