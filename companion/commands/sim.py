"""`companion sim ...`: simulated worlds for the controller (no vehicle, no rendering)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer


def register(app: typer.Typer) -> None:
    sim = typer.Typer(help="Simulated worlds for the neural controller.", no_args_is_help=True)
    app.add_typer(sim, name="sim")
    _register_predictor(sim)

    @sim.command("vision2d")
    def vision2d(
        scenario: Annotated[str, typer.Option(help="Scenario name (see --list).")] = "sym2",
        runs: Annotated[int, typer.Option(min=1, help="Number of seeded trials.")] = 200,
        seed: Annotated[
            int, typer.Option(help="Master seed (trial i uses SeedSequence(seed) child i).")
        ] = 0,
        json_out: Annotated[
            bool, typer.Option("--json", help="Print the summary as JSON.")
        ] = False,
        trials: Annotated[
            bool, typer.Option(help="With --json: include every trial's outcome.")
        ] = False,
        figures: Annotated[
            Path | None,
            typer.Option(help="Write Fig. 4-style PNGs of the first trial (and a histogram) here."),
        ] = None,
        list_: Annotated[bool, typer.Option("--list", help="List the scenarios and exit.")] = False,
    ) -> None:
        """The paper's Sec. 2.2 world: disk targets, pinhole camera, analytic evidence."""
        import json

        from companion.errors import InputError
        from companion.research.sim.scenarios import SCENARIOS, get_scenario
        from companion.research.sim.vision2d import run_batch, run_trial, summarise

        if list_:
            for name in SCENARIOS:
                typer.echo(f"{name:14s} {get_scenario(name).description}")
            return
        try:
            sc = get_scenario(scenario)
        except InputError as exc:
            raise typer.BadParameter(str(exc), param_hint="--scenario") from exc
        results = run_batch(sc, runs, seed)
        summary = summarise(sc, results)
        if json_out:
            payload: dict[str, object] = {"summary": summary}
            if trials:
                payload["trials"] = [
                    {
                        "seed": r.seed,
                        "reached": r.reached,
                        "reached_sequence": r.reached_sequence,
                        "t_reach_s": _num(r.t_reach_s),
                        "stalled": r.stalled,
                        "t_decision_s": _num(r.t_decision_s),
                        "separation_at_decision_deg": _num(r.separation_at_decision_deg),
                        "both_in_view_at_decision": r.both_in_view_at_decision,
                        "t_commit_s": _num(r.t_commit_s),
                        "commit_kind": r.commit_kind or None,
                        "separation_at_commit_deg": _num(r.separation_at_commit_deg),
                        "both_in_view_at_commit": r.both_in_view_at_commit,
                        "commit_target": r.commit_target,
                        "commitments": r.commitments,
                        "reversals": r.reversals,
                    }
                    for r in results
                ]
            typer.echo(json.dumps(payload, indent=2, allow_nan=False))
        else:
            _print_summary(summary)
        if figures is not None:
            from companion.fov import decision_separation_deg
            from companion.research.sim.figures import plot_separation_histogram, plot_trial

            cc = sc.controller
            pred = (
                decision_separation_deg(cc.alpha_eff, cc.kappa)
                if cc.gain_mode == "adaptive" and len(sc.targets) == 2
                else None
            )
            first = run_trial(sc, results[0].seed, record=True)
            base = run_trial(sc, results[0].seed, record=True, input_driven=True)
            stem = sc.name.replace("-", "_")
            p1 = plot_trial(sc, first, figures / f"fig4_{stem}.png", _title(sc), base, pred)
            p2 = plot_separation_histogram(
                results, pred, figures / f"fig4_{stem}_separation.png", f"{sc.name}, {runs} runs"
            )
            typer.echo(f"wrote {p1}\nwrote {p2}", err=True)


def _title(sc: object) -> str:
    cc = sc.controller  # type: ignore[attr-defined]
    return (
        f"{sc.name}: k={cc.cols}, FOV {cc.hfov_deg:g} deg, alpha {cc.alpha:g}, "  # type: ignore[attr-defined]
        f"kappa {cc.kappa:g}, {cc.gain_mode} gain, {cc.threshold_mode} threshold"
    )


def _num(x: float) -> float | None:
    return None if x != x else float(x)  # NaN -> None (JSON has no NaN)


def _print_summary(summary: dict[str, object]) -> None:
    from rich.console import Console
    from rich.table import Table

    table = Table(title=f"vision2d: {summary['scenario']}", show_header=True)
    table.add_column("quantity")
    table.add_column("value")
    for key, val in summary.items():
        if isinstance(val, dict):
            val = ", ".join(f"{k} {v:.3f}" for k, v in val.items())
        elif isinstance(val, float):
            val = f"{val:.4g}"
        table.add_row(key, str(val))
    Console().print(table)


def _register_predictor(sim: typer.Typer) -> None:
    @sim.command("predictor")
    def predictor(
        runs: Annotated[int, typer.Option(min=1, help="Trials per 2-D grid point.")] = 10,
        seed: Annotated[int, typer.Option(help="Master seed.")] = 0,
        json_out: Annotated[bool, typer.Option("--json", help="Print rows as JSON.")] = False,
        figures: Annotated[
            Path | None, typer.Option(help="Write fig4_predictor.png into this directory.")
        ] = None,
    ) -> None:
        """Measured vs predicted decision separation over kappa, alpha_eff and target size."""
        import dataclasses
        import json

        from companion.research.sim.predictor_check import closed_loop_grid, size_grid_3d

        rows_2d = closed_loop_grid(runs=runs, seed=seed)
        rows_3d = size_grid_3d()
        rows = rows_2d + rows_3d
        if json_out:
            payload = [
                {
                    k: _num(v) if isinstance(v, float) else v
                    for k, v in dataclasses.asdict(r).items()
                }
                for r in rows
            ]
            typer.echo(json.dumps(payload, indent=2, allow_nan=False))
        else:
            from rich.console import Console
            from rich.table import Table

            t = Table(title="decision separation: predicted vs measured (deg)")
            for col in (
                "experiment",
                "kappa",
                "alpha_eff",
                "target",
                "predicted",
                "measured",
                "std",
                "in view",
            ):
                t.add_column(col)
            for r in rows:
                t.add_row(
                    r.experiment,
                    f"{r.kappa:g}",
                    f"{r.alpha_eff:g}",
                    r.target,
                    f"{r.predicted_deg:.2f}",
                    f"{r.measured_deg:.2f}",
                    f"{r.measured_std_deg:.2f}",
                    f"{r.in_view_rate:.2f}",
                )
            Console(width=120).print(t)
        if figures is not None:
            from companion.research.sim.figures import plot_predictor_check

            p = plot_predictor_check(rows_2d, rows_3d, figures / "fig4_predictor.png")
            typer.echo(f"wrote {p}", err=True)
