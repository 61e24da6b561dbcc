"""The benchmark runner discovers bench_* modules (the benchmarks themselves are not tests)."""

from __future__ import annotations

import pytest

from benchmarks.__main__ import discover, main


def test_runner_discovers_dynamics_and_lists_it(capsys) -> None:
    assert discover()["dynamics"] == "benchmarks.bench_dynamics"
    assert main(["dynamics", "--list"]) == 0
    assert "dynamics" in capsys.readouterr().out


def test_runner_rejects_unknown_names() -> None:
    with pytest.raises(SystemExit) as info:
        main(["no_such_benchmark"])
    assert info.value.code == 2


def test_every_benchmark_lives_under_benchmarks() -> None:
    """One naming: a benchmark is ``benchmarks/bench_<name>.py``, run by ``./dev bench <name>``
    (the SITL render and CPU benchmarks moved there from ``sitl/*_bench.py``)."""
    from pathlib import Path

    found = discover()
    assert {"dynamics", "evidence", "paper", "pipeline", "render", "sitl_cpu"} <= set(found)
    root = Path(__file__).resolve().parents[2]
    assert not list(root.glob("sitl/*bench*.py"))
    assert not (root / "companion" / "bench").exists()
