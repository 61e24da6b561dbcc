"""What CI checks of an install: build the wheel, install it (with its dependencies) into a fresh
venv, and from an empty directory fly ``companion demo --headless --json`` and write + check the
default config. Nothing of the repository is on the path there.

Slow (a real install: about a minute from the pip cache, see docs/raspberry-pi.md); the times
of each step are printed (``pytest -s``) and in tests/install's notes.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytestmark = [pytest.mark.slow, pytest.mark.sitl, pytest.mark.timeout(1200)]

REPO = Path(__file__).resolve().parents[2]
_NOT_SOURCE = shutil.ignore_patterns(
    ".git", ".venv", "out", "build", "dist", "*.egg-info", "__pycache__", ".pytest_cache",
    ".ruff_cache", ".hypothesis", ".mypy_cache", "docs",
)  # fmt: skip


def _run(argv: list[str], **kw: object) -> subprocess.CompletedProcess[str]:
    return subprocess.run(  # type: ignore[call-overload]
        argv, capture_output=True, text=True, check=False, **kw
    )


def _clean_env() -> dict[str, str]:
    """Our environment without anything that points into the repository or our venv."""
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    env["PATH"] = os.pathsep.join(
        p for p in env.get("PATH", "").split(os.pathsep) if not p.startswith(str(REPO))
    )
    return env


def test_wheel_in_a_fresh_venv_flies_the_demo_from_an_empty_directory(tmp_path: Path) -> None:
    times: dict[str, float] = {}
    env = _clean_env()

    # 1. Build the wheel from a copy of the source tree (symlinks kept, as in a checkout), so no
    #    build/ directory of the work tree can leak stale files into it.
    src = tmp_path / "src"
    shutil.copytree(REPO, src, symlinks=True, ignore=_NOT_SOURCE)
    t = time.monotonic()
    dist = tmp_path / "dist"
    build = _run(
        [sys.executable, "-m", "pip", "wheel", "-v", "--no-deps", "-w", str(dist), str(src)],
        env=env,
    )
    times["build wheel"] = time.monotonic() - t
    print(f"\nbuild wheel: {times['build wheel']:.1f} s")
    log = build.stdout + build.stderr
    assert build.returncode == 0, log[-3000:]
    for warning in ("SetuptoolsDeprecationWarning", "BuildBackendWarning", "is deprecated"):
        assert warning not in log, [line for line in log.splitlines() if warning in line]
    (wheel,) = dist.glob("neuromorphic_companion-*.whl")

    # 2. A fresh venv (no system site-packages) and a real install with dependencies.
    venv = tmp_path / "venv"
    t = time.monotonic()
    made = _run([sys.executable, "-m", "venv", str(venv)], env=env)
    assert made.returncode == 0, made.stderr
    python = str(venv / "bin" / "python")
    install = _run([python, "-m", "pip", "install", "--quiet", "--no-compile", str(wheel)], env=env)
    times["venv + pip install"] = time.monotonic() - t
    print(f"venv + pip install: {times['venv + pip install']:.1f} s")
    assert install.returncode == 0, (install.stdout + install.stderr)[-3000:]
    companion = str(venv / "bin" / "companion")

    empty = tmp_path / "elsewhere"
    empty.mkdir()
    code = "import companion, sitl; print(companion.__file__, sitl.__file__)"
    where = _run([python, "-c", code], cwd=empty, env=env)
    assert where.returncode == 0 and str(REPO) not in where.stdout, where
    assert all(p.startswith(str(venv)) for p in where.stdout.split()), where.stdout

    # 3. The demo from an empty directory: exits 0 with a target reached, output under ./out.
    t = time.monotonic()
    demo = _run(
        [companion, "demo", "--headless", "--json", "--seed", "3", "--timeout-s", "60"],
        cwd=empty, env=env, timeout=600,
    )  # fmt: skip
    times["companion demo"] = time.monotonic() - t
    print(f"companion demo: {times['companion demo']:.1f} s")
    lines = [line for line in demo.stdout.splitlines() if line.strip()]
    assert lines, demo.stderr[-3000:]
    result = json.loads(lines[-1])
    assert demo.returncode == 0, (result, demo.stderr[-3000:])
    assert result["success"] is True and result["reached_target"] is not None, result
    log_path = empty / result["log_path"]  # relative to where the user stands
    assert log_path.exists(), result["log_path"]
    truths = list((empty / "out").rglob("truth.jsonl"))  # the SITL wrote where the user stands
    assert len(truths) == 1 and truths[0].stat().st_size > 0

    # 4. The documented default config, written and checked there.
    init = _run([companion, "config", "init"], cwd=empty, env=env)
    assert init.returncode == 0, init.stderr
    check = _run([companion, "config", "check"], cwd=empty, env=env)
    assert check.returncode == 0 and "companion.yaml: OK" in check.stdout, check
    unit = _run([companion, "config", "unit"], cwd=empty, env=env)
    assert unit.returncode == 0 and "ExecStart=" in unit.stdout

    print("\ninstall timings (s): " + ", ".join(f"{k} {v:.1f}" for k, v in times.items()))
