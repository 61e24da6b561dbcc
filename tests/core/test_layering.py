"""Product and research apart: what the service loads, and who may import ``companion.research``.

The service's import closure is measured in a fresh interpreter (``sys.modules`` after importing
what ``companion run`` imports and building and running its parts from the shipped config), so a
module-level import anywhere on that path shows up, however indirect.
"""

from __future__ import annotations

import ast
import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]

# What `companion run --config config/companion.yaml` loads: the console script's module (which
# registers every subcommand), the service, the link, and the pipeline parts built from the
# shipped config exactly as CompanionService.startup builds them; then a few frames through the
# evidence stage and the controller (their lazy imports happen on the first frame), and a flight
# log opened and closed. No network: nothing connects or opens the camera.
_RUN_PATH = r"""
import json, sys, tempfile
from pathlib import Path
import numpy as np
import companion.cli
import companion.service
from companion import sections
from companion.config import load_config
from companion.recorder import FlightRecorder
from companion.types import Frame
from companion.vehicle import open_link
from companion.vehicle.mavsdk_link import route_mavsdk_logs

cfg = load_config(Path("config/companion.yaml"))
route_mavsdk_logs()
evidence = sections.build_evidence(cfg.evidence)
controller = sections.build_controller(cfg.controller)
link = open_link(cfg.link)
camera = sections.build_camera(cfg.camera)
image = np.zeros((144, 256, 3), np.uint8)
image[60:80, 60:80] = (0, 255, 0)
image[60:80, 180:200] = (0, 255, 0)
for seq in range(5):
    controller.update(evidence.process(Frame(seq, seq / 30.0, image)), 1.0 / 30.0)
with tempfile.TemporaryDirectory() as tmp:
    FlightRecorder.open(Path(tmp) / "flight", cfg.recorder).close()
json.dump(sorted(sys.modules), sys.stdout)
"""

# Research-only dependencies: plotting and the scipy root finders (the analyses, figures and the
# MPC baseline need them; flying does not).
RESEARCH_ONLY = ("companion.research", "matplotlib", "scipy.optimize", "sitl")

# Product modules allowed to import companion.research lazily (inside a function), with why.
# companion/commands/: the research CLI commands (`bench`, `sim`, `bifurcation`) import it inside
# the command functions. companion/fov.py: the analysis helpers decision_separation_deg /
# kappa_for_separation need the pitchfork's mu* (research.bifurcation.critical_mu); the
# controller only uses virtual_rays.
LAZY_RESEARCH_IMPORTERS = {"companion/fov.py"}


def _service_modules() -> list[str]:
    proc = subprocess.run(
        [sys.executable, "-c", _RUN_PATH],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    return list(json.loads(proc.stdout))


def test_service_run_path_loads_no_research_module_nor_plotting_nor_root_finder() -> None:
    modules = _service_modules()
    assert "companion.service" in modules and "companion.controller" in modules  # ran for real
    leaked = [m for m in modules if m.startswith(RESEARCH_ONLY)]
    assert leaked == [], (
        f"the service's run path imports research-only modules {leaked[:10]}: import them "
        "lazily inside the function that needs them, or move the code under companion/research/"
    )


def _imports(path: Path) -> list[tuple[int, str, bool]]:
    """(line, imported module, at module level) for every import in ``path``."""
    tree = ast.parse(path.read_text(), filename=str(path))
    top = {id(node) for node in tree.body}
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names = [node.module]
        else:
            continue
        found += [(node.lineno, name, id(node) in top) for name in names]
    return found


def test_product_code_does_not_import_research() -> None:
    """Research may import the product, never the other way round (lazy CLI entry points and the
    listed exceptions aside); no product module imports companion.research at module level."""
    bad = []
    for path in sorted((ROOT / "companion").rglob("*.py")):
        rel = path.relative_to(ROOT).as_posix()
        if rel.startswith("companion/research/"):
            continue
        lazy_ok = rel.startswith("companion/commands/") or rel in LAZY_RESEARCH_IMPORTERS
        for line, name, top_level in _imports(path):
            if name.startswith("companion.research") and (top_level or not lazy_ok):
                bad.append(f"{rel}:{line} imports {name}")
    assert bad == [], "product code imports research code:\n" + "\n".join(bad)


def test_research_layout() -> None:
    """The layout shows which is which: the analyses live under companion/research/ only."""
    for name in ("arena", "sim", "bifurcation.py"):
        assert (ROOT / "companion" / "research" / name).exists(), name
        assert not (ROOT / "companion" / name).exists(), f"companion/{name} is research code"
