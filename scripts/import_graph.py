"""The imports between the modules of ``backend/handtune``, and the diagram of
docs/design.md ("Architecture") drawn from them.

    python scripts/import_graph.py           # print the diagram
    python scripts/import_graph.py --write   # put it into docs/design.md

Every import counts, at module level and inside functions (a lazy import that closes a circle
still ties the two modules together), except those under ``if TYPE_CHECKING:``, which never
run. A package's ``__init__`` re-exports its modules; its own edges are not counted, and an
import of a name from a package counts as an import of the module that defines it when that
module is named, else of the package. ``tests/test_imports.py`` fails on a circle and on a
stale diagram."""

from __future__ import annotations

import ast
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
ROOT = REPO / "backend" / "handtune"
DESIGN = REPO / "docs" / "design.md"
LEFT_OUT = {"errors", "handtune"}  # the one application exception, which most units raise
FRONTEND = '  frontend["frontend/ (page)"] ==>|HTTP, WebSocket, /viewer/| api'


def _modules(root: Path) -> dict[str, Path]:
    out = {}
    for path in root.rglob("*.py"):
        parts = path.relative_to(root.parent).with_suffix("").parts
        name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
        out[name] = path
    return out


def _imports(tree: ast.Module) -> list[tuple[ast.Import | ast.ImportFrom, bool]]:
    """(import, inside a function) for every import not under ``if TYPE_CHECKING:``."""
    found: list[tuple[ast.Import | ast.ImportFrom, bool]] = []

    def visit(node: ast.AST, lazy: bool) -> None:
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
            for inner in node.orelse:
                visit(inner, lazy)
            return
        if isinstance(node, ast.Import | ast.ImportFrom):
            found.append((node, lazy))
        inner_lazy = lazy or isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef)
        for child in ast.iter_child_nodes(node):
            visit(child, inner_lazy)

    visit(tree, False)
    return found


def import_edges(root: Path = ROOT) -> dict[str, dict[str, bool]]:
    """Module -> {imported module of ``handtune``: True if only ever imported lazily}."""
    modules = _modules(root)
    edges: dict[str, dict[str, bool]] = {name: {} for name in modules}
    for name, path in modules.items():
        if path.name == "__init__.py":
            continue
        package = name.rsplit(".", 1)[0]
        for node, lazy in _imports(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            else:
                base = node.module or ""
                if node.level:
                    up = package.split(".")[: len(package.split(".")) - (node.level - 1)]
                    base = ".".join(up + ([base] if base else []))
                named = [f"{base}.{a.name}" for a in node.names if f"{base}.{a.name}" in modules]
                targets = named or [base]
            for t in targets:
                if t in modules and t != name:
                    edges[name][t] = edges[name].get(t, True) and lazy
    return edges


def import_graph(root: Path = ROOT) -> dict[str, set[str]]:
    """Module -> the modules of ``handtune`` it imports."""
    return {name: set(targets) for name, targets in import_edges(root).items()}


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
        for w in sorted(graph.get(v, ())):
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
    """The top-level unit of a module: ``handtune.live.loop`` -> ``live``."""
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else "handtune"


def unit_edges(root: Path = ROOT) -> dict[str, dict[str, bool]]:
    """Unit -> {imported unit: True if only ever imported lazily}."""
    out: dict[str, dict[str, bool]] = {}
    for module, targets in import_edges(root).items():
        a = out.setdefault(unit(module), {})
        for target, lazy in targets.items():
            b = unit(target)
            if b != unit(module):
                a[b] = a.get(b, True) and lazy
    return out


def mermaid(root: Path = ROOT) -> str:
    """The units and their imports as a mermaid graph, highest unit first: solid at module
    level, dashed when only inside functions."""
    edges = {u: {v: lazy for v, lazy in t.items() if v not in LEFT_OUT}
             for u, t in unit_edges(root).items() if u not in LEFT_OUT}
    height: dict[str, int] = {}

    def level(u: str) -> int:
        if u not in height:
            height[u] = 1 + max((level(v) for v in edges.get(u, {})), default=-1)
        return height[u]

    lines = ["graph TD", FRONTEND]
    for u in sorted(edges, key=lambda u: (-level(u), u)):
        for lazy, arrow in ((False, "-->"), (True, "-.->")):
            targets = sorted((v for v, only_lazy in edges[u].items() if only_lazy == lazy),
                             key=lambda v: (-level(v), v))
            if targets:
                lines.append(f"  {u} {arrow} {' & '.join(targets)}")
    return "\n".join(lines)


def with_diagram(text: str, diagram: str) -> str:
    """docs/design.md's text with the Architecture diagram replaced by ``diagram``."""
    start = text.index("```mermaid\n", text.index("## Architecture")) + len("```mermaid\n")
    end = text.index("\n```", start)
    return text[:start] + diagram + text[end:]


if __name__ == "__main__":
    if sys.argv[1:] == ["--write"]:
        DESIGN.write_text(with_diagram(DESIGN.read_text(), mermaid()))
    else:
        print(mermaid())
