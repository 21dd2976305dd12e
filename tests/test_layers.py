"""The house rules of common/, checked on the source: layers import only downward, no cycles, no Flower,
and no import tucked inside a function to dodge a cycle."""

from __future__ import annotations

import ast
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
COMMON = REPO / "common"
# Layer of each top-level part of common/; a module may import its own layer and the ones below.
LAYERS = {"files": 0, "figures": 0, "seeds": 0, "data": 1, "algorithm": 2, "tasks": 3, "runs": 4}
# Third-party modules that take seconds to import and that most processes never use: imported where first used,
# so that a ClientApp, the client worker and `fedora --help` start without them.
LAZY_IMPORTS = {"matplotlib", "rliable", "dp_accounting", "torch.utils.tensorboard"}


def module_name(path: Path) -> str:
    parts = path.relative_to(REPO).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def modules() -> dict[str, ast.Module]:
    return {module_name(path): ast.parse(path.read_text(), str(path)) for path in COMMON.rglob("*.py")}


def imported_modules(tree: ast.AST) -> list[tuple[str, ast.stmt]]:
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module:
            found.append((node.module, node))
        elif isinstance(node, ast.Import):
            found.extend((alias.name, node) for alias in node.names)
    return found


def layer(module: str) -> int | None:
    parts = module.split(".")
    return LAYERS.get(parts[1]) if parts[0] == "common" and len(parts) > 1 else None


def test_every_part_of_common_has_a_layer():
    assert {module.split(".")[1] for module in modules() if module != "common"} == set(LAYERS)


def test_common_imports_only_downward_and_never_flower():
    violations = []
    for module, tree in modules().items():
        for imported, node in imported_modules(tree):
            if imported.split(".")[0] == "flwr":
                violations.append(f"{module}:{node.lineno} imports Flower ({imported})")
            own, other = layer(module), layer(imported)
            if own is not None and other is not None and other > own:
                violations.append(f"{module}:{node.lineno} imports {imported}, a layer above it")
    assert not violations, "\n".join(violations)


def test_common_has_no_import_cycle():
    graph = {
        module: {imported for imported, _ in imported_modules(tree) if imported.startswith("common")}
        for module, tree in modules().items()
    }

    def visit(module: str, path: tuple[str, ...]) -> None:
        for imported in graph.get(module, ()):
            assert imported not in path, "import cycle: " + " -> ".join((*path, imported))
            if imported in graph:
                visit(imported, (*path, imported))

    for module in graph:
        visit(module, (module,))


def test_no_import_inside_a_function_in_common_but_the_slow_optional_ones():
    nested = []
    for module, tree in modules().items():
        for function in (n for n in ast.walk(tree) if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef))):
            for imported, node in imported_modules(function):
                if not any(imported == lazy or imported.startswith(lazy + ".") for lazy in LAZY_IMPORTS):
                    nested.append(f"{module}:{node.lineno} in {function.name}() imports {imported}")
    assert not nested, "\n".join(nested)


def test_the_slow_optional_modules_are_not_imported_at_start_up():
    import json
    import subprocess
    import sys

    probe = "import json, sys, fedora_server.cli, fedora_client.app; print(json.dumps(sorted(sys.modules)))"
    loaded = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=True, cwd=REPO)
    assert not LAZY_IMPORTS & set(json.loads(loaded.stdout))
