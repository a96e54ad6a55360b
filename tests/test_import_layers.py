"""Imports run one way: the sweep orchestrates methods, methods never reach back into the sweep."""

import ast
from pathlib import Path

import mjpbench

PACKAGE = Path(mjpbench.__file__).parent


def _imported_modules(path: Path) -> set[str]:
    names: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names |= {alias.name for alias in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module:
            names.add(node.module)
    return names


def test_no_method_module_imports_the_sweep_package():
    offenders = {
        str(path.relative_to(PACKAGE)): sorted(m for m in _imported_modules(path) if m.startswith("mjpbench.sweep"))
        for path in (PACKAGE / "methods").rglob("*.py")
    }
    assert {k: v for k, v in offenders.items() if v} == {}
