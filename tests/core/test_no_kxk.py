"""The model is O(k) in memory: no function ever allocates the k x k coupling matrix.

At k = 4096 a k x k float64 matrix is 134 MB; everything here must peak at a few MB (numpy's
allocations are visible to tracemalloc). Allocations inside the compiled kernels
(:mod:`companion.kernels`, numba) are not, so a second test measures the peak resident memory
of a fresh process at k = 9216 (the matrix would be 680 MB). A regression to a dense form fails;
it does not run the machine out of memory.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tracemalloc
from pathlib import Path

import numpy as np

from companion.dynamics import (
    NeuralPopulation,
    dominant_tangent_eigenvalue,
    paper_lambda1,
    step,
    vector_field,
)
from companion.geometry import pinhole_rays

K_SIDE = 64
LIMIT_BYTES = 8 * 1024 * 1024  # 8 MB; the k x k matrix would be 134 MB, one k-vector 33 kB


def _peak_bytes(fn) -> int:  # type: ignore[no-untyped-def]
    tracemalloc.start()
    try:
        fn()
        return tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()


def test_every_model_function_runs_in_o_k_memory() -> None:
    P = pinhole_rays(K_SIDE, K_SIDE, 100.0)
    k = P.shape[1]
    rng = np.random.default_rng(1)
    u = rng.exponential(1.0, k) * (rng.random(k) < 0.5)
    n = rng.dirichlet(np.ones(k))
    a, alpha = 8.0 / k, 6.0
    pop = NeuralPopulation(P, a, alpha, 0.25, substeps=3)
    calls = {
        "vector_field": lambda: vector_field(n, u, P, a, alpha),
        "step": lambda: step(n, u, P, a, alpha, 0.25),
        "dominant_tangent_eigenvalue": lambda: dominant_tangent_eigenvalue(n, u, P, a, alpha),
        "paper_lambda1": lambda: paper_lambda1(n, u, P, a, alpha),
        "NeuralPopulation.advance": lambda: pop.advance(u),
        "NeuralPopulation.dominant_tangent_eigenvalue": pop.dominant_tangent_eigenvalue,
    }
    for name, fn in calls.items():
        fn()  # warm caches (e.g. the population's direction products)
        peak = _peak_bytes(fn)
        assert peak < LIMIT_BYTES, f"{name} peaked at {peak / 1e6:.1f} MB at k = {k}"


_RSS_SCRIPT = """
import resource
import numpy as np
from companion.dynamics import (
    NeuralPopulation, dominant_tangent_eigenvalue, paper_lambda1, step, vector_field)
from companion.geometry import pinhole_rays

def calls(side):
    P = pinhole_rays(side, side, 100.0)
    k = P.shape[1]
    rng = np.random.default_rng(1)
    u = rng.exponential(1.0, k) * (rng.random(k) < 0.5)
    n = rng.dirichlet(np.ones(k))
    a = 8.0 / k
    pop = NeuralPopulation(P, a, 6.0, 0.25, substeps=3)
    for _ in range(2):
        vector_field(n, u, P, a, 6.0)
        step(n, u, P, a, 6.0, 0.25)
        dominant_tangent_eigenvalue(n, u, P, a, 6.0)
        paper_lambda1(n, u, P, a, 6.0)
        pop.advance(u)  # dense evidence path
        pop.dominant_tangent_eigenvalue()
        pop.advance(np.where(u > 1.0, u, 0.0))  # sparse evidence path
        pop.dominant_tangent_eigenvalue()

calls(8)  # compile / load the kernels and warm every path at a tiny k
base = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
calls(96)  # k = 9216
print(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - base)
"""


def test_compiled_paths_run_in_o_k_memory_too() -> None:
    repo = Path(__file__).resolve().parents[2]
    env = dict(os.environ, PYTHONPATH=str(repo))
    proc = subprocess.run(
        [sys.executable, "-c", _RSS_SCRIPT],
        cwd=repo,
        env=env,
        capture_output=True,
        text=True,
        timeout=240,
    )
    assert proc.returncode == 0, proc.stderr
    grown_kib = int(proc.stdout.split()[-1])  # ru_maxrss is in KiB on Linux
    assert grown_kib < 64 * 1024, f"peak memory grew by {grown_kib / 1024:.0f} MB at k = 9216"
