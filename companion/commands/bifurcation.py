"""`companion bifurcation`: critical angle and pitchfork kind of the two-option model."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer


def register(app: typer.Typer) -> None:
    @app.command()
    def bifurcation(
        alpha: Annotated[
            float, typer.Option("--alpha", help="Slope of the sigmoid S; must be > 2.")
        ] = 6.0,
        json_out: Annotated[
            bool, typer.Option("--json", help="Print the numbers as JSON.")
        ] = False,
        figures: Annotated[
            Path | None,
            typer.Option(
                "--figures", help="Also write Fig. 7's three panels (PNG) into this folder."
            ),
        ] = None,
        a: Annotated[
            float, typer.Option("--a", help="Saturation bound a for the figures (Fig. 7: 0.8).")
        ] = 0.8,
    ) -> None:
        """Critical mu* and angle theta* of the two-option pitchfork, and its kind."""
        import json
        import math

        from companion.errors import InputError
        from companion.research.bifurcation import (
            critical_angle_deg,
            critical_mu,
            criticality_change_alpha,
            min_critical_angle,
            pitchfork_coefficient,
            pitchfork_kind,
            symmetric_fold,
            write_fig7,
        )

        try:
            mu = critical_mu(alpha)
            result: dict[str, Any] = {
                "alpha": alpha,
                "mu_star": mu,
                "theta_star_deg": critical_angle_deg(alpha),
                "kind": pitchfork_kind(alpha),
                "cubic_coefficient_q": pitchfork_coefficient(alpha),
                "kind_changes_at_alpha": criticality_change_alpha(),
            }
            fold = symmetric_fold(alpha)
            result["fold_mu"] = fold.mu if fold else None
            result["fold_theta_deg"] = math.degrees(math.acos(1.0 - fold.mu)) if fold else None
            best = min_critical_angle()
            result["min_theta_star_deg"] = best.theta_deg
            result["min_at_alpha"] = best.alpha
            result["min_mu_star"] = best.mu
            if figures is not None:
                result["figures"] = [str(p) for p in write_fig7(figures, a=a, alpha=alpha)]
        except InputError as exc:
            typer.echo(f"error: {exc}", err=True)
            raise typer.Exit(code=2) from exc
        if json_out:
            typer.echo(json.dumps(result, indent=2))
            return
        typer.echo(f"alpha            {alpha:g}")
        typer.echo(f"mu*              {result['mu_star']:.6f}")
        typer.echo(f"theta*           {result['theta_star_deg']:.3f} deg")
        typer.echo(
            f"pitchfork        {result['kind']} (q = {result['cubic_coefficient_q']:.4f}; "
            f"supercritical below alpha {result['kind_changes_at_alpha']:.4f})"
        )
        if fold is not None:
            typer.echo(
                f"decided states   exist (stable) from the folds at mu {fold.mu:.5f}, theta "
                f"{result['fold_theta_deg']:.2f} deg (hysteresis up to theta*)"
            )
        typer.echo(
            f"smallest theta*  {best.theta_deg:.3f} deg at alpha {best.alpha:.4f} "
            f"(mu* {best.mu:.5f})"
        )
        for p in result.get("figures", []):
            typer.echo(f"wrote            {p}")
