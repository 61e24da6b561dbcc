"""``python -m benchmarks [NAME ...] [--json] [--quick] [--repeat N] [--list]``."""

from __future__ import annotations

import argparse
import importlib
import json
import pkgutil
import sys
import time
from pathlib import Path
from types import ModuleType


def discover() -> dict[str, str]:
    """Benchmark name -> module name, for every ``benchmarks/bench_<name>.py``."""
    here = Path(__file__).resolve().parent
    found = {}
    for info in pkgutil.iter_modules([str(here)]):
        if info.name.startswith("bench_"):
            found[info.name[len("bench_") :]] = f"benchmarks.{info.name}"
    return dict(sorted(found.items()))


def _load(module_name: str) -> ModuleType:
    module = importlib.import_module(module_name)
    if not callable(getattr(module, "run", None)):
        raise SystemExit(f"{module_name} has no run(args) function")
    return module


def main(argv: list[str] | None = None) -> int:
    from rich.console import Console

    available = discover()
    parser = argparse.ArgumentParser(
        prog="python -m benchmarks", description="Run the project's benchmarks."
    )
    parser.add_argument(
        "names", nargs="*", help=f"benchmarks to run (default all): {', '.join(available)}"
    )
    parser.add_argument("--json", action="store_true", help="print the results as JSON on stdout")
    parser.add_argument("--quick", action="store_true", help="fewer repetitions (smoke run)")
    parser.add_argument("--repeat", type=int, default=None, help="override repetition counts")
    parser.add_argument("--list", action="store_true", help="list the benchmarks and exit")
    names_first, _ = parser.parse_known_args(argv)
    chosen = names_first.names or list(available)
    unknown = [n for n in chosen if n not in available]
    if unknown:
        parser.error(f"unknown benchmark(s) {unknown}; available: {list(available)}")
    modules = {n: _load(available[n]) for n in chosen}
    for module in modules.values():
        if callable(getattr(module, "add_arguments", None)):
            module.add_arguments(parser)
    args, extra = parser.parse_known_args(argv)
    if args.list:
        for name, module in modules.items():
            doc = (module.__doc__ or "").strip().splitlines()
            print(f"{name:20s} {doc[0] if doc else ''}")
        return 0
    args.extra = extra
    console = Console(stderr=args.json)
    if not console.is_terminal:  # piped or captured: do not squeeze tables into 80 columns
        console = Console(stderr=args.json, width=140)
    args.console = console
    results: dict[str, object] = {}
    for name, module in modules.items():
        t0 = time.perf_counter()
        results[name] = module.run(args)
        args.console.print(f"[dim]{name}: {time.perf_counter() - t0:.1f} s[/dim]")
    if args.json:
        json.dump(results, sys.stdout, indent=2, default=str)
        sys.stdout.write("\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
