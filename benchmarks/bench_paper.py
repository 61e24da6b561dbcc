"""Paper planner benchmarks (Fig. 2, Tables S1-S2): a thin wrapper over `companion bench paper`.

    python benchmarks/bench_paper.py [--runs N] [--planners ...] [--layouts ...] [--json] ...

Every option of `companion bench paper` is accepted; see docs/benchmarks.md for the commands
that regenerate the published tables and figures.
"""

from __future__ import annotations

import sys
from pathlib import Path


def main(argv: list[str] | None = None) -> None:
    root = Path(__file__).resolve().parent.parent
    if str(root) not in sys.path:
        sys.path.insert(0, str(root))
    from companion.cli import app

    app(["bench", "paper", *(sys.argv[1:] if argv is None else argv)])


if __name__ == "__main__":
    main()
