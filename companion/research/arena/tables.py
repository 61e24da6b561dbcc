"""Outcome and compute-time summaries of benchmark results, and their text renderings.

Per (planner, layout) cell: how many runs reached each goal (layout order), how many were
trapped, the mean number of steps of the runs that reached a goal, and the per-step compute time
pooled over every step of every run (mean and standard deviation, ms) with the mean total
compute time to reach a goal over the runs that did (``None``, printed as infinity, if none did):
the format of the paper's Tables S1-S2. Compute time is per-thread CPU time (see
:class:`~companion.research.arena.runner.TrialResult`); the mean wall time per step is reported too.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from companion.research.arena.layouts import get_layout
from companion.research.arena.runner import TrialResult

if TYPE_CHECKING:
    from rich.console import Console

PAPER_LABELS = {
    "mpc1": "MPC1 (weighted sum)",
    "mpc2": "MPC2 (soft-min)",
    "pf": "PF",
    "rl": "RL",
    "nd": "ND",
}


@dataclass(frozen=True, slots=True)
class CellSummary:
    planner: str
    layout: str
    runs: int
    goals: tuple[int, ...]
    trapped: int
    steps_mean: float | None
    step_ms_mean: float
    step_ms_std: float
    total_ms_mean: float | None
    wall_ms_mean: float | None = None

    def to_json(self) -> dict[str, object]:
        return {
            "goals": list(self.goals),
            "trapped": self.trapped,
            "steps_mean": self.steps_mean,
            "step_ms_mean": self.step_ms_mean,
            "step_ms_std": self.step_ms_std,
        }


def summarize(results: Sequence[TrialResult]) -> dict[tuple[str, str], CellSummary]:
    """One :class:`CellSummary` per (planner, layout), in the order the results come."""
    cells: dict[tuple[str, str], list[TrialResult]] = {}
    for r in results:
        cells.setdefault((r.planner, r.layout), []).append(r)
    out: dict[tuple[str, str], CellSummary] = {}
    for (planner, layout), rs in cells.items():
        k = get_layout(layout).goals_m.shape[0]
        goals = [0] * k
        for r in rs:
            if r.goal is not None:
                goals[r.goal] += 1
        reached = [r for r in rs if r.goal is not None]
        step_ms = np.concatenate([r.step_s for r in rs]) * 1e3
        walls = [r.step_wall_s for r in rs if r.step_wall_s is not None]
        wall_ms = float(np.concatenate(walls).mean() * 1e3) if walls else None
        out[(planner, layout)] = CellSummary(
            planner=planner,
            layout=layout,
            runs=len(rs),
            goals=tuple(goals),
            trapped=len(rs) - len(reached),
            steps_mean=float(np.mean([r.steps for r in reached])) if reached else None,
            step_ms_mean=float(step_ms.mean()),
            step_ms_std=float(step_ms.std()),
            total_ms_mean=float(np.mean([r.step_s.sum() * 1e3 for r in reached]))
            if reached
            else None,
            wall_ms_mean=wall_ms,
        )
    return out


def to_json(summaries: dict[tuple[str, str], CellSummary]) -> dict[str, dict[str, object]]:
    """planner -> layout -> {goals, trapped, steps_mean, step_ms_mean, step_ms_std}."""
    out: dict[str, dict[str, object]] = {}
    for (planner, layout), cell in summaries.items():
        out.setdefault(planner, {})[layout] = cell.to_json()
    return out


def _fmt(x: float | None, digits: int = 1) -> str:
    return "inf" if x is None else f"{x:.{digits}f}"


def _ms(x: float | None) -> str:
    if x is None:
        return "inf"
    return f"{x:.4f}" if x < 0.1 else f"{x:.3f}" if x < 10 else f"{x:.1f}"


def outcome_rows(summaries: dict[tuple[str, str], CellSummary]) -> list[list[str]]:
    """Rows: planner, layout, runs, per-goal counts (with %), trapped, mean steps to reach."""
    rows = []
    for cell in summaries.values():
        goals = " / ".join(f"{g} ({100.0 * g / cell.runs:.0f}%)" for g in cell.goals)
        rows.append(
            [
                PAPER_LABELS.get(cell.planner, cell.planner),
                cell.layout,
                str(cell.runs),
                goals,
                str(cell.trapped),
                _fmt(cell.steps_mean),
            ]
        )
    return rows


OUTCOME_HEADER = ["Method", "Layout", "Runs", "Goals reached (layout order)", "Trapped", "Steps"]
TIMING_HEADER = [
    "Method",
    "Layout",
    "Mean [ms]",
    "Std [ms]",
    "Total to reach [ms]",
    "Wall mean [ms]",
]


# Tables S1-S2 list the methods in this order within each layout.
PAPER_METHOD_ORDER: tuple[str, ...] = ("mpc1", "mpc2", "pf", "rl", "nd")


def _paper_order(summaries: dict[tuple[str, str], CellSummary]) -> list[CellSummary]:
    """Cells grouped by layout (first-seen order), methods in :data:`PAPER_METHOD_ORDER`."""
    layouts = list(dict.fromkeys(layout for _, layout in summaries))

    def rank(name: str) -> int:
        return (
            PAPER_METHOD_ORDER.index(name)
            if name in PAPER_METHOD_ORDER
            else len(PAPER_METHOD_ORDER)
        )

    return sorted(summaries.values(), key=lambda c: (layouts.index(c.layout), rank(c.planner)))


def timing_rows(summaries: dict[tuple[str, str], CellSummary]) -> list[list[str]]:
    """Rows in the order of the paper's Tables S1-S2 (by layout; MPC1, MPC2, PF, RL, ND)."""
    rows = []
    for cell in _paper_order(summaries):
        rows.append(
            [
                PAPER_LABELS.get(cell.planner, cell.planner),
                cell.layout,
                _ms(cell.step_ms_mean),
                _ms(cell.step_ms_std),
                _ms(cell.total_ms_mean),
                _ms(cell.wall_ms_mean),
            ]
        )
    return rows


def ratio_lines(summaries: dict[tuple[str, str], CellSummary]) -> list[str]:
    """``ND : MPC2`` per-step cost ratio for each layout where both ran."""
    lines = []
    layouts = dict.fromkeys(layout for _, layout in summaries)
    for layout in layouts:
        nd, mpc2 = summaries.get(("nd", layout)), summaries.get(("mpc2", layout))
        if nd and mpc2 and nd.step_ms_mean > 0:
            lines.append(
                f"{layout}: ND {nd.step_ms_mean:.4f} ms vs MPC2 {mpc2.step_ms_mean:.3f} ms per "
                f"step, ND : MPC2 = 1 : {mpc2.step_ms_mean / nd.step_ms_mean:.0f}"
            )
    return lines


def markdown_table(header: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines) + "\n"


def print_tables(
    console: Console,
    summaries: dict[tuple[str, str], CellSummary],
    outcome_title: str = "Outcomes",
    timing_title: str = "Per-step compute time",
) -> list[str]:
    """Print the outcome and timing tables, then the :func:`ratio_lines`, on a rich ``Console``.

    Returns the ratio lines (for a JSON summary).
    """
    from rich.table import Table

    for title, header, rows in (
        (outcome_title, OUTCOME_HEADER, outcome_rows(summaries)),
        (timing_title, TIMING_HEADER, timing_rows(summaries)),
    ):
        table = Table(title=title)
        for h in header:
            table.add_column(h)
        for r in rows:
            table.add_row(*r)
        console.print(table)
    lines = ratio_lines(summaries)
    for line in lines:
        console.print(line)
    return lines
