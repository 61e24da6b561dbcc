"""`companion demo`: a SITL flight of the whole product (the README's main command)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer


def register(app: typer.Typer) -> None:
    @app.command()
    def demo(
        scenario: Annotated[
            str, typer.Option(help="Scenario name (config/scenarios/NAME.yaml) or a YAML path.")
        ] = "sym2",
        autopilot: Annotated[
            str | None, typer.Option(help="px4 or ardupilot (default: the scenario's).")
        ] = None,
        headless: Annotated[
            bool, typer.Option("--headless", help="No live status table: plain progress lines.")
        ] = False,
        as_json: Annotated[
            bool,
            typer.Option("--json", help="Progress on stderr; the last stdout line is JSON."),
        ] = False,
        seed: Annotated[
            int | None, typer.Option(help="SITL seed (default: the scenario's).")
        ] = None,
        out: Annotated[
            Path | None,
            typer.Option(help="Output directory (default: out/demo/SCENARIO-TIME-PID)."),
        ] = None,
        timeout_s: Annotated[
            float | None,
            typer.Option("--timeout-s", help="Mission time limit after the start, seconds."),
        ] = None,
        fault: Annotated[
            list[str] | None,
            typer.Option(
                help="Inject a SITL fault during the mission: KIND@SECONDS or "
                "KIND:DURATION@SECONDS after the start (repeatable), e.g. camera_freeze:3@6.",
            ),
        ] = None,
        config: Annotated[
            Path | None,
            typer.Option(help="Service config to start from (default: config/companion.yaml)."),
        ] = None,
        firmware: Annotated[
            str | None,
            typer.Option(
                help="Fly real firmware instead of the simulated autopilot: PX4 SITL (the "
                "px4-sih folder) or ArduCopter SITL (the arducopter folder), or a folder holding "
                "both, or 'auto' ($COMPANION_PX4_SIH / $COMPANION_ARDUCOPTER, else "
                "../shared/firmware). Needs --autopilot. The SITL world, camera and truth then "
                "follow the firmware's own telemetry.",
            ),
        ] = None,
    ) -> None:
        """Fly a SITL mission: start the simulated vehicle and camera, the service against them,
        arm, take off, decide and fly to a target, land, and summarise (from ground truth).

        Exit code 0 only when the mission succeeded.
        """
        from companion.errors import ConfigError
        from companion.missions.demo import default_out_dir, run_demo
        from companion.missions.mission import FaultAt, MissionSpec

        if autopilot not in (None, "px4", "ardupilot"):
            typer.echo(f"error: --autopilot {autopilot!r}; allowed: px4, ardupilot", err=True)
            raise typer.Exit(2)
        firmware_path: Path | None = None
        if firmware is not None:
            from companion.missions.firmware import resolve_firmware_option

            try:
                firmware_path = resolve_firmware_option(autopilot, firmware)
            except ValueError as exc:
                typer.echo(f"error: {exc}", err=True)
                raise typer.Exit(2) from None
        try:
            spec = MissionSpec(
                scenario=scenario,
                autopilot=autopilot,  # type: ignore[arg-type]
                seed=seed,
                out_dir=out or default_out_dir(scenario),
                timeout_s=timeout_s,
                config_path=config,
                faults=tuple(FaultAt.parse(f) for f in fault or ()),
                firmware=firmware_path,
            )
        except ValueError as exc:
            typer.echo(f"error: {exc}", err=True)
            raise typer.Exit(2) from None
        try:
            code = run_demo(spec, headless=headless, as_json=as_json)
        except ConfigError as exc:
            typer.echo(f"error: {exc}", err=True)
            raise typer.Exit(2) from None
        raise typer.Exit(code)
