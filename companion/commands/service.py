"""`companion run`, the flight commands (`arm`, `takeoff`, `start`, `stop`, `land`, `return`,
`status`) and `companion config check`.

The flight commands talk to the running service over its control socket (``--socket``, default
``/run/companion/control.sock``, or the one named by ``--config FILE``).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Annotated, Any

import typer

DEFAULT_SOCKET = Path("/run/companion/control.sock")

_SOCKET_HELP = "Control socket of the running service (default: /run/companion/control.sock)."
_CONFIG_HELP = "Take the control socket path from this service config file instead."
SocketOpt = Annotated[Path | None, typer.Option("--socket", help=_SOCKET_HELP)]
ConfigOpt = Annotated[Path | None, typer.Option("--config", "-c", help=_CONFIG_HELP)]


def _fail(message: str, code: int = 1) -> typer.Exit:
    typer.echo(f"error: {message}", err=True)
    return typer.Exit(code)


def _socket_path(socket: Path | None, config: Path | None) -> Path:
    if socket is not None:
        return socket
    if config is not None:
        from companion.config import load_config
        from companion.errors import ConfigError

        try:
            return load_config(config).control_socket.path
        except ConfigError as exc:
            raise _fail(str(exc), 2) from None
    return DEFAULT_SOCKET


def _request(path: Path, cmd: str, args: dict[str, Any] | None = None) -> dict[str, Any]:
    import asyncio

    from companion.control_socket import ControlClient
    from companion.errors import ControlSocketError

    async def go() -> dict[str, Any]:
        async with ControlClient(path) as client:
            return await client.request(cmd, args)

    try:
        return asyncio.run(go())
    except ControlSocketError as exc:
        raise _fail(str(exc)) from None


def _fmt(value: Any, unit: str = "", digits: int = 2) -> str:
    if value is None:
        return "-"
    if isinstance(value, float):
        if not math.isfinite(value):
            return "-"
        return f"{value:.{digits}f}{unit}"
    return f"{value}{unit}"


def status_table(status: dict[str, Any]) -> Any:
    """A rich table of a ``status`` reply."""
    from rich.table import Table

    link = status.get("link") or {}
    loop = status.get("loop") or {}
    lat = loop.get("latency_ms") or {}
    cmd = loop.get("command") or {}
    direction = loop.get("direction_body")
    table = Table(title="companion status", show_header=False, expand=False)
    table.add_column("item", style="bold")
    table.add_column("value")
    connected = link.get("connected")
    rows = [
        ("service", status.get("phase", "-")),
        (
            "link",
            f"{'[green]up' if connected else '[red]down'}[/] ({link.get('autopilot', '-')})",
        ),
        ("mode", str(link.get("flight_mode", "-"))),
        ("armed", "[red]ARMED[/]" if link.get("armed") else "disarmed"),
        ("altitude", _fmt(link.get("relative_altitude_m"), " m", 1)),
        (
            "position (N, E)",
            f"{_fmt(link.get('north_m'), '', 1)}, {_fmt(link.get('east_m'), '', 1)} m",
        ),
        ("frame age", _fmt(_ms(loop.get("frame_age_s")), " ms", 0)),
        (
            "loop latency",
            f"{_fmt(loop.get('loop_latency_ms'), ' ms')} (p50 {_fmt(lat.get('loop_p50'), ' ms')},"
            f" p99 {_fmt(lat.get('loop_p99'), ' ms')})",
        ),
        ("capture to setpoint", _fmt(loop.get("capture_to_setpoint_ms"), " ms", 1)),
        ("commanding", f"{loop.get('mode', '-')} (guard {loop.get('guard', '-')})"),
        ("freshness", f"{loop.get('escalation', '-')} {loop.get('stale_reason') or ''}".strip()),
        ("decision state", str(loop.get("phase", "-"))),
        (
            "behaviour",
            f"{loop.get('behaviour', '-')} (targets reached {loop.get('targets_reached', 0)})",
        ),
        (
            "chosen direction",
            "-" if not direction else "(" + ", ".join(f"{v:+.2f}" for v in direction) + ") FRD",
        ),
        ("dominant eigenvalue", _fmt(loop.get("eigenvalue"), "", 3)),
        ("target share", _fmt(loop.get("target_share"), "", 3)),
        (
            "command",
            f"fwd {_fmt(cmd.get('forward_m_s'))} right {_fmt(cmd.get('right_m_s'))} "
            f"down {_fmt(cmd.get('down_m_s'))} m/s, yaw {_fmt(cmd.get('yawspeed_deg_s'), '', 1)} "
            "deg/s",
        ),
        ("limits", ", ".join(loop.get("limits") or []) or "-"),
        ("corrupt frames", str(loop.get("corrupt_frames", 0))),
        ("last event", str(loop.get("last_event") or "-")),
    ]
    for key, value in rows:
        table.add_row(key, value)
    return table


def _ms(seconds: Any) -> float | None:
    return None if seconds is None else float(seconds) * 1e3


def register(app: typer.Typer) -> None:
    @app.command()
    def run(
        config: Annotated[
            Path, typer.Option("--config", "-c", help="Service configuration (YAML).")
        ],
        log_level: Annotated[
            str, typer.Option(help="Logging level: debug, info, warning, error.")
        ] = "info",
    ) -> None:
        """Run the companion service (what systemd starts).

        Validates the config first: a bad config exits with status 2 before anything connects,
        so motors are never started. SIGTERM/SIGINT shut down in phases: zero velocity, leave
        offboard (hold), flush the flight log, close the link.
        """
        import asyncio
        import logging
        import os

        # One BLAS thread unless told otherwise (before numpy loads): the neural hot path does
        # tiny matrix products, which multi-threaded OpenBLAS turns into milliseconds.
        for name in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
            os.environ.setdefault(name, "1")
        from companion.config import load_config
        from companion.errors import CompanionError, ConfigError

        try:
            cfg = load_config(config)
        except ConfigError as exc:
            raise _fail(str(exc), 2) from None
        level = getattr(logging, log_level.upper(), None)
        if not isinstance(level, int):
            raise _fail(f"--log-level {log_level!r}; allowed: debug, info, warning, error", 2)
        logging.basicConfig(level=level, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
        from companion.service import serve_config
        from companion.vehicle.mavsdk_link import route_mavsdk_logs

        route_mavsdk_logs()

        try:
            asyncio.run(serve_config(cfg))
        except* CompanionError as group:
            for exc in group.exceptions:
                typer.echo(f"error: {exc}", err=True)
            raise typer.Exit(1) from None

    @app.command()
    def arm(
        socket: SocketOpt = None,
        config: ConfigOpt = None,
    ) -> None:
        """Check health and the autopilot's failsafe parameters, then arm."""
        result = _request(_socket_path(socket, config), "arm")
        typer.echo(f"armed ({result.get('autopilot', result.get('note', ''))})")

    @app.command()
    def takeoff(
        altitude: Annotated[
            float | None,
            typer.Option(
                "--altitude", "-a", help="Metres above home (default: link.takeoff_altitude_m)."
            ),
        ] = None,
        socket: SocketOpt = None,
        config: ConfigOpt = None,
    ) -> None:
        """Take off and wait until airborne at the altitude."""
        result = _request(_socket_path(socket, config), "takeoff", {"altitude_m": altitude})
        typer.echo(f"airborne at {result.get('altitude_m')} m")

    @app.command()
    def start(
        socket: SocketOpt = None,
        config: ConfigOpt = None,
    ) -> None:
        """Start the mission: pre-stream setpoints, switch to offboard/guided, fly."""
        _request(_socket_path(socket, config), "start")
        typer.echo("started: the service is commanding the vehicle")

    @app.command()
    def stop(
        socket: SocketOpt = None,
        config: ConfigOpt = None,
    ) -> None:
        """Stop commanding: zero velocity, then hold."""
        result = _request(_socket_path(socket, config), "stop")
        note = result.get("note") or "was not commanding"
        typer.echo("stopped; holding" if result.get("held") else f"stopped ({note})")

    @app.command()
    def land(
        socket: SocketOpt = None,
        config: ConfigOpt = None,
    ) -> None:
        """Stop commanding and land."""
        _request(_socket_path(socket, config), "land")
        typer.echo("landing")

    @app.command("return")
    def return_(
        socket: SocketOpt = None,
        config: ConfigOpt = None,
    ) -> None:
        """Stop commanding and return to launch."""
        _request(_socket_path(socket, config), "return")
        typer.echo("returning to launch")

    @app.command()
    def status(
        once: Annotated[bool, typer.Option("--once", help="Print one table and exit.")] = False,
        as_json: Annotated[
            bool, typer.Option("--json", help="Print one JSON object and exit.")
        ] = False,
        interval: Annotated[
            float, typer.Option("--interval", min=0.05, help="Refresh period, s.")
        ] = 0.25,
        socket: SocketOpt = None,
        config: ConfigOpt = None,
    ) -> None:
        """Show the live status table of the running service (Ctrl-C leaves).

        Rows: link, mode, armed, altitude, frame age, loop latency, decision state, chosen
        direction, dominant eigenvalue, command, limits, events.
        """
        path = _socket_path(socket, config)
        if as_json or once:
            result = _request(path, "status")
            if as_json:
                import json

                typer.echo(json.dumps(result))
            else:
                from rich.console import Console

                Console().print(status_table(result))
            return
        _live_status(path, interval)

    config_app = typer.Typer(help="Check configuration files.", no_args_is_help=True)
    app.add_typer(config_app, name="config")

    @config_app.command("check")
    def config_check(
        file: Annotated[Path, typer.Argument(help="The service configuration (YAML) to check.")],
    ) -> None:
        """Validate a service config; print what is wrong (file, key, allowed) or a summary."""
        from companion.config import load_config
        from companion.errors import ConfigError

        try:
            cfg = load_config(file)
        except ConfigError as exc:
            raise _fail(str(exc), 2) from None
        typer.echo(
            f"{file}: OK (link {cfg.link.address}, camera {cfg.camera.kind}, evidence "
            f"{cfg.evidence.kind}, setpoints {cfg.loop.setpoint_rate_hz:g} Hz, freshness "
            f"deadline {cfg.freshness.deadline_s:g} s, socket {cfg.control_socket.path})"
        )


def _live_status(path: Path, interval_s: float) -> None:
    import asyncio
    import contextlib

    from rich.console import Console
    from rich.live import Live

    from companion.control_socket import ControlClient
    from companion.errors import ControlSocketError

    async def go() -> None:
        async with ControlClient(path, timeout_s=5.0) as client:
            first = await client.request("status")
            with Live(status_table(first), console=Console(), refresh_per_second=8) as live:
                while True:
                    await asyncio.sleep(interval_s)
                    live.update(status_table(await client.request("status")))

    try:
        with contextlib.suppress(KeyboardInterrupt):
            asyncio.run(go())
    except ControlSocketError as exc:
        raise _fail(str(exc)) from None
