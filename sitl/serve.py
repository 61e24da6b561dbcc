"""Serve the SITL until a signal: the simulated vehicle (:mod:`sitl.runner`) or the world that
follows an external one (:mod:`sitl.external`), chosen by ``SitlOptions.follow``."""

from __future__ import annotations

import asyncio
import contextlib
import signal
from collections.abc import Callable
from typing import Any

from sitl.external import run_follow
from sitl.runner import SitlOptions, run_sitl

__all__ = ["run_until_stopped"]


async def run_until_stopped(
    options: SitlOptions,
    on_ready: Callable[[dict[str, Any]], None],
    duration_s: float | None = None,
) -> str:
    """Run until SIGINT/SIGTERM (or ``duration_s``), calling ``on_ready(info)`` once every socket
    is bound. Restores the previous signal handlers. Returns why it stopped."""
    stop = asyncio.Event()
    reason = "duration"
    loop = asyncio.get_running_loop()
    installed: list[signal.Signals] = []

    def on_signal(signame: str) -> None:
        nonlocal reason
        reason = signame
        stop.set()

    for sig in (signal.SIGINT, signal.SIGTERM):
        with contextlib.suppress(NotImplementedError, RuntimeError):
            loop.add_signal_handler(sig, on_signal, sig.name)
            installed.append(sig)
    try:
        if options.follow:
            runner: Any = run_follow(options)
        else:
            runner = run_sitl(options)
        async with runner as sitl:
            on_ready(sitl.ready_info())
            with contextlib.suppress(TimeoutError):
                async with asyncio.timeout(duration_s):
                    await stop.wait()
    finally:
        for sig in installed:
            loop.remove_signal_handler(sig)
    return reason
