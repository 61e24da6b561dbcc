"""``--executor ray`` for real: ``ray.util.multiprocessing.Pool`` on a Ray started by this module.

Needs the optional `ray` extra and is skipped where Ray is not installed (CI installs only
`dev`). The Ray instance is local and loopback only: ``RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0``
makes Ray take 127.0.0.1 as the node address, so every Ray server binds 127.0.0.1 on a port
the OS picks; usage statistics are off; its session files live in a pytest temporary directory.
"""

from __future__ import annotations

import importlib.util
import json
import os
import sys
from collections.abc import Iterator
from pathlib import Path
from types import ModuleType

import numpy as np
import pytest
from typer.testing import CliRunner

from companion.cli import app
from companion.errors import ConfigError
from companion.research.arena.env import EnvConfig
from companion.research.arena.runner import make_specs, run_trials

pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(importlib.util.find_spec("ray") is None, reason="needs the `ray` extra"),
]

REPO_ROOT = Path(__file__).resolve().parents[2]
RAY_CPUS = 1


@pytest.fixture(scope="module")
def local_ray(tmp_path_factory: pytest.TempPathFactory) -> Iterator[ModuleType]:
    if "ray" in sys.modules:
        pytest.skip("ray was imported before this module could make it loopback only")
    mp = pytest.MonkeyPatch()
    mp.setenv("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")  # node address 127.0.0.1 (read at import)
    mp.setenv("RAY_USAGE_STATS_ENABLED", "0")
    mp.delenv("RAY_ADDRESS", raising=False)
    # Ray's workers are new processes: they find the project the way the tests do.
    mp.setenv(
        "PYTHONPATH", os.pathsep.join(filter(None, [str(REPO_ROOT), os.environ.get("PYTHONPATH")]))
    )
    import ray

    ray.init(
        num_cpus=RAY_CPUS,
        include_dashboard=False,
        log_to_driver=False,
        _temp_dir=str(tmp_path_factory.mktemp("ray")),
    )
    try:
        assert ray.util.get_node_ip_address() == "127.0.0.1"
        yield ray
    finally:
        ray.shutdown()
        mp.undo()


def test_ray_pool_gives_the_same_trials_as_in_process(local_ray: ModuleType) -> None:
    specs = make_specs(["nd", "pf"], ["sym2"], runs=2, seed=1, env=EnvConfig(max_steps=60))
    seen: list[str] = []
    on_ray = run_trials(
        specs, jobs=None, executor="ray", on_result=lambda r: seen.append(r.planner)
    )
    local = run_trials(specs, jobs=1)
    assert sorted(seen) == ["nd", "nd", "pf", "pf"]
    assert [(r.planner, r.run_index, r.goal, r.steps) for r in on_ray] == [
        (r.planner, r.run_index, r.goal, r.steps) for r in local
    ]
    for a, b in zip(on_ray, local, strict=True):
        np.testing.assert_array_equal(a.trajectory_m, b.trajectory_m)


def test_cli_on_ray_without_jobs_uses_the_clusters_cpus(
    local_ray: ModuleType, tmp_path: Path
) -> None:
    # Without --jobs the pool is sized by the cluster (RAY_CPUS), not by this machine's CPUs.
    args = ["bench", "paper", "--planners", "nd", "--layouts", "sym2", "--runs", "2"]
    args += ["--max-steps", "40", "--executor", "ray", "--out", str(tmp_path), "--json"]
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 0, result.output
    summary = json.loads(result.stdout.strip().splitlines()[-1])
    assert sum(summary["nd"]["sym2"]["goals"]) + summary["nd"]["sym2"]["trapped"] == 2


def test_more_jobs_than_the_cluster_has_cpus_is_a_config_error(local_ray: ModuleType) -> None:
    specs = make_specs(["pf"], ["sym2"], runs=RAY_CPUS + 1, seed=0, env=EnvConfig(max_steps=5))
    with pytest.raises(ConfigError, match="leave --jobs out"):
        run_trials(specs, jobs=RAY_CPUS + 1, executor="ray")
