"""The `companion` command line.

Each module in :mod:`companion.commands` owns one group of subcommands and exposes
``register(app: typer.Typer) -> None``. Modules are discovered, so adding a command never means
editing this file. Command modules import their heavy dependencies inside the command functions,
so ``companion --help`` stays fast.
"""

from __future__ import annotations

import importlib
import pkgutil

import typer

import companion.commands

app = typer.Typer(
    name="companion",
    help="Fly a multirotor toward visual targets with neuromorphic decision dynamics.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)


def _register_commands() -> None:
    for info in sorted(pkgutil.iter_modules(companion.commands.__path__), key=lambda m: m.name):
        if info.name.startswith("_"):
            continue
        module = importlib.import_module(f"companion.commands.{info.name}")
        module.register(app)


@app.callback()
def _root() -> None:
    """Fly a multirotor toward visual targets with neuromorphic decision dynamics."""


_register_commands()


def main() -> None:
    app()
