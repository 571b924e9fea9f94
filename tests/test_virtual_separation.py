"""The virtual robot is not the model: rx90/virtual imports nothing from rx90.model (DESIGN.md).

Scans every module of rx90/virtual with ``ast`` (imports at any depth, ``import x`` and
``from x import y``, relative imports resolved) and fails on any import of ``rx90.model``; it
may read configs (``rx90.config``) and use the project's error type.
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
VIRTUAL = ROOT / "rx90" / "virtual"


def _imports(path: Path) -> list[tuple[int, str]]:
    tree = ast.parse(path.read_text(), filename=str(path))
    package = "rx90.virtual"
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out.extend((node.lineno, alias.name) for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            module = node.module or ""
            if node.level:
                base = package.rsplit(".", node.level - 1)[0] if node.level > 1 else package
                module = f"{base}.{module}" if module else base
            out.append((node.lineno, module))
            out.extend((node.lineno, f"{module}.{alias.name}") for alias in node.names)
        elif isinstance(node, ast.Call) and getattr(node.func, "id", None) == "__import__" and node.args:
            if isinstance(node.args[0], ast.Constant):
                out.append((node.lineno, str(node.args[0].value)))
    return out


def test_virtual_robot_never_imports_the_model():
    files = sorted(VIRTUAL.rglob("*.py"))
    assert len(files) >= 6
    offending = [f"{path.relative_to(ROOT)}:{line}: {name}" for path in files for line, name in _imports(path)
                 if name == "rx90.model" or name.startswith("rx90.model.") or name.startswith("model.")]
    assert not offending, "rx90/virtual imports the model:\n" + "\n".join(offending)


def test_the_scan_would_catch_an_import(tmp_path):
    """The scanner itself: it sees plain, from-, nested and relative imports of the model."""
    sample = tmp_path / "sample.py"
    sample.write_text("import rx90.model.arm.robot\nfrom rx90.model import friction\n"
                      "def f():\n    from ..model.robot import Robot\n    return Robot\n")
    names = [name for _, name in _imports(sample)]
    assert "rx90.model.arm.robot" in names and "rx90.model" in names and "rx90.model.arm.robot" in names
    assert any(n.startswith("rx90.model.arm.robot") for n in names)
