"""`companion sitl`: run the simulated vehicle, world and camera (the same as `python -m sitl`)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer


def register(app: typer.Typer) -> None:
    @app.command()
    def sitl(
        scenario: Annotated[str, typer.Option(help="Scenario name or YAML path.")] = "sym2",
        autopilot: Annotated[
            str | None, typer.Option(help="px4 or ardupilot (default: the scenario's).")
        ] = None,
        instance: Annotated[int, typer.Option(help="Shifts every default port by N.")] = 0,
        mavlink_port: Annotated[
            int | None, typer.Option(help="UDP port the vehicle sends to (MAVSDK udpin).")
        ] = None,
        bind_port: Annotated[
            int | None, typer.Option(help="UDP port the vehicle listens on (0: any).")
        ] = None,
        camera_port: Annotated[
            int | None, typer.Option(help="HTTP port of the MJPEG stream (0: any).")
        ] = None,
        control_port: Annotated[
            int | None, typer.Option(help="TCP port of the fault/control endpoint (0: any).")
        ] = None,
        truth: Annotated[Path | None, typer.Option(help="Ground-truth JSON-lines file.")] = None,
        seed: Annotated[int | None, typer.Option(help="Default: the scenario's.")] = None,
        no_camera: Annotated[
            bool, typer.Option("--no-camera", help="Vehicle only, no camera.")
        ] = False,
        arming_delay: Annotated[
            float, typer.Option(help="Refuse arming for this many seconds after start.")
        ] = 0.0,
        duration: Annotated[
            float | None, typer.Option(help="Stop after this many seconds.")
        ] = None,
    ) -> None:
        """Run the SITL vehicle, world and camera until interrupted; print where to connect."""
        import asyncio

        from sitl.__main__ import print_ready
        from sitl.runner import SitlError, SitlOptions
        from sitl.serve import run_until_stopped

        try:
            options = SitlOptions(
                scenario=scenario,
                autopilot=autopilot,  # type: ignore[arg-type]
                instance=instance,
                mavlink_port=mavlink_port,
                bind_port=bind_port,
                camera_port=camera_port,
                control_port=control_port,
                truth_path=truth,
                seed=seed,
                camera=not no_camera,
                arming_delay_s=arming_delay,
            )
            reason = asyncio.run(run_until_stopped(options, print_ready, duration))
        except SitlError as exc:
            typer.echo(f"sitl: {exc}", err=True)
            raise typer.Exit(2) from None
        typer.echo(f"sitl: stopped ({reason})", err=True)
