"""`companion bench paper` command line."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from companion.cli import app


def test_json_is_the_last_line_with_the_documented_shape(tmp_path: Path) -> None:
    result = CliRunner().invoke(
        app,
        [
            "bench",
            "paper",
            "--planners",
            "nd,pf",
            "--layouts",
            "sym2,asym3",
            "--runs",
            "2",
            "--jobs",
            "1",
            "--max-steps",
            "150",
            "--out",
            str(tmp_path),
            "--json",
        ],
    )
    assert result.exit_code == 0, result.output
    summary = json.loads(result.stdout.strip().splitlines()[-1])
    assert set(summary) == {"nd", "pf"}
    for planner in summary.values():
        assert set(planner) == {"sym2", "asym3"}
    nd = summary["nd"]["asym3"]
    assert set(nd) == {"goals", "trapped", "steps_mean", "step_ms_mean", "step_ms_std"}
    assert len(nd["goals"]) == 3 and sum(nd["goals"]) + nd["trapped"] == 2
    assert summary["pf"]["sym2"]["trapped"] == 2 and summary["pf"]["sym2"]["steps_mean"] is None
    assert "[holds] PF trapped in every run of the symmetric layouts" in result.stdout
    files = (
        "trials.csv",
        "outcomes.md",
        "timing.md",
        "claims.md",
        "summary.json",
        "fig2_panels.png",
    )
    for name in files:
        assert (tmp_path / name).stat().st_size > 0
    assert json.loads((tmp_path / "summary.json").read_text()) == summary


def test_unknown_planner_is_a_clear_error(tmp_path: Path) -> None:
    result = CliRunner().invoke(
        app, ["bench", "paper", "--planners", "nd,rrt", "--out", str(tmp_path), "--json"]
    )
    assert result.exit_code == 2
    assert "rrt" in result.output and "allowed: nd, pf, mpc1, mpc2, rl" in result.output


def test_help_shows_the_bracketed_text_and_every_option() -> None:
    # Typer renders help as rich markup: an unescaped "[ray]" vanished from the text.
    result = CliRunner().invoke(app, ["bench", "paper", "--help"], env={"COLUMNS": "200"})
    assert result.exit_code == 0
    assert "SeedSequence([seed, layout, r])" in result.output
    assert "[ray] extra" in result.output
    for option in ("--planners", "--layouts", "--runs", "--seed", "--json", "--executor", "--jobs"):
        assert option in result.output


def test_without_jobs_the_local_executor_uses_one_process_per_cpu(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from companion.research.arena import runner

    seen: list[int] = []
    real = runner._run_local

    def spy(specs, jobs, collect):  # noqa: ANN001, ANN202 - same signature as _run_local
        seen.append(jobs)
        return real(specs, 1, collect)  # record the pool size, run in-process

    monkeypatch.setattr(runner, "_run_local", spy)
    monkeypatch.setattr(runner.os, "cpu_count", lambda: 3)
    args = ["bench", "paper", "--planners", "pf", "--layouts", "sym2", "--runs", "2"]
    result = CliRunner().invoke(app, [*args, "--max-steps", "5", "--out", str(tmp_path)])
    assert result.exit_code == 0, result.output
    assert seen == [3]
