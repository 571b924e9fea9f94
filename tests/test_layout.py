"""The layout rules of DESIGN.md, read off the import graph (ast), not trusted to review.

* No stage in ``rx90/pipeline`` imports another stage, at module level or inside a function
  (shared code lives in ``rx90/model`` or ``rx90/pipeline/models.py``): no import circle among
  the stages can exist.
* Physics modules (``rx90/model``) import neither the CLI, the stages, the artefacts nor the
  virtual robot.
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1] / "rx90"
#: Shared helpers of the stages, not stages themselves.
PIPELINE_SHARED = {"__init__", "models", "figures", "measurements", "log_readers"}


def _imports(path: Path) -> list[tuple[int, str]]:
    """(line, module) of every absolute import in the file, nested ones included."""
    out = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out += [(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            out.append((node.lineno, node.module))
            out += [(node.lineno, f"{node.module}.{alias.name}") for alias in node.names]
    return out


def _stage_graph() -> dict[str, set[str]]:
    stages = {p.stem for p in (ROOT / "pipeline").glob("*.py")} - PIPELINE_SHARED
    graph = {}
    for stage in stages:
        targets = set()
        for _, module in _imports(ROOT / "pipeline" / f"{stage}.py"):
            parts = module.split(".")
            if parts[:2] == ["rx90", "pipeline"] and len(parts) > 2 and parts[2] in stages and parts[2] != stage:
                targets.add(parts[2])
        graph[stage] = targets
    return graph


def test_no_stage_imports_another_stage():
    graph = _stage_graph()
    assert len(graph) >= 8, sorted(graph)  # the scan sees the stages
    edges = sorted((a, b) for a, targets in graph.items() for b in targets)
    assert edges == [], f"stage imports stage: {edges} (move the shared code to rx90/model or pipeline/models.py)"


def test_no_import_circle_among_pipeline_modules():
    """Among all of rx90/pipeline's modules (shared helpers included) the import graph is acyclic."""
    modules = {p.stem for p in (ROOT / "pipeline").glob("*.py")}
    graph = {m: {mod.split(".")[2] for _, mod in _imports(ROOT / "pipeline" / f"{m}.py")
                 if mod.startswith("rx90.pipeline.") and mod.split(".")[2] in modules and mod.split(".")[2] != m}
             for m in modules}
    state: dict[str, int] = {}

    def visit(node, trail):
        state[node] = 1
        for nxt in graph[node]:
            assert state.get(nxt) != 1, f"import circle: {' -> '.join(trail + [node, nxt])}"
            if nxt not in state:
                visit(nxt, trail + [node])
        state[node] = 2

    for module in sorted(graph):
        if module not in state:
            visit(module, [])


def test_physics_modules_do_no_io_imports():
    forbidden = ("rx90.cli", "rx90.pipeline", "rx90.artefacts", "rx90.virtual")
    bad = [f"{path.name}:{line} imports {module}" for path in sorted((ROOT / "model").glob("*.py"))
           for line, module in _imports(path) if module.startswith(forbidden)]
    assert bad == []
