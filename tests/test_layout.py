"""The package's shape, as review would check it: small modules and functions, imports that go one
way (no cycle between modules), and no private name imported from another module."""
import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
#: source folder -> installed package (pyproject.toml's package-dir)
PACKAGES = {"smoothturn": "smoothturn", "controllers": "smoothturn.controllers", "planners": "smoothturn.planners",
            "eval": "smoothturn.eval"}


def _modules() -> dict[str, Path]:
    mods = {}
    for folder, pkg in PACKAGES.items():
        for p in sorted((ROOT / folder).rglob("*.py")):
            parts = [x for x in p.relative_to(ROOT / folder).with_suffix("").parts if x != "__init__"]
            mods[".".join([pkg, *parts])] = p
    return mods


def _imports(name: str, path: Path, mods: dict[str, Path]):
    """``(target module, imported name or None)`` for every import of ``path`` that lands in the package."""
    base = name.split(".") if path.name == "__init__.py" else name.split(".")[:-1]
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.ImportFrom):
            mod = node.module or ""
            if node.level:
                mod = ".".join(base[:len(base) - node.level + 1] + ([mod] if mod else []))
            for a in node.names:
                if f"{mod}.{a.name}" in mods:
                    yield f"{mod}.{a.name}", None
                elif mod in mods:
                    yield mod, a.name
        elif isinstance(node, ast.Import):
            for a in node.names:
                if a.name in mods:
                    yield a.name, None


def test_modules_and_functions_are_small():
    """No module over 500 lines, no function over 80 (what a reader takes in at one sitting)."""
    big = []
    for name, path in _modules().items():
        src = path.read_text(encoding="utf-8")
        if len(src.splitlines()) > 500:
            big.append(f"{name}: {len(src.splitlines())} lines")
        for node in ast.walk(ast.parse(src)):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)) and node.end_lineno - node.lineno + 1 > 80:
                big.append(f"{name}.{node.name}: {node.end_lineno - node.lineno + 1} lines")
    assert not big, big


def test_imports_have_no_cycle_and_no_private_names():
    mods = _modules()
    graph = {m: set() for m in mods}
    private = []
    for m, path in mods.items():
        for target, imported in _imports(m, path, mods):
            if target != m:
                graph[m].add(target)
            if imported and imported.startswith("_") and not imported.startswith("__"):
                private.append(f"{m} imports {target}.{imported}")
    assert not private, private
    state: dict[str, int] = {}

    def visit(m, stack):
        state[m] = 1
        for t in sorted(graph[m]):
            if state.get(t) == 1:
                pytest.fail("import cycle: " + " -> ".join(stack[stack.index(t):] + [t]))
            if t not in state:
                visit(t, stack + [t])
        state[m] = 2

    for m in sorted(graph):
        if m not in state:
            visit(m, [m])
    assert len(graph) > 40  # the walk saw the package
