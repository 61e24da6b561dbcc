"""`companion run`, the flight commands (`arm`, `takeoff`, `start`, `stop`, `land`, `return`,
`status`); `companion config ...` is in :mod:`companion.commands.config`.

The flight commands talk to the running service over its control socket (``--socket``, default
``/run/companion/control.sock``, or the one named by ``--config FILE``).
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer

from companion.status_view import status_table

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


def register(app: typer.Typer) -> None:
    @app.command()
    def run(
        config: Annotated[
            Path | None,
            typer.Option(
                "--config",
                "-c",
                help="Service configuration (YAML; default: the packaged default config, which "
                "`companion config init` writes out).",
            ),
        ] = None,
        link: Annotated[
            str | None,
            typer.Option(
                "--link",
                help="Autopilot link URL (e.g. serial:///dev/ttyAMA0:921600); overrides "
                "link.address and $COMPANION_LINK.",
            ),
        ] = None,
        dry_run: Annotated[
            bool,
            typer.Option(
                "--dry-run",
                help="Compute and log setpoints but never arm or command the vehicle "
                "(bench tests with props off; link.dry_run).",
            ),
        ] = False,
        log_level: Annotated[
            str, typer.Option(help="Logging level: debug, info, warning, error.")
        ] = "info",
    ) -> None:
        """Run the companion service (what systemd starts).

        Validates the config first: a bad config exits with status 2 before anything connects,
        so motors are never started. SIGTERM/SIGINT shut down in phases: zero velocity, leave
        offboard (hold), flush the flight log, close the link. Under systemd, log lines carry
        journald priorities and no timestamps of their own.
        """
        import asyncio
        import os

        # One BLAS thread unless told otherwise (before numpy loads): the neural hot path does
        # tiny matrix products, which multi-threaded OpenBLAS turns into milliseconds.
        for name in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
            os.environ.setdefault(name, "1")
        from companion.config import load_config
        from companion.errors import CompanionError, ConfigError
        from companion.logs import configure_logging, parse_level, stderr_is_journal

        # Under systemd, errors too carry their journal priority (<3> = error).
        err = "<3>error" if stderr_is_journal() else "error"
        try:
            if config is None:
                from companion.resources import CONFIG_NAME, resource

                config = Path(str(resource(CONFIG_NAME)))
            cfg = load_config(config, link=link, dry_run=True if dry_run else None)
        except ConfigError as exc:
            typer.echo(f"{err}: {exc}", err=True)
            raise typer.Exit(2) from None
        try:
            level = parse_level(log_level)
        except ValueError as exc:
            typer.echo(f"{err}: --log-level: {exc}", err=True)
            raise typer.Exit(2) from None
        configure_logging(level)
        from companion.service import serve_config
        from companion.vehicle.mavsdk_link import route_mavsdk_logs

        route_mavsdk_logs()

        try:
            asyncio.run(serve_config(cfg))
        except* CompanionError as group:
            for error in group.exceptions:
                typer.echo(f"{err}: {error}", err=True)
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
        direction, dominant eigenvalue, command, limits, recorder (STOPPED when the flight log
        could not be written, e.g. a full disk), events.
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
