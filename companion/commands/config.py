"""`companion config init|check|schema|unit`: the service configuration as files.

``init [PATH]`` writes the documented default config (the packaged ``companion.yaml``; default
``./companion.yaml``; an existing file is kept unless ``--force``), ``check [PATH]`` validates one
(exit 2 and what is wrong), ``schema`` prints the JSON Schema of the config (for editors: the
YAML language server reads it), ``unit`` prints the systemd unit.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

DEFAULT_PATH = Path("companion.yaml")


def _fail(message: str, code: int = 1) -> typer.Exit:
    typer.echo(f"error: {message}", err=True)
    return typer.Exit(code)


def register(app: typer.Typer) -> None:
    config_app = typer.Typer(
        help="Write, check and describe service configuration files.", no_args_is_help=True
    )
    app.add_typer(config_app, name="config")

    @config_app.command("init")
    def config_init(
        path: Annotated[
            Path, typer.Argument(help="Where to write it (default: ./companion.yaml).")
        ] = DEFAULT_PATH,
        force: Annotated[bool, typer.Option("--force", help="Overwrite an existing file.")] = False,
    ) -> None:
        """Write the documented default configuration (every key, its default and a comment)."""
        from companion.resources import default_config_text

        if path.is_dir():
            raise _fail(f"{path}: is a directory; give a file name, e.g. {path / 'companion.yaml'}")
        if path.exists() and not force:
            raise _fail(f"{path}: exists; keeping it (use --force to overwrite)")
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text(default_config_text(), encoding="utf-8")
        except OSError as exc:
            raise _fail(f"{path}: cannot write: {exc.strerror or exc}") from None
        typer.echo(f"{path}: written; check it with `companion config check {path}`")

    @config_app.command("check")
    def config_check(
        file: Annotated[
            Path,
            typer.Argument(help="The configuration (YAML) to check (default: ./companion.yaml)."),
        ] = DEFAULT_PATH,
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

    @config_app.command("schema")
    def config_schema(
        output: Annotated[
            Path | None, typer.Option("--output", "-o", help="Write it here instead of stdout.")
        ] = None,
    ) -> None:
        """Print the JSON Schema of the service configuration (generated from its models)."""
        from companion.config_schema import schema_json

        text = schema_json()
        if output is None:
            typer.echo(text, nl=False)
            return
        output.write_text(text, encoding="utf-8")
        typer.echo(f"{output}: written", err=True)

    @config_app.command("unit")
    def config_unit() -> None:
        """Print the systemd unit of the service (install it as /etc/systemd/system/...)."""
        from companion.resources import systemd_unit_text

        typer.echo(systemd_unit_text(), nl=False)
