"""Product and research apart: what the service loads, and who may import ``companion.research``.

The service's import closure is measured in a fresh interpreter (``sys.modules`` after importing
what ``companion run`` imports and building and running its parts from the shipped config), so a
module-level import anywhere on that path shows up, however indirect.
"""

from __future__ import annotations

import ast
import functools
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


@functools.cache
def _trees() -> dict[Path, ast.Module]:
    """Every module of ``companion``, parsed once for all the tests here."""
    return {
        path: ast.parse(path.read_text(), filename=str(path))
        for path in sorted((ROOT / "companion").rglob("*.py"))
    }


def _imports(path: Path) -> list[tuple[int, str, bool]]:
    """(line, imported module, at module level) for every import in ``path``."""
    tree = _trees()[path]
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
    """Research may import the product, never the other way round: only the research CLI commands
    (``companion bench``, ``sim``, ``bifurcation``) import it, inside the command functions."""
    bad = []
    for path in _trees():
        rel = path.relative_to(ROOT).as_posix()
        if rel.startswith("companion/research/"):
            continue
        lazy_ok = rel.startswith("companion/commands/")
        for line, name, top_level in _imports(path):
            if name.startswith("companion.research") and (top_level or not lazy_ok):
                bad.append(f"{rel}:{line} imports {name}")
    assert bad == [], "product code imports research code:\n" + "\n".join(bad)


def test_research_layout() -> None:
    """The layout shows which is which: the analyses live under companion/research/ only."""
    for name in ("arena", "sim", "bifurcation.py"):
        assert (ROOT / "companion" / "research" / name).exists(), name
        assert not (ROOT / "companion" / name).exists(), f"companion/{name} is research code"


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


@functools.cache
def _import_graph() -> dict[str, set[str]]:
    """File -> files it imports (at any depth, lazy imports included), within ``companion``."""
    modules = {_module_name(p) for p in _trees()}
    graph: dict[str, set[str]] = {}
    for path, tree in _trees().items():
        me = _module_name(path)
        graph[me] = set()
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                targets = [f"{node.module}.{a.name}" for a in node.names] + [node.module]
            else:
                continue
            for t in targets:
                if t in modules and t != me:
                    graph[me].add(t)
                    break  # `from pkg import mod` names the module, else the package
    return graph


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """One cycle per strongly connected component of more than one node (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def _packages(graph: dict[str, set[str]]) -> dict[str, set[str]]:
    """The graph with every subpackage of ``companion`` drawn as one node (as the layout is)."""

    def top(m: str) -> str:
        parts = m.split(".")
        is_pkg = len(parts) > 2 or (ROOT / "companion" / parts[-1]).is_dir()
        return ".".join(parts[:2]) if is_pkg else m

    folded: dict[str, set[str]] = {}
    for src, dsts in graph.items():
        folded.setdefault(top(src), set()).update(top(d) for d in dsts if top(d) != top(src))
    return folded


def test_no_import_circles_between_files_nor_packages() -> None:
    """No file imports itself round a loop (e.g. evidence/registry <-> hsv, flow), and no two
    subpackages import each other (e.g. camera/ <-> recorder/), lazy imports included."""
    graph = _import_graph()
    assert _cycles(graph) == []
    assert _cycles(_packages(graph)) == []


def test_missions_and_the_service_do_not_import_the_cli() -> None:
    """The CLI sits on top: nothing below it imports companion.commands or companion.cli."""
    graph = _import_graph()
    up = sorted(
        f"{src} -> {dst}"
        for src, dsts in graph.items()
        if not src.startswith(("companion.commands", "companion.cli", "companion.__main__"))
        for dst in dsts
        if dst.startswith(("companion.commands", "companion.cli"))
    )
    assert up == []


def test_one_protocol_per_seam() -> None:
    """The service's sections name the seams' Protocols; they are defined once, by the seams."""
    from companion import sections
    from companion.camera.base import CameraSource
    from companion.evidence.base import EvidenceStage

    assert sections.CameraSource is CameraSource
    assert sections.EvidenceStage is EvidenceStage
    defined = [
        node.name
        for tree in _trees().values()
        for node in tree.body
        if isinstance(node, ast.ClassDef) and node.name in ("CameraSource", "EvidenceStage")
    ]
    assert sorted(defined) == ["CameraSource", "EvidenceStage"]  # each defined once
