"""`companion replay LOG` and `companion report LOG --out DIR`: work with flight logs."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

LogArg = Annotated[Path, typer.Argument(help="Flight log: a log directory or one .mcap file.")]


def _one_blas_thread() -> None:
    """Small matrix products are much slower with OpenBLAS threads on a busy small CPU."""
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:
        return
    threadpool_limits(limits=1, user_api="blas")


def _fail(message: str) -> None:
    typer.secho(f"error: {message}", fg=typer.colors.RED, err=True)
    raise typer.Exit(2)


def register(app: typer.Typer) -> None:
    @app.command()
    def replay(
        log: LogArg,
        config: Annotated[
            Path | None,
            typer.Option(
                "--config",
                help="The run's config file (YAML; its evidence and controller sections). "
                "Default: the configuration recorded in the log.",
            ),
        ] = None,
        time_tolerance_s: Annotated[
            float,
            typer.Option("--time-tolerance", min=0.0,
                         help="Commitment times may differ by this (s)."),
        ] = 0.5,
        angle_tolerance_deg: Annotated[
            float,
            typer.Option("--angle-tolerance", min=0.0, max=180.0,
                         help="Chosen directions may differ by this (deg)."),
        ] = 15.0,
    ) -> None:
        """Re-run evidence and neural dynamics on a log's frames; compare the decisions.

        Exit status 0 when every recorded commitment is reproduced (same time within the time
        tolerance, same direction within the angle tolerance) and no extra one appears, 1 when
        they differ, 2 on errors.
        """
        from rich.console import Console
        from rich.table import Table

        from companion.errors import CompanionError
        from companion.recorder.replay import replay_log

        _one_blas_thread()
        try:
            result = replay_log(log, config, time_tolerance_s=time_tolerance_s,
                                angle_tolerance_deg=angle_tolerance_deg)
        except CompanionError as exc:
            _fail(str(exc))
            return
        except ValueError as exc:  # pydantic validation of the recorded/given sections
            _fail(f"invalid evidence/controller configuration: {exc}")
            return
        console = Console()
        table = Table(title=f"decisions in {log}")
        for col in ("recorded t (s)", "replayed t (s)", "dt (s)", "angle (deg)", "match"):
            table.add_column(col, justify="right")
        for p in result.pairs:
            table.add_row(
                f"{p.recorded.t_s:.3f}" if p.recorded else "-",
                f"{p.replayed.t_s:.3f}" if p.replayed else "-",
                f"{p.dt_s:+.3f}" if p.dt_s is not None else "-",
                f"{p.angle_deg:.1f}" if p.angle_deg is not None else "-",
                "[green]yes[/]" if p.ok else "[red]no[/]",
            )
        console.print(table)
        console.print(
            f"updates: {result.steps}, with their recorded frame: {result.steps_with_frame} "
            f"({100 * result.frame_coverage:.0f} %)"
        )
        agreement = result.eigen_agreement()
        if agreement is not None:
            console.print(
                f"|Re(lambda) replayed - recorded|: median {agreement[0]:.3g}, "
                f"max {agreement[1]:.3g} (1/model time)"
            )
        if result.resized_frames:
            console.print(
                f"[yellow]{result.resized_frames} frames were logged at another size than the "
                "controller's evidence map and were resized for replay[/]"
            )
        if not result.pairs:
            console.print("no commitments recorded or replayed: nothing to compare")
        verdict = "[green]MATCH[/]" if result.match else "[red]MISMATCH[/]"
        console.print(
            f"{verdict} (tolerances {time_tolerance_s:g} s, {angle_tolerance_deg:g} deg)"
        )
        if not result.match:
            raise typer.Exit(1)

    @app.command()
    def report(
        log: LogArg,
        out: Annotated[Path, typer.Option("--out", help="Directory for the PNG figures.")],
    ) -> None:
        """Write PNG figures of a flight log (trajectory, activity, eigenvalue, heading).

        Files: trajectory.png (top view and altitude from telemetry), activity.png (heat map of
        the neural activity, or the evidence, per image column over time), eigenvalue.png and
        heading.png (vehicle yaw and commanded direction), with commitments marked.
        """
        from companion.errors import CompanionError
        from companion.recorder.report import write_report

        try:
            files = write_report(log, out)
        except CompanionError as exc:
            _fail(str(exc))
            return
        if not files:
            _fail(f"{log}: nothing to plot (no telemetry, control or evidence messages)")
        for path in files:
            typer.echo(str(path))
