"""One timing helper for every bench module: per-call wall time, warmed up, garbage collector off.

Not a benchmark itself (``python -m benchmarks`` discovers ``bench_*`` modules only).
"""

from __future__ import annotations

import gc
import time
from collections.abc import Callable

import numpy as np


def sample_ns(fn: Callable[..., object], reps: int, *, indexed: bool = False) -> np.ndarray:
    """(reps,) float64 wall time of each of ``reps`` calls of ``fn``, in nanoseconds.

    ``time.perf_counter_ns`` around each call, after ``max(3, reps // 20)`` warm-up calls, with
    the garbage collector off during the timed calls (restored afterwards). ``indexed``: call
    ``fn(i)`` with the call's index (warm-up and timed calls each count from 0), else ``fn()``.
    """
    for i in range(max(3, reps // 20)):
        if indexed:
            fn(i)
        else:
            fn()
    samples = np.empty(reps)
    gc_was = gc.isenabled()
    gc.disable()
    try:
        if indexed:
            for i in range(reps):
                t0 = time.perf_counter_ns()
                fn(i)
                samples[i] = time.perf_counter_ns() - t0
        else:
            for i in range(reps):
                t0 = time.perf_counter_ns()
                fn()
                samples[i] = time.perf_counter_ns() - t0
    finally:
        if gc_was:
            gc.enable()
    return samples
