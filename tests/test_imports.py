"""The direction of the imports under ``backend/handtune`` (docs/design.md, "Architecture"):
no circle between modules, and none between the top-level units (``session`` with its
``session_*`` siblings, ``decoder``, ``evaluate``, ``live``, ``api``, ...), so that an import
"upward" — a lower unit reaching into one that imports it — fails here.

Every import counts, at module level and inside functions (a lazy import that closes a circle
still ties the two modules together), except those under ``if TYPE_CHECKING:``, which never
run. A package's ``__init__`` re-exports its modules; its own edges are not counted, and an
import of a name from a package counts as an import of the module that defines it when that
module is named, else of the package."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1] / "backend" / "handtune"


def _modules() -> dict[str, Path]:
    out = {}
    for path in ROOT.rglob("*.py"):
        parts = path.relative_to(ROOT.parent).with_suffix("").parts
        name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
        out[name] = path
    return out


def _type_only(tree: ast.Module) -> set[int]:
    """Line numbers of imports under ``if TYPE_CHECKING:``."""
    lines = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
            for inner in ast.walk(node):
                if isinstance(inner, ast.Import | ast.ImportFrom):
                    lines.add(inner.lineno)
    return lines


def import_graph() -> dict[str, set[str]]:
    """Module -> the modules of ``handtune`` it imports (see the module's docstring)."""
    modules = _modules()
    graph: dict[str, set[str]] = {name: set() for name in modules}
    for name, path in modules.items():
        if path.name == "__init__.py":
            continue
        tree = ast.parse(path.read_text())
        skip = _type_only(tree)
        package = name.rsplit(".", 1)[0]
        for node in ast.walk(tree):
            if not isinstance(node, ast.Import | ast.ImportFrom) or node.lineno in skip:
                continue
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            else:
                base = node.module or ""
                if node.level:
                    up = package.split(".")[: len(package.split(".")) - (node.level - 1)]
                    base = ".".join(up + ([base] if base else []))
                named = [f"{base}.{a.name}" for a in node.names if f"{base}.{a.name}" in modules]
                targets = named or [base]
            graph[name] |= {t for t in targets if t in modules and t != name}
    return graph


def circles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected groups of more than one node (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            group = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                group.append(w)
                if w == v:
                    break
            if len(group) > 1:
                found.append(sorted(group))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def unit(module: str) -> str:
    """The top-level unit of a module: ``handtune.live.loop`` -> ``live``; the session
    module and its ``session_*`` siblings are one unit."""
    parts = module.split(".")
    top = parts[1] if len(parts) > 1 else "handtune"
    return "session" if top.startswith("session") else top


def test_no_module_imports_itself_through_others():
    found = circles(import_graph())
    assert found == [], "import circles: " + "; ".join(" -> ".join(c) for c in found)


def test_the_units_import_one_way():
    units: dict[str, set[str]] = {}
    for module, targets in import_graph().items():
        units.setdefault(unit(module), set()).update(
            unit(t) for t in targets if unit(t) != unit(module))
    found = circles(units)
    assert found == [], "units importing each other: " + "; ".join(
        " <-> ".join(c) for c in found)


@pytest.mark.parametrize("source, expected", [
    ("from .b import x\n", [["handtune.pkg.a", "handtune.pkg.b"]]),
    ("from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from .b import x\n", []),
    ("def f():\n    from .b import x\n", [["handtune.pkg.a", "handtune.pkg.b"]]),
])
def test_a_circle_is_found(tmp_path, monkeypatch, source, expected):
    """The checks can fail: a circle through a module-level or a lazy import is found, a
    type-only import is not."""
    root = tmp_path / "handtune"
    (root / "pkg").mkdir(parents=True)
    for name, text in (("__init__", ""), ("pkg/__init__", ""), ("pkg/a", source),
                       ("pkg/b", "from . import a\nfrom .a import y\n")):
        (root / f"{name}.py").write_text(text)
    monkeypatch.setitem(globals(), "ROOT", root)
    assert circles(import_graph()) == expected
