"""The issue's acceptance claims, checked on a benchmark's summaries.

Each :class:`ClaimCheck` states one claim (the paper's, in the issue's numbers), what this run
measured, and a verdict: ``True`` (holds), ``False`` (does not), ``None`` (this run cannot say:
the cell was not run, or it has fewer runs than the claim needs). The claims on shares of runs
(the splits, the lower group) need at least :data:`MIN_STAT_RUNS` runs per cell: with 20 runs a
fair coin leaves 40-60 % one time in four.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from companion.research.arena.layouts import get_layout
from companion.research.arena.tables import PAPER_LABELS, CellSummary

MIN_STAT_RUNS = 200
ND_STEP_MS_PAPER = 0.09  # the paper's ND per-step cost (Tables S1-S2)
SYMMETRIC_LAYOUTS = ("sym2", "sym3")
SPLIT_BOUNDS = {"sym2": (0.40, 0.60), "sym3": (0.20, 0.47)}  # share of runs per goal
LOWER_GROUP_MIN = 0.90


@dataclass(frozen=True, slots=True)
class ClaimCheck:
    claim: str
    measured: str
    ok: bool | None

    @property
    def verdict(self) -> str:
        return {True: "holds", False: "FAILS", None: "n/a"}[self.ok]


Summaries = dict[tuple[str, str], CellSummary]


def _cells(summaries: Summaries, planner: str, layouts: tuple[str, ...]) -> list[CellSummary]:
    return [summaries[(planner, lay)] for lay in layouts if (planner, lay) in summaries]


def _all(cells: list[CellSummary], pred: Callable[[CellSummary], bool]) -> bool | None:
    return all(pred(c) for c in cells) if cells else None


def _trapped_everywhere(summaries: Summaries, planner: str) -> ClaimCheck:
    cells = _cells(summaries, planner, SYMMETRIC_LAYOUTS)
    measured = ", ".join(f"{c.layout} {c.trapped}/{c.runs} trapped" for c in cells) or "not run"
    return ClaimCheck(
        f"{PAPER_LABELS[planner]} trapped in every run of the symmetric layouts",
        measured,
        _all(cells, lambda c: c.trapped == c.runs),
    )


def _reaches_everywhere(summaries: Summaries, planner: str) -> ClaimCheck:
    cells = [c for (p, _), c in summaries.items() if p == planner]
    measured = ", ".join(f"{c.layout} {c.runs - c.trapped}/{c.runs}" for c in cells) or "not run"
    return ClaimCheck(
        f"{PAPER_LABELS[planner]} reaches a goal in every run",
        measured,
        _all(cells, lambda c: c.trapped == 0),
    )


def _split(summaries: Summaries, layout: str) -> ClaimCheck:
    lo, hi = SPLIT_BOUNDS[layout]
    claim = f"ND splits {layout} evenly: each goal {lo:.0%}-{hi:.0%} of >= {MIN_STAT_RUNS} runs"
    cell = summaries.get(("nd", layout))
    if cell is None:
        return ClaimCheck(claim, "not run", None)
    shares = [g / cell.runs for g in cell.goals]
    measured = " / ".join(f"{s:.0%}" for s in shares) + f" of {cell.runs} runs"
    if cell.runs < MIN_STAT_RUNS:
        return ClaimCheck(claim, measured, None)
    return ClaimCheck(claim, measured, all(lo <= s <= hi for s in shares))


def _lower_group(summaries: Summaries) -> ClaimCheck:
    claim = (
        f"ND goes to the lower group in asym3 in >= {LOWER_GROUP_MIN:.0%} "
        f"of >= {MIN_STAT_RUNS} runs"
    )
    cell = summaries.get(("nd", "asym3"))
    if cell is None:
        return ClaimCheck(claim, "not run", None)
    lower = sum(cell.goals[i] for i in get_layout("asym3").lower_group)
    share = lower / cell.runs
    measured = f"{lower}/{cell.runs} ({share:.0%})"
    if cell.runs < MIN_STAT_RUNS:
        return ClaimCheck(claim, measured, None)
    return ClaimCheck(claim, measured, share >= LOWER_GROUP_MIN)


def _nd_cost(summaries: Summaries) -> ClaimCheck:
    cells = [c for (p, _), c in summaries.items() if p == "nd"]
    measured = ", ".join(f"{c.layout} {c.step_ms_mean:.4f} ms" for c in cells) or "not run"
    return ClaimCheck(
        f"ND per-step CPU time under the paper's {ND_STEP_MS_PAPER} ms",
        measured,
        _all(cells, lambda c: c.step_ms_mean < ND_STEP_MS_PAPER),
    )


def check_claims(summaries: Summaries) -> list[ClaimCheck]:
    """Every claim of the issue's "What it must show" that a benchmark run can decide."""
    return [
        _trapped_everywhere(summaries, "pf"),
        _trapped_everywhere(summaries, "mpc1"),
        _reaches_everywhere(summaries, "mpc2"),
        _reaches_everywhere(summaries, "nd"),
        _split(summaries, "sym2"),
        _split(summaries, "sym3"),
        _lower_group(summaries),
        _nd_cost(summaries),
    ]


def claim_lines(checks: list[ClaimCheck]) -> list[str]:
    """``[verdict] claim: measured`` per check."""
    return [f"[{c.verdict}] {c.claim}: {c.measured}" for c in checks]
