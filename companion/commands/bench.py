"""`companion bench paper` and `companion bench train-rl`: the paper's planner benchmarks."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

DEFAULT_PLANNERS = "nd,pf,mpc1,mpc2,rl"
DEFAULT_LAYOUTS = "sym2,sym3,asym3"


def _split(text: str) -> list[str]:
    return [x.strip() for x in text.split(",") if x.strip()]


def register(app: typer.Typer) -> None:
    bench = typer.Typer(
        help="Reproduce the paper's planner benchmarks (Fig. 2, Tables S1-S2).",
        no_args_is_help=True,
    )

    @bench.command("paper")
    def paper(
        planners: str = typer.Option(DEFAULT_PLANNERS, help="Comma-separated planner names."),
        layouts: str = typer.Option(DEFAULT_LAYOUTS, help="Comma-separated layout names."),
        runs: int = typer.Option(20, min=1, help="Seeded runs per planner and layout."),
        seed: int = typer.Option(
            0, help="Base seed (run r uses SeedSequence(\\[seed, layout, r]))."
        ),
        jobs: int | None = typer.Option(
            None,
            min=1,
            help="Worker processes (1: run in this process). Default: every CPU, this machine's "
            "with --executor local, the Ray cluster's with --executor ray.",
        ),
        executor: str = typer.Option(
            "local", help="local (process pool) or ray (needs the \\[ray] extra)."
        ),
        out: Annotated[Path, typer.Option(help="Directory for tables, JSON and figure.")] = Path(
            "bench_out"
        ),
        max_steps: int = typer.Option(
            600, min=1, help="Step limit (dt 0.1 s) after which a run counts as trapped."
        ),
        json_out: bool = typer.Option(False, "--json", help="Print the summary as JSON last."),
    ) -> None:
        """Run N seeded trials per planner and layout; write outcome/timing tables and panels."""
        import json

        from rich.console import Console
        from rich.progress import BarColumn, MofNCompleteColumn, Progress, TimeElapsedColumn

        from companion.errors import ConfigError, OptionalDependencyError
        from companion.research.arena.claims import check_claims, claim_lines
        from companion.research.arena.env import EnvConfig
        from companion.research.arena.report import write_outputs
        from companion.research.arena.runner import make_specs, run_trials
        from companion.research.arena.tables import print_tables, summarize, to_json

        err = Console(stderr=True)
        console = Console()
        try:
            env = EnvConfig(max_steps=max_steps)
            specs = make_specs(_split(planners), _split(layouts), runs, seed, env)
            with Progress(
                "[progress.description]{task.description}",
                BarColumn(),
                MofNCompleteColumn(),
                TimeElapsedColumn(),
                console=err,
            ) as progress:
                task = progress.add_task("trials", total=len(specs))
                results = run_trials(
                    specs, jobs=jobs, executor=executor, on_result=lambda _: progress.advance(task)
                )
        except (ConfigError, OptionalDependencyError) as exc:
            err.print(f"[red]error:[/red] {exc}")
            raise typer.Exit(2) from exc
        summaries = summarize(results)
        paths = write_outputs(results, summaries, out, env.reach_radius_m)
        print_tables(console, summaries)
        for line in claim_lines(check_claims(summaries)):
            console.print(line, markup=False, highlight=False, soft_wrap=True)
        console.print(f"wrote {', '.join(str(p) for p in paths)}")
        if json_out:
            typer.echo(json.dumps(to_json(summaries)))

    @bench.command("rl-bias")
    def rl_bias(
        configs: int = typer.Option(200, min=1, help="Random configurations per goal count."),
        seed: int = typer.Option(
            0, help="Base seed (configuration i of K goals: SeedSequence(\\[seed, K, i]))."
        ),
        json_out: bool = typer.Option(False, "--json", help="Print the metrics as JSON last."),
    ) -> None:
        """Order-bias metrics M1-M3 of the committed RL policy (paper Supp. Sec. 1.6)."""
        import json

        from rich.console import Console
        from rich.table import Table

        from companion.errors import ConfigError
        from companion.research.arena.rl_bias import order_bias_study

        console = Console()
        try:
            study = order_bias_study(configs, seed)
        except ConfigError as exc:
            Console(stderr=True).print(f"[red]error:[/red] {exc}")
            raise typer.Exit(2) from exc
        table = Table(title="RL order bias (M1: to the closest goal; M2, M3 by observation slot)")
        for h in ("Goals", "Configs", "Reached", "M1", "M2 (closest)", "M3 (first reached)"):
            table.add_column(h)
        for k, m in study.items():
            table.add_row(
                str(k),
                str(m.configs),
                str(m.reached),
                f"{m.m1:.2f}",
                " / ".join(f"{x:.2f}" for x in m.m2),
                " / ".join(f"{x:.2f}" for x in m.m3),
            )
        console.print(table)
        if json_out:
            typer.echo(json.dumps({str(k): m.to_json() for k, m in study.items()}))

    @bench.command("train-rl")
    def train_rl(
        steps: int = typer.Option(300_000, min=1024, help="PPO environment steps."),
        seed: int = typer.Option(0, help="Training seed."),
        envs: int = typer.Option(4, min=1, help="Parallel environments (in-process)."),
        shuffle_every_step: bool = typer.Option(
            False, help="Re-draw the goals' observation order every step (Supp. 1.6 variant)."
        ),
        out: Annotated[
            Path | None, typer.Option(help="Output .npz (default: the committed weights file).")
        ] = None,
    ) -> None:
        """Train the RL baseline with PPO (needs the `rl` extra) and export numpy weights."""
        from rich.console import Console

        from companion.research.arena.planners.rl import default_weights_path

        err = Console(stderr=True)
        try:
            import stable_baselines3  # noqa: F401
            import torch  # noqa: F401
        except ImportError as exc:
            err.print(
                "[red]error:[/red] train-rl needs the `rl` extra: "
                "pip install 'neuromorphic-companion[rl]' (torch, stable-baselines3, gymnasium)"
            )
            raise typer.Exit(2) from exc
        from companion.research.arena.rl_train import TrainSettings, train

        path = out or default_weights_path()
        settings = TrainSettings(
            total_steps=steps, seed=seed, n_envs=envs, shuffle_every_step=shuffle_every_step
        )
        train(settings, path)
        typer.echo(f"wrote {path}")

    app.add_typer(bench, name="bench")
