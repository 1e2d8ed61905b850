"""The package layout: stages as layers, imports only downward, no cycles, small modules.

The layers, bottom up: the foundation (errors, the config tree, the data contract, the
compiled path, whole-file writes) and ``factors``; ``world``; ``sensing``; ``association``;
``estimators``; ``evaluation``; ``outputs``; the application (``runner``, ``comparison``,
``bench``); the edges (``cli`` and the package's API in ``graphloc/__init__.py``). A module
may import its own layer and the layers below it, never one above.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

LAYERS: tuple[tuple[str, ...], ...] = (
    (
        "factors",
        "graphloc.errors",
        "graphloc._version",
        "graphloc.config",
        "graphloc.config_loader",
        "graphloc.native",
        "graphloc._kernels",
        "graphloc.atomic",
        "graphloc.measurements",
    ),
    ("graphloc.world",),
    ("graphloc.sensing",),
    ("graphloc.association",),
    ("graphloc.estimators",),
    ("graphloc.evaluation",),
    ("graphloc.outputs",),
    ("graphloc.runner", "graphloc.trial", "graphloc.comparison", "graphloc.bench"),
    ("graphloc.cli", "graphloc"),
)

MAX_TOP_LEVEL_MODULES = 12
MAX_MODULE_LINES = 600
MAX_FUNCTION_LINES = 80


def _modules() -> dict[str, Path]:
    mods = {}
    for base in ("graphloc", "factors"):
        for path in sorted((ROOT / base).rglob("*.py")):
            parts = list(path.relative_to(ROOT).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            mods[".".join(parts)] = path
    for path in sorted((ROOT / "graphloc").glob("*.c")):  # compiled extension modules
        mods[f"graphloc.{path.stem}"] = path
    return mods


MODULES = _modules()


def _layer(module: str) -> int:
    best, depth = None, -1
    for i, prefixes in enumerate(LAYERS):
        for p in prefixes:
            if (module == p or module.startswith(p + ".")) and len(p) > depth:
                best, depth = i, len(p)
    if best is None:
        raise AssertionError(f"{module} belongs to no layer of tests/test_layout.py")
    return best


def _imports(module: str, path: Path) -> set[str]:
    """The project modules ``module`` imports (at any depth of its code)."""
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                up = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join([*up, base] if base else up)
            # ``from pkg import mod`` imports the module; ``from pkg import name``, pkg.
            names = [
                f"{base}.{a.name}" if f"{base}.{a.name}" in MODULES else base for a in node.names
            ]
        else:
            continue
        for name in names:
            while name and name not in MODULES:
                name = name.rpartition(".")[0]
            if name and name != module:
                found.add(name)
    return found


GRAPH = {m: _imports(m, p) if p.suffix == ".py" else set() for m, p in MODULES.items()}


def test_every_module_has_a_layer():
    for module in MODULES:
        _layer(module)


def _within(m: str, t: str) -> bool:
    """A stage package and its own modules (not the package API, ``graphloc`` itself)."""
    return t.startswith(m + ".") or (m.startswith(t + ".") and t != "graphloc")


def test_imports_point_down_or_sideways():
    upward = [
        f"{m} -> {t}"
        for m, targets in GRAPH.items()
        for t in targets
        if _layer(t) > _layer(m) and not _within(m, t)
    ]
    assert not upward, "imports pointing up a layer:\n" + "\n".join(sorted(upward))


def test_no_import_cycles():
    graph = {m: {t for t in ts if not _within(m, t)} for m, ts in GRAPH.items()}
    state: dict[str, int] = {}
    cycles: list[list[str]] = []

    def visit(u: str, stack: list[str]) -> None:
        state[u] = 1
        stack.append(u)
        for v in sorted(graph[u]):
            if state.get(v) == 1:
                cycles.append([*stack[stack.index(v) :], v])
            elif v not in state:
                visit(v, stack)
        stack.pop()
        state[u] = 2

    for m in sorted(graph):
        if m not in state:
            visit(m, [])
    assert not cycles, "import cycles:\n" + "\n".join(" -> ".join(c) for c in cycles)


def test_at_most_twelve_modules_directly_in_the_package():
    top = sorted(p.name for p in (ROOT / "graphloc").glob("*.py"))
    assert len(top) <= MAX_TOP_LEVEL_MODULES, top


@pytest.mark.parametrize("module", sorted(m for m, p in MODULES.items() if p.suffix == ".py"))
def test_module_and_function_sizes(module):
    path = MODULES[module]
    source = path.read_text()
    n_lines = len(source.splitlines())
    assert n_lines <= MAX_MODULE_LINES, f"{path.relative_to(ROOT)}: {n_lines} lines"
    long = [
        f"{node.name} ({node.end_lineno - node.lineno + 1} lines)"
        for node in ast.walk(ast.parse(source))
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef)
        and node.end_lineno - node.lineno + 1 > MAX_FUNCTION_LINES
    ]
    assert not long, f"{path.relative_to(ROOT)}: " + ", ".join(long)
