"""The layout rules of DESIGN.md, read off the import graph (ast), not trusted to review.

* No stage in ``rx90/pipeline`` imports another stage, at module level or inside a function
  (shared code lives in ``rx90/model`` or ``rx90/pipeline/models.py``): no import circle among
  the stages can exist.
* Physics modules (``rx90/model``) import neither the CLI, the stages, the artefacts nor the
  virtual robot.
* The floors of ``rx90/model`` (docs/architecture.md's table, read here): a package imports only
  packages on lower floors, no private name crosses a package boundary, each face (``__init__``)
  is under 40 lines of public names, and the import graph of all of ``rx90`` has no circle.
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1] / "rx90"
#: Shared helpers of the stages, not stages themselves.
PIPELINE_SHARED = {"__init__", "models", "figures", "measurements"}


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
    assert_acyclic(graph)


def assert_acyclic(graph: dict[str, set[str]]) -> None:
    """Depth-first search of an import graph; the first circle found fails, spelled out."""
    state: dict[str, int] = {}

    def visit(node, trail):
        state[node] = 1
        for nxt in sorted(graph[node]):
            assert state.get(nxt) != 1, f"import circle: {' -> '.join(trail + [node, nxt])}"
            if nxt not in state:
                visit(nxt, trail + [node])
        state[node] = 2

    for module in sorted(graph):
        if module not in state:
            visit(module, [])


def test_physics_modules_do_no_io_imports():
    forbidden = ("rx90.cli", "rx90.pipeline", "rx90.artefacts", "rx90.virtual")
    bad = [f"{path.name}:{line} imports {module}" for path in sorted((ROOT / "model").rglob("*.py"))
           for line, module in _imports(path) if module.startswith(forbidden)]
    assert bad == []


# --------------------------------------------------------------------------------------------
# The floors of rx90/model (issue 31)

MODEL = ROOT / "model"
ARCHITECTURE = ROOT.parent / "docs" / "architecture.md"


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT.parent).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _modules() -> dict[str, Path]:
    return {_module_name(p): p for p in ROOT.rglob("*.py")}


def _targets(path: Path, modules: dict[str, Path]) -> list[tuple[int, str, str | None]]:
    """(line, imported module, imported name or None) of every absolute import; ``from p import m``
    of a submodule m counts as an import of p.m."""
    out = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out += [(node.lineno, alias.name, None) for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            for alias in node.names:
                full = f"{node.module}.{alias.name}"
                out.append((node.lineno, full, None) if full in modules else (node.lineno, node.module, alias.name))
    return out


def _package(module: str) -> str | None:
    parts = module.split(".")
    return parts[2] if parts[:2] == ["rx90", "model"] and len(parts) > 2 else None


def _floors() -> dict[str, int]:
    floors = {}
    for line in ARCHITECTURE.read_text().splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) == 2 and cells[0].isdigit():
            for name in cells[1].split(","):
                assert name.strip() not in floors, f"{name.strip()} on two floors of docs/architecture.md"
                floors[name.strip()] = int(cells[0])
    return floors


def test_every_model_package_has_a_floor_and_no_module_sits_outside_a_package():
    packages = {p.name for p in MODEL.iterdir() if (p / "__init__.py").exists()}
    assert len(packages) >= 10, packages
    assert packages == set(_floors()), "docs/architecture.md's floors table and rx90/model's packages differ"
    loose = sorted(p.name for p in MODEL.glob("*.py") if p.name != "__init__.py")
    assert loose == [], f"modules on rx90/model's ground floor, outside any package: {loose}"


def test_model_packages_import_only_lower_floors():
    floors, modules = _floors(), _modules()
    bad = []
    for module, path in modules.items():
        own = _package(module)
        if own is None:
            continue
        for line, target, _ in _targets(path, modules):
            other = _package(target)
            if other is not None and other != own and floors[other] >= floors[own]:
                relation = "a sibling" if floors[other] == floors[own] else "a higher floor"
                bad.append(f"{path.relative_to(ROOT.parent)}:{line} ({own}, floor {floors[own]}) imports {other}, {relation}")
    assert bad == [], "\n".join(bad)


def test_no_private_name_crosses_a_package_boundary():
    modules = _modules()
    bad = []
    for module, path in modules.items():
        for line, target, name in _targets(path, modules):
            if (name or target.rsplit(".", 1)[-1]).startswith("_") and not target.endswith("__init__"):
                other = _package(target)
                if other is not None and other != _package(module):
                    bad.append(f"{path.relative_to(ROOT.parent)}:{line} imports {target}{'.' + name if name else ''}")
    assert bad == [], "\n".join(bad)


def test_faces_are_short_lists_of_public_names():
    for face in sorted(MODEL.glob("*/__init__.py")):
        lines = face.read_text().splitlines()
        assert len(lines) < 40, f"{face.relative_to(ROOT.parent)}: {len(lines)} lines"
        tree = ast.parse(face.read_text())
        for node in tree.body:
            assert isinstance(node, (ast.Expr, ast.ImportFrom, ast.Assign)), f"{face}: only a docstring, imports and __all__"
            if isinstance(node, ast.ImportFrom):
                assert node.module.startswith(f"rx90.model.{face.parent.name}."), f"{face}: imports {node.module}"
                assert not [a.name for a in node.names if a.name.startswith("_")], f"{face}: exports a private name"
        exported = [a.name for n in tree.body if isinstance(n, ast.ImportFrom) for a in n.names]
        declared = [n.value.elts for n in tree.body if isinstance(n, ast.Assign)]
        assert declared and sorted(e.value for e in declared[0]) == sorted(exported), f"{face}: __all__ != its imports"


def test_no_import_circle_in_rx90():
    """Module-level graph of all of rx90, imports at any depth (a function-level import still ties two modules)."""
    modules = _modules()
    graph = {m: {t for _, t, _ in _targets(p, modules) if t in modules and t != m}
             for m, p in modules.items()}
    assert_acyclic(graph)
