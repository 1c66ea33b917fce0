"""The import layers of the whole tree (docs/ARCHITECTURE.md, "Layers"): no module imports a
package of a higher layer, and no import cycle exists between modules at import time."""

from __future__ import annotations

import ast
from collections.abc import Iterator
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent

#: Package → layer; a package may import packages of its own layer or lower ones, never of a
#: higher one (the cycle check keeps packages of one layer from importing each other around).
LAYERS: dict[str, int] = {
    "companion": 0,  # the package root: version only
    "companion.errors": 0,
    "companion.wire": 0,
    "companion.tasks": 0,
    "companion.atomic": 0,
    "companion.hashing": 0,
    "companion.control": 1,
    "companion.metrics": 1,
    "companion.flightlog": 1,
    "sitl": 1,
    "mission": 1,
    "companion.config": 2,
    "companion.flight": 3,
    "companion.predictor": 4,
    "companion.daemon": 5,
    "companion.experiment": 6,
    "companion.bench": 6,
    "companion.cli": 7,
    "companion.__main__": 7,
}


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(REPO).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _package(module: str) -> str:
    parts = module.split(".")
    return ".".join(parts[:2]) if parts[0] == "companion" and len(parts) > 1 else parts[0]


def _imports(tree: ast.AST, *, top_level_only: bool) -> Iterator[tuple[int, str, list[str]]]:
    """``(line, module, candidates)`` of each project import in ``tree``: ``candidates`` are
    the modules the import may load, most specific first (``from pkg import name`` →
    ``pkg.name`` if that is a submodule, else ``pkg``). ``top_level_only``: the imports that run
    when the module is imported (not inside functions or ``if TYPE_CHECKING``)."""
    if top_level_only:
        nodes: list[ast.AST] = []
        stack = list(ast.iter_child_nodes(tree))
        while stack:
            node = stack.pop()
            if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef | ast.Lambda):
                continue
            if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
                stack.extend(node.orelse)
                continue
            nodes.append(node)
            stack.extend(ast.iter_child_nodes(node))
    else:
        nodes = list(ast.walk(tree))
    for node in nodes:
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            items = [(node.module, [f"{node.module}.{a.name}", node.module]) for a in node.names]
        elif isinstance(node, ast.Import):
            items = [(a.name, [a.name]) for a in node.names]
        else:
            continue
        for module, candidates in items:
            if module.split(".")[0] in ("companion", "sitl", "mission"):
                yield node.lineno, module, candidates


def _sources(root: Path) -> list[Path]:
    return sorted(p for pkg in ("companion", "sitl", "mission") for p in (root / pkg).rglob("*.py"))


def layer_violations(paths: list[Path]) -> list[str]:
    """Every import (anywhere in a module) of a package of a higher layer than the importing
    package's."""
    bad = []
    for path in paths:
        src = _module_name(path)
        src_pkg = _package(src)
        tree = ast.parse(path.read_text(encoding="utf-8"))
        for line, name in sorted({(ln, m) for ln, m, _ in _imports(tree, top_level_only=False)}):
            dst_pkg = _package(name)
            if dst_pkg == src_pkg:
                continue
            if dst_pkg not in LAYERS or src_pkg not in LAYERS:
                bad.append(f"{path.relative_to(REPO)}:{line}: {name} (package without a layer)")
            elif LAYERS[dst_pkg] > LAYERS[src_pkg]:
                bad.append(f"{path.relative_to(REPO)}:{line}: {src_pkg} imports {dst_pkg}")
    return bad


def import_cycles(paths: list[Path]) -> list[list[str]]:
    """Cycles of the module graph of import-time imports (Tarjan's strongly connected
    components of more than one module)."""
    modules = {_module_name(p): p for p in paths}
    graph: dict[str, set[str]] = {}
    for mod, path in modules.items():
        tree = ast.parse(path.read_text(encoding="utf-8"))
        deps = set()
        for _, module, candidates in _imports(tree, top_level_only=True):
            name: str | None = next((n for n in candidates if n in modules), None)
            if name is None:  # ``import pkg.mod.attr``-like: the longest module prefix
                name = module
                while name and name not in modules:
                    name = name.rpartition(".")[0]
            if name and name != mod:
                deps.add(name)
        graph[mod] = deps
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    cycles: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                cycles.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return cycles


def test_layers_no_import_from_a_higher_layer() -> None:
    """Every package imports only packages of lower layers (imports inside functions too)."""
    paths = _sources(REPO)
    assert len(paths) > 100, "the scan found too few modules"
    assert layer_violations(paths) == []


def test_layers_no_import_cycle() -> None:
    """No two modules import each other, directly or around a loop, at import time."""
    assert import_cycles(_sources(REPO)) == []


def test_layers_checks_see_violations(tmp_path: Path, monkeypatch: object) -> None:
    """The checks flag a control module importing the daemon, and a two-module cycle."""
    import pytest

    assert isinstance(monkeypatch, pytest.MonkeyPatch)
    (tmp_path / "companion" / "control").mkdir(parents=True)
    bad = tmp_path / "companion" / "control" / "bad.py"
    bad.write_text("def f():\n    from companion.daemon import service\n", encoding="utf-8")
    a = tmp_path / "companion" / "control" / "a.py"
    b = tmp_path / "companion" / "control" / "b.py"
    a.write_text("import companion.control.b\n", encoding="utf-8")
    b.write_text("from companion.control.a import x\n", encoding="utf-8")
    monkeypatch.setattr(__import__(__name__, fromlist=["REPO"]), "REPO", tmp_path)
    assert layer_violations([bad]) == [
        "companion/control/bad.py:2: companion.control imports companion.daemon"
    ]
    assert import_cycles([a, b]) == [["companion.control.a", "companion.control.b"]]
