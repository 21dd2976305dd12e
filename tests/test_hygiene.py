"""The test suite's own house rules: what several modules share lives in conftest.py or a module that is not a
test module, so importing one test module never collects, or depends on, another's tests."""

from __future__ import annotations

import ast
from pathlib import Path

TESTS = Path(__file__).resolve().parent


def imported_names(tree: ast.Module) -> list[tuple[str, int]]:
    """Every module an import statement names, with its line; ``from tests import x`` names ``tests.x``."""
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            base = node.module or ""
            found.append((base, node.lineno))
            found.extend((f"{base}.{alias.name}" if base else alias.name, node.lineno) for alias in node.names)
        elif isinstance(node, ast.Import):
            found.extend((alias.name, node.lineno) for alias in node.names)
    return found


def imports_of_test_modules(directory: Path) -> list[str]:
    """``file:line imports module`` for each test module in ``directory`` that imports another test module."""
    test_modules = {path.stem for path in directory.glob("test_*.py")}
    violations = []
    for path in sorted(directory.glob("test_*.py")):
        for name, line in imported_names(ast.parse(path.read_text(), str(path))):
            last = name.split(".")[-1]
            if last in test_modules and name.split(".")[0] in ("tests", last):
                violations.append(f"{path.name}:{line} imports {name}")
    return violations


def test_no_test_module_imports_another():
    violations = imports_of_test_modules(TESTS)
    assert not violations, "shared code belongs in conftest.py or a non-test module:\n" + "\n".join(violations)


def test_the_check_finds_an_import_of_a_test_module(tmp_path):
    (tmp_path / "test_a.py").write_text("from tests.test_b import helper\nimport test_b\nfrom tests import test_b\n")
    (tmp_path / "test_b.py").write_text("from tests.cli_runs import run_fedora\nimport json\n")
    assert imports_of_test_modules(tmp_path) == [
        "test_a.py:1 imports tests.test_b",
        "test_a.py:2 imports test_b",
        "test_a.py:3 imports tests.test_b",
    ]
