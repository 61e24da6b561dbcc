"""The model is O(k) in memory: no function ever allocates the k x k coupling matrix.

At k = 4096 a k x k float64 matrix is 134 MB; everything here must peak at a few MB (numpy's
allocations are visible to tracemalloc). A regression to a dense form fails, it does not run the
machine out of memory.
"""

from __future__ import annotations

import tracemalloc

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
