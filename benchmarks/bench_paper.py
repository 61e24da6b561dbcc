"""Paper planner benchmarks: Fig. 2 outcomes and Tables S1-S2 compute time (ND, PF, MPC1/2, RL).

Under ``python -m benchmarks paper`` it runs every planner on every layout: 20 seeded runs
(``--quick``: 2 runs, 300-step limit; ``--repeat N``: N runs) in this process, prints the tables
and returns planner -> layout -> summary. Standalone, ``python benchmarks/bench_paper.py ARGS``
is ``companion bench paper ARGS`` (see docs/benchmarks.md for the published runs).
"""

from __future__ import annotations

import sys
from pathlib import Path


def _repo_on_path() -> None:
    root = Path(__file__).resolve().parent.parent
    if str(root) not in sys.path:
        sys.path.insert(0, str(root))


def run(args) -> dict:  # noqa: ANN001 - argparse.Namespace from benchmarks.__main__
    _repo_on_path()
    from companion.research.arena.claims import check_claims, claim_lines
    from companion.research.arena.env import EnvConfig
    from companion.research.arena.layouts import LAYOUT_NAMES
    from companion.research.arena.planners import PLANNER_NAMES
    from companion.research.arena.runner import make_specs, run_trials
    from companion.research.arena.tables import print_tables, summarize, to_json

    quick = bool(getattr(args, "quick", False))
    runs = getattr(args, "repeat", None) or (2 if quick else 20)
    env = EnvConfig(max_steps=300 if quick else 600)
    specs = make_specs(PLANNER_NAMES, LAYOUT_NAMES, runs, seed=0, env=env)
    summaries = summarize(run_trials(specs, jobs=1))
    lines = print_tables(args.console, summaries, "paper: outcomes", "paper: per-step CPU time")
    claims = claim_lines(check_claims(summaries))
    for line in claims:
        args.console.print(line, markup=False, highlight=False, soft_wrap=True)
    return {
        "runs": runs,
        "max_steps": env.max_steps,
        "cells": to_json(summaries),
        "ratios": lines,
        "claims": claims,
    }


def main(argv: list[str] | None = None) -> None:
    _repo_on_path()
    from companion.cli import app

    app(["bench", "paper", *(sys.argv[1:] if argv is None else argv)])


if __name__ == "__main__":
    main()
