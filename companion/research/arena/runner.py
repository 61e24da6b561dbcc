"""Seeded benchmark trials and the executors that run them.

A trial is a picklable :class:`TrialSpec` handed to the top-level function :func:`run_trial`,
so the same code runs in-process, in a ``spawn`` process pool (the default for ``jobs > 1``)
or on a Ray cluster through ``ray.util.multiprocessing.Pool``, a drop-in for the local pool.

Seeding: run ``r`` of layout ``L`` with base seed ``s`` uses
``SeedSequence([s, index(L), r])``, split into one generator for the environment noise and one
for the planner. Every planner therefore sees the same noise sequence in run ``r`` (common random
numbers), and a trial's outcome depends only on ``(planner, layout, seed, r)``, not on the
executor or the number of processes.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from companion.errors import ConfigError, OptionalDependencyError
from companion.research.arena.env import EnvConfig, PointMassEnv, position_m
from companion.research.arena.layouts import LAYOUT_NAMES, get_layout
from companion.research.arena.planners import PLANNER_NAMES, PlannerConfigs, make_planner

ExecutorName = Literal["local", "ray"]
EXECUTORS: tuple[str, ...] = ("local", "ray")

# Rough relative cost of one trial, used to start the slow ones first (load balance only).
_COST_RANK = {"mpc2": 0, "mpc1": 1, "rl": 2, "nd": 3, "pf": 4}


@dataclass(frozen=True, slots=True)
class TrialSpec:
    planner: str
    layout: str
    run_index: int
    seed: int
    env: EnvConfig = field(default_factory=EnvConfig)
    planners: PlannerConfigs = field(default_factory=PlannerConfigs)


@dataclass(frozen=True, slots=True)
class TrialResult:
    """One run. ``goal``: layout index of the goal reached, or None when trapped.

    ``step_s`` (steps,): CPU time of each ``planner.act`` call (s, this thread's CPU clock,
    ``time.thread_time``): on a shared machine a descheduled process does not count, so this is
    close to the wall time the call would take on an idle CPU. ``step_wall_s``: wall time
    (``perf_counter``) of the same calls, inflated by any preemption.
    ``trajectory_m`` (steps + 1, 2): positions from the start. ``variant``: see ``Planner``.
    """

    planner: str
    layout: str
    run_index: int
    goal: int | None
    steps: int
    step_s: np.ndarray
    trajectory_m: np.ndarray
    variant: str = ""
    step_wall_s: np.ndarray | None = None

    @property
    def trapped(self) -> bool:
        return self.goal is None


def trial_generators(seed: int, layout: str, run_index: int) -> tuple[np.random.Generator, ...]:
    """(environment, planner) generators of one trial; see the module docstring."""
    ss = np.random.SeedSequence([seed, LAYOUT_NAMES.index(layout), run_index])
    env_ss, planner_ss = ss.spawn(2)
    return np.random.default_rng(env_ss), np.random.default_rng(planner_ss)


def run_trial(spec: TrialSpec) -> TrialResult:
    """Run one seeded episode to success or the step limit (top level: picklable for pools)."""
    layout = get_layout(spec.layout)
    env_rng, planner_rng = trial_generators(spec.seed, spec.layout, spec.run_index)
    env = PointMassEnv(layout.goals_m, spec.env, env_rng)
    planner = make_planner(spec.planner, spec.planners)
    planner.reset(layout.goals_m, planner_rng)
    step_s = np.empty(spec.env.max_steps)
    wall_s = np.empty(spec.env.max_steps)
    traj = np.empty((spec.env.max_steps + 1, 2))
    traj[0] = position_m(env.z)
    cpu, wall = time.thread_time_ns, time.perf_counter_ns
    while not env.done:
        obs = env.observe()
        w0, c0 = wall(), cpu()
        command = planner.act(obs)
        c1, w1 = cpu(), wall()
        step_s[env.steps] = (c1 - c0) * 1e-9
        wall_s[env.steps] = (w1 - w0) * 1e-9
        env.step(command)
        traj[env.steps] = position_m(env.z)
    n = env.steps
    return TrialResult(
        spec.planner,
        spec.layout,
        spec.run_index,
        env.reached,
        n,
        step_s[:n].copy(),
        traj[: n + 1].astype(np.float32),
        planner.variant,
        wall_s[:n].copy(),
    )


def validate_names(
    planners: Sequence[str], layouts: Sequence[str]
) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """The names, checked; :class:`ConfigError` listing the allowed ones otherwise."""
    return _checked("planner", planners, PLANNER_NAMES), _checked("layout", layouts, LAYOUT_NAMES)


def _checked(what: str, names: Sequence[str], allowed: Sequence[str]) -> tuple[str, ...]:
    """``names`` without repeats (first order kept); ConfigError if empty or one is unknown."""
    bad = [x for x in names if x not in allowed]
    if bad or not names:
        raise ConfigError(
            f"unknown {what}(s) {', '.join(map(repr, bad)) or '(none given)'}; "
            f"allowed: {', '.join(allowed)}"
        )
    return tuple(dict.fromkeys(names))


def make_specs(
    planners: Sequence[str],
    layouts: Sequence[str],
    runs: int,
    seed: int,
    env: EnvConfig | None = None,
    planner_configs: PlannerConfigs | None = None,
) -> list[TrialSpec]:
    """All trials of a benchmark, slow planners first."""
    planners, layouts = validate_names(planners, layouts)
    if runs < 1:
        raise ConfigError(f"runs must be >= 1, got {runs}")
    env = env or EnvConfig()
    cfgs = planner_configs or PlannerConfigs()
    specs = [
        TrialSpec(p, lay, r, seed, env, cfgs)
        for p in planners
        for lay in layouts
        for r in range(runs)
    ]
    specs.sort(key=lambda s: (_COST_RANK.get(s.planner, 9), s.run_index))
    return specs


def limit_blas_threads() -> None:
    """Pin BLAS/OpenMP pools to one thread in this process (pool initializer).

    The MPC solvers make many tiny BLAS calls; with OpenBLAS's default threads on a busy CPU each
    call waits for a descheduled helper thread, which was measured to slow MPC steps ~40x.
    """
    from threadpoolctl import threadpool_limits

    threadpool_limits(limits=1)


def _ray_pool(jobs: int | None):  # type: ignore[no-untyped-def]
    """``ray.util.multiprocessing.Pool`` of ``jobs`` actors (None: one per CPU of the cluster).

    The pool joins the Ray instance this process already runs, else the cluster at
    ``RAY_ADDRESS``, else it starts a local one. Ray refuses a pool larger than the cluster's
    CPUs with a bare ValueError; that becomes a :class:`ConfigError` naming both numbers.
    """
    try:
        from ray.util.multiprocessing import Pool
    except ImportError as exc:
        raise OptionalDependencyError(
            "executor 'ray' needs Ray: pip install 'neuromorphic-companion[ray]' "
            "(or use --executor local)"
        ) from exc
    try:
        return Pool(processes=jobs, initializer=limit_blas_threads)
    except ValueError as exc:
        raise ConfigError(
            f"executor 'ray' cannot start {jobs} workers: {exc} "
            "(leave --jobs out to use every CPU of the cluster)"
        ) from exc


def run_trials(
    specs: Sequence[TrialSpec],
    jobs: int | None = 1,
    executor: str = "local",
    on_result: Callable[[TrialResult], None] | None = None,
) -> list[TrialResult]:
    """Run ``specs``; results sorted by (planner, layout, run). ``on_result`` sees each as it ends.

    ``executor='local'`` with ``jobs == 1`` runs in this process; with ``jobs > 1`` it uses a
    ``spawn`` multiprocessing pool. ``executor='ray'`` uses ``ray.util.multiprocessing.Pool``
    (connects to a running cluster if ``RAY_ADDRESS`` is set, else starts a local one).
    ``jobs=None`` means every CPU: this machine's for ``local``, the Ray cluster's for ``ray``.
    """
    if executor not in EXECUTORS:
        raise ConfigError(f"unknown executor {executor!r}; allowed: {', '.join(EXECUTORS)}")
    if jobs is not None and jobs < 1:
        raise ConfigError(f"jobs must be >= 1, got {jobs}")
    results: list[TrialResult] = []

    def collect(it: Iterable[TrialResult]) -> None:
        for res in it:
            results.append(res)
            if on_result is not None:
                on_result(res)

    if executor == "ray":
        pool = _ray_pool(min(jobs, len(specs)) if jobs else None)
        try:
            collect(pool.imap_unordered(run_trial, specs, chunksize=1))
        finally:
            pool.terminate()
    else:
        _run_local(specs, jobs or os.cpu_count() or 1, collect)
    results.sort(
        key=lambda r: (PLANNER_NAMES.index(r.planner), LAYOUT_NAMES.index(r.layout), r.run_index)
    )
    return results


def _run_local(
    specs: Sequence[TrialSpec], jobs: int, collect: Callable[[Iterable[TrialResult]], None]
) -> None:
    """In this process (one job or one trial), else in a ``spawn`` pool of ``jobs`` processes."""
    if jobs == 1 or len(specs) <= 1:
        from threadpoolctl import threadpool_limits

        with threadpool_limits(limits=1):
            collect(run_trial(s) for s in specs)
        return
    import multiprocessing

    ctx = multiprocessing.get_context("spawn")
    with ctx.Pool(processes=min(jobs, len(specs)), initializer=limit_blas_threads) as pool:
        collect(pool.imap_unordered(run_trial, specs, chunksize=1))
