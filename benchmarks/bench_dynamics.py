"""Neural dynamics speed: factored O(k) step vs the dense W form, tangent eigenvalue, full res.

Everything is measured in one process, side by side, with ``time.perf_counter_ns`` around each
call (garbage collector off), and reported as median and 90th percentile. The machine is shared
and loaded by other work, so numbers vary run to run by tens of percent: the one-minute load
average is printed with the results; compare ratios measured in the same run.

Evidence maps: "sparse" = two target blobs covering ~6 % of the grid (an HSV-mask situation);
"dense" = positive evidence on every neuron. The compiled kernels cost the same for both (no
sparse path); both are kept to show it.
"""

from __future__ import annotations

import os
import platform
import time
from collections.abc import Callable

import numpy as np

from benchmarks.timing import sample_ns
from companion.dynamics import (
    NeuralPopulation,
    coarse_step,
    dominant_tangent_eigenvalue,
    paper_lambda1,
    step,
)
from companion.geometry import AreaDownsampler, pinhole_rays

TARGETS = {
    "step_k2304_us": 25.0,
    "speedup_vs_dense": 40.0,
    "eig_k2304_us": 100.0,
    "full_res_steps_per_s": 1000.0,
}


def _time_us(fn: Callable[[], object], reps: int, per_call: int = 1) -> dict[str, float]:
    """Median / p90 / min of ``fn`` in microseconds per unit (``per_call`` units per call)."""
    samples = sample_ns(fn, reps)
    samples /= 1e3 * per_call
    return {
        "median_us": float(np.median(samples)),
        "p90_us": float(np.percentile(samples, 90)),
        "min_us": float(samples.min()),
        "reps": reps,
    }


def _blas_info() -> str:
    """BLAS library, kernel and thread count (threadpoolctl, if installed)."""
    try:
        from threadpoolctl import threadpool_info
    except ImportError:
        return "unknown (threadpoolctl not installed)"
    return "; ".join(
        f"{i.get('internal_api')} {i.get('version')} {i.get('architecture')} "
        f"threads={i.get('num_threads')}"
        for i in threadpool_info()
        if i.get("user_api") == "blas"
    )


def _evidence(rows: int, cols: int, kind: str, rng: np.random.Generator) -> np.ndarray:
    if kind == "dense":
        return rng.uniform(0.1, 1.0, rows * cols)
    grid = np.zeros((rows, cols))
    r0, r1 = int(rows * 0.4), int(rows * 0.6)
    w = max(1, cols // 12)
    grid[r0 : r1 + 1, cols // 4 - w // 2 : cols // 4 + w // 2 + 1] = 1.0
    grid[r0 : r1 + 1, 3 * cols // 4 - w // 2 : 3 * cols // 4 + w // 2 + 1] = 1.0
    return grid.ravel()


def _dense_step_factory(
    P: np.ndarray, u: np.ndarray, a: float, alpha: float, dt: float
) -> tuple[Callable[[], object], np.ndarray, Callable[[np.ndarray], np.ndarray]]:
    """The paper's form with W = U P^T P U built once (its most favourable case), buffers reused."""
    W = (P * u).T @ (P * u)
    k = u.size
    n = np.full(k, 1.0 / k)
    z = np.empty(k)
    out = np.empty(k)

    def one(nv: np.ndarray) -> np.ndarray:
        np.dot(W, nv, out=z)
        np.multiply(z, -alpha, out=z)
        np.exp(z, out=z)
        np.add(z, 1.0, out=z)
        np.divide(a * dt, z, out=z)
        np.multiply(nv, 1.0 - dt, out=out)
        np.add(out, z, out=out)
        np.divide(out, out.sum(), out=out)
        return out

    return (lambda: one(n)), n, one


def run(args) -> dict:  # noqa: ANN001 - argparse.Namespace from benchmarks.__main__
    quick = bool(getattr(args, "quick", False))
    rep_override = getattr(args, "repeat", None)

    def reps(n: int) -> int:
        if rep_override:
            return int(rep_override)
        return max(20, n // 10) if quick else n

    rng = np.random.default_rng(0)
    a_c, alpha, dt = 5.0, 3.0, 0.1  # a = 5/k, alpha = 3: the paper's camera-navigation values
    res: dict[str, object] = {
        "machine": {
            "python": platform.python_version(),
            "numpy": np.__version__,
            "cpu_count": os.cpu_count(),
            "loadavg_1min": os.getloadavg()[0],
            "OPENBLAS_CORETYPE": os.environ.get("OPENBLAS_CORETYPE"),
            "blas": _blas_info(),
        },
        "targets": TARGETS,
    }
    rows_out: list[tuple[str, dict[str, float], str]] = []

    # ---------------------------------------------------------------- k = 2304 (36 x 64)
    P = pinhole_rays(64, 36, 120.0)
    k = P.shape[1]
    a = a_c / k
    # compile (or load from numba's cache) outside the timings
    step(np.full(k, 1.0 / k), np.ones(k), P, a, alpha, dt)
    for kind in ("sparse", "dense"):
        u = _evidence(36, 64, kind, rng)
        n = np.full(k, 1.0 / k)
        out = np.empty(k)
        r_step = _time_us(
            lambda u=u, n=n, out=out: step(n, u, P, a, alpha, dt, out=out), reps(5000)
        )
        dense_fn, n_dense, one = _dense_step_factory(P, u, a, alpha, dt)
        # sanity: same numbers
        np.testing.assert_allclose(step(n, u, P, a, alpha, dt), one(n_dense.copy()), rtol=1e-10)
        r_dense = _time_us(dense_fn, reps(300))
        t0 = time.perf_counter_ns()
        for _ in range(3 if quick else 10):
            (P * u).T @ (P * u)
        w_build_us = (time.perf_counter_ns() - t0) / 1e3 / (3 if quick else 10)
        pop = NeuralPopulation(P, a, alpha, dt)
        r_sub = _time_us(lambda pop=pop, u=u: pop.advance(u, 10), reps(1500), per_call=10)
        # what the controller does per camera frame (default 3 sub-steps, then the eigenvalue)
        r_frame = _time_us(
            lambda pop=pop, u=u: (pop.advance(u, 3), pop.dominant_tangent_eigenvalue()),
            reps(1500),
        )
        pop_eig = NeuralPopulation(P, a, alpha, dt)
        pop_eig.advance(u, 200)
        r_pop_eig = _time_us(pop_eig.dominant_tangent_eigenvalue, reps(3000))
        n_eq = np.full(k, 1.0 / k)
        for _ in range(200):
            n_eq = step(n_eq, u, P, a, alpha, dt)
        r_eig = _time_us(
            lambda n_eq=n_eq, u=u: dominant_tangent_eigenvalue(n_eq, u, P, a, alpha), reps(3000)
        )
        r_paper = _time_us(lambda n_eq=n_eq, u=u: paper_lambda1(n_eq, u, P, a, alpha), reps(1000))
        share = float(np.count_nonzero(u)) / k
        entry = {
            "evidence_share": share,
            "step": r_step,
            "dense_W_cached": r_dense,
            "dense_W_build_us": w_build_us,
            "speedup_step_vs_dense": r_dense["median_us"] / r_step["median_us"],
            "population_substep": r_sub,
            "speedup_substep_vs_dense": r_dense["median_us"] / r_sub["median_us"],
            "tangent_eigenvalue": r_eig,
            "population_tangent_eigenvalue": r_pop_eig,
            "population_frame_3_substeps_plus_eigenvalue": r_frame,
            "paper_lambda1": r_paper,
        }
        res[f"k2304_{kind}"] = entry
        tag = f"k=2304 {kind} ({100 * share:.0f}% evidence)"
        rows_out += [
            (f"{tag}: step() pure, validated", r_step, f"target <= {TARGETS['step_k2304_us']:g}"),
            (f"{tag}: dense, W cached", r_dense, ""),
            (f"{tag}: NeuralPopulation sub-step", r_sub, ""),
            (f"{tag}: tangent eigenvalue", r_eig, f"target <= {TARGETS['eig_k2304_us']:g}"),
            (f"{tag}: NeuralPopulation.dominant_tangent_eigenvalue", r_pop_eig, ""),
            (f"{tag}: frame = advance(u, 3) + eigenvalue", r_frame, "controller"),
            (f"{tag}: paper lambda_1", r_paper, "comparison"),
        ]

    # ---------------------------------------------------------------- full resolution
    Pf = pinhole_rays(256, 144, 120.0)
    kf = Pf.shape[1]
    for kind in ("sparse", "dense"):
        u = _evidence(144, 256, kind, rng)
        popf = NeuralPopulation(Pf, a_c / kf, alpha, dt)
        r_full = _time_us(lambda popf=popf, u=u: popf.advance(u, 10), reps(300), per_call=10)
        nf = np.full(kf, 1.0 / kf)
        outf = np.empty(kf)
        r_full_step = _time_us(
            lambda u=u, nf=nf, outf=outf: step(nf, u, Pf, a_c / kf, alpha, dt, out=outf), reps(300)
        )
        r_full_eig = _time_us(
            lambda u=u, nf=nf: dominant_tangent_eigenvalue(nf, u, Pf, a_c / kf, alpha), reps(300)
        )
        res[f"full_res_{kind}"] = {
            "k": kf,
            "population_substep": r_full,
            "steps_per_s": 1e6 / r_full["median_us"],
            "step": r_full_step,
            "tangent_eigenvalue": r_full_eig,
        }
        tag = f"144x256 {kind}"
        rows_out += [
            (
                f"{tag}: NeuralPopulation sub-step",
                r_full,
                f"target >= {TARGETS['full_res_steps_per_s']:g}/s",
            ),
            (f"{tag}: step() pure", r_full_step, ""),
            (f"{tag}: tangent eigenvalue", r_full_eig, ""),
        ]

    # ---------------------------------------------------------------- downsampling
    for hw in ((144, 256), (150, 250)):
        ds = AreaDownsampler(hw, 36, 64)
        img = rng.random(hw).astype(np.float32)
        r_ds = _time_us(lambda ds=ds, img=img: ds(img), reps(2000))
        res[f"downsample_{hw[0]}x{hw[1]}_to_36x64"] = r_ds
        rows_out.append((f"AreaDownsampler {hw[0]}x{hw[1]} -> 36x64 (float32 in)", r_ds, ""))

    # ---------------------------------------------------------------- coarse model
    for K in (2, 3):
        ang = np.radians(np.linspace(-40, 40, K))
        P_bar = np.stack([np.cos(ang), np.sin(ang)])
        C = np.ones(K)
        nb = np.full(K, 1.0 / K)
        noise_rng = np.random.default_rng(1)
        r_coarse = _time_us(
            lambda nb=nb, P_bar=P_bar, C=C, K=K, noise_rng=noise_rng: coarse_step(
                nb, P_bar, C, 2.0, 6.0, 0.1, noise=0.01 * noise_rng.standard_normal(K)
            ),
            reps(5000),
        )
        res[f"coarse_K{K}"] = r_coarse
        rows_out.append((f"coarse_step K={K} (with noise draw)", r_coarse, "paper ~90 us"))

    s = res["k2304_sparse"]
    d = res["k2304_dense"]
    fs = res["full_res_sparse"]
    fd = res["full_res_dense"]
    res["summary"] = {
        "step_k2304_median_us": {"sparse": s["step"]["median_us"], "dense": d["step"]["median_us"]},
        "substep_k2304_median_us": {
            "sparse": s["population_substep"]["median_us"],
            "dense": d["population_substep"]["median_us"],
        },
        "speedup_step_vs_dense": {
            "sparse": s["speedup_step_vs_dense"],
            "dense": d["speedup_step_vs_dense"],
        },
        "eig_k2304_median_us": {
            "sparse": s["tangent_eigenvalue"]["median_us"],
            "dense": d["tangent_eigenvalue"]["median_us"],
            "population_sparse": s["population_tangent_eigenvalue"]["median_us"],
            "population_dense": d["population_tangent_eigenvalue"]["median_us"],
        },
        "full_res_steps_per_s": {"sparse": fs["steps_per_s"], "dense": fd["steps_per_s"]},
    }
    _print(args, rows_out, res)
    return res


def _print(args, rows_out, res) -> None:  # noqa: ANN001
    from rich.table import Table

    console = args.console
    m = res["machine"]
    table = Table(
        title=(
            f"neural dynamics (numpy {m['numpy']}, {m['cpu_count']} cores, "
            f"load {m['loadavg_1min']:.1f}, OPENBLAS_CORETYPE={m['OPENBLAS_CORETYPE']}, "
            f"{m['blas']})"
        )
    )
    for col in ("what", "median us", "p90 us", "min us", "reps", "note"):
        table.add_column(col, justify="left" if col in ("what", "note") else "right")
    for name, r, note in rows_out:
        table.add_row(
            name,
            f"{r['median_us']:.1f}",
            f"{r['p90_us']:.1f}",
            f"{r['min_us']:.1f}",
            str(r["reps"]),
            note,
        )
    console.print(table)
    sm = res["summary"]
    sp, fr = sm["speedup_step_vs_dense"], sm["full_res_steps_per_s"]
    eg = sm["eig_k2304_median_us"]
    console.print(
        f"speed-up of step() over the dense W-cached step: sparse {sp['sparse']:.0f}x, "
        f"dense {sp['dense']:.0f}x (target >= {TARGETS['speedup_vs_dense']:g}x)\n"
        f"tangent eigenvalue k=2304 (median us): pure sparse {eg['sparse']:.0f}, "
        f"dense {eg['dense']:.0f}; NeuralPopulation sparse {eg['population_sparse']:.0f}, "
        f"dense {eg['population_dense']:.0f} (target <= {TARGETS['eig_k2304_us']:g})\n"
        f"full resolution sub-steps/s: sparse {fr['sparse']:.0f}, dense {fr['dense']:.0f} "
        f"(target >= {TARGETS['full_res_steps_per_s']:g})"
    )
