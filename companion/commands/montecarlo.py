"""`companion montecarlo`: repeat a SITL scenario over seeds, in parallel, and report the
decision split and where the decisions happened."""

from __future__ import annotations

import json
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Annotated, Any, TypeVar

import typer


def register(app: typer.Typer) -> None:
    @app.command()
    def montecarlo(
        scenario: Annotated[str, typer.Option(help="Scenario name or YAML path.")] = "sym2",
        runs: Annotated[int, typer.Option(min=1, max=10000, help="Number of runs.")] = 10,
        seed: Annotated[int, typer.Option(help="First seed; run i uses seed + i.")] = 0,
        jobs: Annotated[
            int | None,
            typer.Option(min=1, max=64, help="Runs at once (default: half the CPUs, <= 4)."),
        ] = None,
        autopilot: Annotated[str | None, typer.Option(help="px4 or ardupilot.")] = None,
        timeout_s: Annotated[
            float | None, typer.Option("--timeout-s", help="Mission time limit per run (s).")
        ] = None,
        out: Annotated[
            Path | None,
            typer.Option(help="Output directory (default: out/montecarlo/SCENARIO-TIME)."),
        ] = None,
        as_json: Annotated[
            bool, typer.Option("--json", help="The last stdout line is the summary as JSON.")
        ] = False,
        firmware: Annotated[
            str | None,
            typer.Option(help="Fly real firmware (as `companion demo --firmware`; needs "
                         "--autopilot): each run boots its own instance."),
        ] = None,
    ) -> None:
        """Fly SCENARIO RUNS times (each run its own SITL and service on free ports) and report
        which target was chosen how often and where the decisions happened."""
        import asyncio

        from companion.missions.montecarlo import aggregate, default_jobs, run_many, write_outputs

        if autopilot not in (None, "px4", "ardupilot"):
            typer.echo(f"error: --autopilot {autopilot!r}; allowed: px4, ardupilot", err=True)
            raise typer.Exit(2)
        jobs = jobs or default_jobs()
        stamp = time.strftime("%Y%m%d-%H%M%S")
        out_dir = out or Path("out") / "montecarlo" / f"{Path(scenario).stem}-{stamp}"
        seeds = [seed + i for i in range(runs)]
        t0 = time.time()
        results = _run_with_progress(
            lambda on_done: asyncio.run(
                run_many(
                    scenario,
                    seeds,
                    out_dir,
                    jobs=jobs,
                    autopilot=autopilot,
                    timeout_s=timeout_s,
                    on_done=on_done,
                    firmware=firmware,
                )
            ),
            runs,
            interactive=sys.stdout.isatty() and not as_json,
        )
        summary = aggregate(scenario, results)
        summary["wall_time_s"] = round(time.time() - t0, 1)
        summary["jobs"] = jobs
        summary["command"] = (
            f"companion montecarlo --scenario {scenario} --runs {runs} --seed {seed} --jobs {jobs}"
        )
        paths = write_outputs(summary, results, out_dir)
        summary["outputs"] = [str(p) for p in paths]
        _print_summary(summary, err=as_json)
        if as_json:
            print(json.dumps(summary), flush=True)


_T = TypeVar("_T")


def _run_with_progress(
    go: Callable[[Callable[[int, dict[str, Any]], None]], _T], runs: int, *, interactive: bool
) -> _T:
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    console = Console(stderr=not interactive)
    with Progress(
        TextColumn("[bold]montecarlo"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        TextColumn("{task.description}"),
        console=console,
        transient=False,
    ) as progress:
        task = progress.add_task("", total=runs)

        done = [0]

        def on_done(_index: int, result: dict) -> None:
            done[0] += 1
            progress.advance(task)
            tag = result.get("reached_target") if result.get("success") else "failed"
            progress.update(task, description=f"seed {result.get('seed')}: {tag}")
            if not console.is_terminal:  # no live bar without a terminal: one line per run
                print(f"montecarlo: {done[0]}/{runs} seed {result.get('seed')}: {tag}",
                      file=sys.stderr, flush=True)  # fmt: skip

        return go(on_done)


def _print_summary(summary: dict, *, err: bool) -> None:
    def fmt(stats: dict, unit: str) -> str:
        if not stats.get("n"):
            return "-"
        return (
            f"mean {stats['mean']:.2f}{unit} (sd {stats['std']:.2f}, "
            f"range {stats['min']:.2f}-{stats['max']:.2f}, n {stats['n']})"
        )

    split = ", ".join(f"{k}: {v}" for k, v in summary["decision_split"].items())
    lines = [
        f"{summary['scenario']}: {summary['runs']} runs, {summary['succeeded']} succeeded "
        f"({summary['wall_time_s']} s with {summary['jobs']} jobs)",
        f"  decision split (first target reached): {split}",
        f"  decided before arrival: {summary['decided_before_arrival']}",
        f"  reversals after the commitment: {summary.get('reversals', 0)} "
        f"(in {summary.get('runs_with_reversal', 0)} runs)",
        f"  decision time after start: {fmt(summary['decision_time_s'], ' s')}",
        f"  angle between the options at the decision: "
        f"{fmt(summary['decision_separation_deg'], ' deg')}",
        f"  mean distance to the targets at the decision: "
        f"{fmt(summary['decision_distance_m'], ' m')}",
    ]
    for seed, why in summary["failures"].items():
        lines.append(f"  seed {seed} failed: {why}")
    for path in summary.get("outputs", []):
        lines.append(f"  output: {path}")
    for line in lines:
        print(line, file=sys.stderr if err else sys.stdout)
