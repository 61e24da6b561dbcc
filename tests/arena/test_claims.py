"""The acceptance claims are judged from the summaries: holds, fails, or cannot say."""

from __future__ import annotations

import numpy as np

from companion.research.arena.claims import ClaimCheck, check_claims, claim_lines
from companion.research.arena.runner import TrialResult
from companion.research.arena.tables import summarize


def _runs(
    planner: str, layout: str, goals: list[int | None], ms: float = 0.05
) -> list[TrialResult]:
    return [
        TrialResult(planner, layout, i, g, 10, np.full(10, ms / 1e3), np.zeros((11, 2)))
        for i, g in enumerate(goals)
    ]


def _by_claim(checks: list[ClaimCheck]) -> dict[str, ClaimCheck]:
    return {c.claim.split(":")[0]: c for c in checks}


def _paper_like(nd_sym2: list[int | None], nd_ms: float = 0.05) -> list[TrialResult]:
    return (
        _runs("nd", "sym2", nd_sym2, nd_ms)
        + _runs("nd", "sym3", [0, 1, 2] * 67, nd_ms)
        + _runs("nd", "asym3", [1] * 190 + [0] * 10, nd_ms)
        + _runs("pf", "sym2", [None] * 20)
        + _runs("pf", "sym3", [None] * 20)
        + _runs("mpc1", "sym2", [None] * 20)
        + _runs("mpc1", "sym3", [None] * 20)
        + _runs("mpc2", "sym2", [0, 1] * 10, 5.0)
    )


def test_every_claim_holds_on_a_paper_like_run() -> None:
    checks = check_claims(summarize(_paper_like([0] * 110 + [1] * 90)))
    assert [c.ok for c in checks] == [True] * len(checks), claim_lines(checks)
    assert len(checks) == 8


def test_an_uneven_split_a_stray_run_and_a_slow_nd_fail() -> None:
    results = _paper_like([0] * 130 + [1] * 69 + [None], nd_ms=0.2)
    results[-1] = _runs("mpc2", "sym2", [None])[0]  # one MPC2 run trapped
    checks = _by_claim(check_claims(summarize(results)))
    assert checks["ND splits sym2 evenly"].ok is False
    assert checks["ND reaches a goal in every run"].ok is False
    assert checks["MPC2 (soft-min) reaches a goal in every run"].ok is False
    assert checks["ND per-step CPU time under the paper's 0.09 ms"].ok is False
    assert checks["ND splits sym3 evenly"].ok is True


def test_too_few_runs_or_cells_not_run_cannot_decide() -> None:
    few = _runs("nd", "sym2", [0, 1] * 10) + _runs("nd", "asym3", [1] * 20)
    checks = _by_claim(check_claims(summarize(few)))
    assert checks["ND splits sym2 evenly"].ok is None  # 20 runs < 200
    assert "50% / 50% of 20 runs" in checks["ND splits sym2 evenly"].measured
    assert checks["PF trapped in every run of the symmetric layouts"].ok is None
    assert checks["ND goes to the lower group in asym3 in >= 90% of >= 200 runs"].ok is None
    assert checks["PF trapped in every run of the symmetric layouts"].measured == "not run"
    assert all(
        line.startswith(("[holds]", "[n/a]", "[FAILS]"))
        for line in claim_lines(list(checks.values()))
    )
