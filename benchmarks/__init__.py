"""Speed and paper-reproduction benchmarks (not tests: nothing here asserts a time).

Run ``python -m benchmarks [NAME ...] [--json] [--quick]`` from the repository root. Every
module ``benchmarks/bench_<name>.py`` is discovered and must expose

``run(args: argparse.Namespace) -> dict``
    Runs the benchmark and returns its results (JSON-serialisable). It prints its own rich table
    on ``args.console`` (a :class:`rich.console.Console`; it writes to stderr when ``--json`` is
    given, so stdout carries only the JSON). ``args`` also has ``json`` (bool), ``quick`` (bool:
    fewer repetitions, for smoke runs), ``repeat`` (int or None: override the repetition count)
    and ``extra`` (list of unparsed command-line words, for module-specific options).

Optionally ``add_arguments(parser: argparse.ArgumentParser) -> None`` to declare options of its
own, and a module docstring whose first line is shown by ``--list``.
"""
