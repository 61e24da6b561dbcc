"""Files written by a benchmark run: per-trial CSV, tables (Markdown), JSON summary, panels."""

from __future__ import annotations

import csv
import json
from collections.abc import Sequence
from pathlib import Path

from companion.research.arena.claims import check_claims, claim_lines
from companion.research.arena.figures import plot_fig2
from companion.research.arena.runner import TrialResult
from companion.research.arena.tables import (
    OUTCOME_HEADER,
    TIMING_HEADER,
    CellSummary,
    markdown_table,
    outcome_rows,
    ratio_lines,
    timing_rows,
    to_json,
)


def write_outputs(
    results: Sequence[TrialResult],
    summaries: dict[tuple[str, str], CellSummary],
    out_dir: Path,
    reach_radius_m: float,
) -> list[Path]:
    """Write trials.csv, outcomes.md, timing.md, claims.md, summary.json and the panels."""
    out_dir.mkdir(parents=True, exist_ok=True)
    trials = out_dir / "trials.csv"
    with trials.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(
            ["planner", "layout", "run", "goal", "steps", "variant", "step_ms_mean", "total_ms"]
        )
        for r in results:
            w.writerow(
                [
                    r.planner,
                    r.layout,
                    r.run_index,
                    "" if r.goal is None else r.goal,
                    r.steps,
                    r.variant,
                    f"{r.step_s.mean() * 1e3:.6f}",
                    f"{r.step_s.sum() * 1e3:.4f}",
                ]
            )
    outcomes = out_dir / "outcomes.md"
    outcomes.write_text(markdown_table(OUTCOME_HEADER, outcome_rows(summaries)))
    timing = out_dir / "timing.md"
    lines = "".join(f"- {x}\n" for x in ratio_lines(summaries))
    timing.write_text(markdown_table(TIMING_HEADER, timing_rows(summaries)) + "\n" + lines)
    claims = out_dir / "claims.md"
    claims.write_text("".join(f"- {x}\n" for x in claim_lines(check_claims(summaries))))
    summary = out_dir / "summary.json"
    summary.write_text(json.dumps(to_json(summaries), indent=2) + "\n")
    figure = plot_fig2(results, out_dir / "fig2_panels.png", reach_radius_m)
    return [trials, outcomes, timing, claims, summary, figure]
