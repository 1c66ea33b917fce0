"""Import layers: sitl/ and mission/ use only companion.wire and companion.errors of the
companion package, and companion.wire itself stands on nothing above it."""

from __future__ import annotations

import ast
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
BOTTOM = ("companion.wire", "companion.errors")


def _companion_imports(root: Path) -> list[tuple[str, int, str]]:
    """``(file, line, module)`` of every import of a ``companion`` module under ``root``,
    including imports inside functions."""
    found: list[tuple[str, int, str]] = []
    for path in sorted(root.rglob("*.py")):
        tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                names = [node.module]
            elif isinstance(node, ast.Import):
                names = [alias.name for alias in node.names]
            else:
                continue
            rel = str(path.relative_to(root))
            found += [(rel, node.lineno, n) for n in names if n.split(".")[0] == "companion"]
    return found


def _outside_bottom(imports: list[tuple[str, int, str]]) -> list[tuple[str, int, str]]:
    return [i for i in imports if not any(i[2] == b or i[2].startswith(b + ".") for b in BOTTOM)]


def test_wire_layers_sitl_and_mission_import_only_the_bottom_layer() -> None:
    """No module of sitl/ or mission/ imports companion.daemon, companion.control, ..."""
    imports = _companion_imports(REPO / "sitl") + _companion_imports(REPO / "mission")
    assert imports, "the scan found no companion import at all"
    assert _outside_bottom(imports) == []


def test_wire_layers_wire_depends_on_nothing_above_it() -> None:
    """companion.wire imports only itself and companion.errors from the companion package."""
    imports = _companion_imports(REPO / "companion" / "wire")
    assert _outside_bottom(imports) == []


def test_wire_layers_scan_sees_a_violation(tmp_path: Path) -> None:
    """The scan flags an import of the daemon, also one made inside a function."""
    (tmp_path / "bad.py").write_text(
        "from companion.wire import Pose\n"
        "import companion.errors\n"
        "def f():\n"
        "    from companion.daemon import auth\n"
        "    return auth\n",
        encoding="utf-8",
    )
    bad = _outside_bottom(_companion_imports(tmp_path))
    assert bad == [("bad.py", 4, "companion.daemon")]
