"""Summaries: counts per goal, trapped, steps and timing statistics."""

from __future__ import annotations

import numpy as np

from companion.research.arena.runner import TrialResult
from companion.research.arena.tables import (
    print_tables,
    ratio_lines,
    summarize,
    timing_rows,
    to_json,
)


def _result(planner: str, layout: str, run: int, goal: int | None, steps: int, ms: float):
    return TrialResult(
        planner, layout, run, goal, steps, np.full(steps, ms / 1e3), np.zeros((steps + 1, 2))
    )


def test_summary_counts_goals_in_layout_order_and_trapped() -> None:
    results = [
        _result("nd", "asym3", 0, 1, 10, 0.05),
        _result("nd", "asym3", 1, 2, 30, 0.05),
        _result("nd", "asym3", 2, 1, 20, 0.05),
        _result("nd", "asym3", 3, None, 300, 0.05),
    ]
    cell = summarize(results)[("nd", "asym3")]
    assert cell.goals == (0, 2, 1)
    assert cell.trapped == 1
    assert cell.steps_mean == 20.0  # over the runs that reached a goal
    assert abs(cell.step_ms_mean - 0.05) < 1e-12
    assert abs(cell.total_ms_mean - 1.0) < 1e-9  # 20 steps x 0.05 ms


def test_a_cell_where_nothing_reached_has_no_steps_or_total() -> None:
    cell = summarize([_result("pf", "sym2", 0, None, 300, 0.01)])[("pf", "sym2")]
    assert cell.steps_mean is None and cell.total_ms_mean is None
    assert timing_rows({("pf", "sym2"): cell})[0][-1] == "inf"


def test_json_shape_and_ratio() -> None:
    results = [_result("nd", "sym2", 0, 0, 10, 0.05), _result("mpc2", "sym2", 0, 1, 10, 5.0)]
    summaries = summarize(results)
    js = to_json(summaries)
    assert set(js) == {"nd", "mpc2"}
    assert set(js["nd"]["sym2"]) == {
        "goals",
        "trapped",
        "steps_mean",
        "step_ms_mean",
        "step_ms_std",
    }
    assert js["mpc2"]["sym2"]["goals"] == [0, 1]
    assert "1 : 100" in ratio_lines(summaries)[0]


def test_print_tables_shows_both_tables_and_returns_the_ratio_lines() -> None:
    from rich.console import Console

    results = [_result("nd", "sym2", 0, 0, 10, 0.05), _result("mpc2", "sym2", 0, 1, 10, 5.0)]
    summaries = summarize(results)
    console = Console(record=True, width=200)
    lines = print_tables(console, summaries, "paper: outcomes", "paper: per-step CPU time")
    text = console.export_text()
    assert lines == ratio_lines(summaries)
    assert "paper: outcomes" in text and "paper: per-step CPU time" in text
    assert lines[0] in text
    assert text.index("paper: outcomes") < text.index("paper: per-step CPU time")


def test_timing_rows_follow_the_papers_tables_by_layout_then_method() -> None:
    results = [
        _result(p, lay, 0, 0, 10, 0.05)
        for p in ("nd", "pf", "mpc1", "mpc2", "rl")
        for lay in ("sym2", "asym3")
    ]
    rows = timing_rows(summarize(results))
    assert [(r[0], r[1]) for r in rows] == [
        (m, lay)
        for lay in ("sym2", "asym3")
        for m in ("MPC1 (weighted sum)", "MPC2 (soft-min)", "PF", "RL", "ND")
    ]
