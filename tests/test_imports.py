"""The direction of the imports under ``backend/handtune`` (docs/design.md, "Architecture"):
no circle between modules, and none between the top-level units (``session``, ``decoder``,
``evaluate``, ``signals``, ``live``, ``api``, ...), so that an import "upward" — a lower unit
reaching into one that imports it — fails here; and the diagram of docs/design.md is the one
the imports draw (``scripts/import_graph.py``, which also says what counts as an import)."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

_SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "import_graph.py"
_spec = importlib.util.spec_from_file_location("import_graph", _SCRIPT)
graphs = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(graphs)
circles, import_graph, unit = graphs.circles, graphs.import_graph, graphs.unit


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
    assert circles(import_graph(root)) == expected


def test_the_design_diagram_is_the_one_the_imports_draw():
    text = graphs.DESIGN.read_text()
    assert graphs.with_diagram(text, graphs.mermaid()) == text, (
        "docs/design.md's Architecture diagram is stale: run python scripts/import_graph.py --write")


def test_a_new_import_shows_in_the_diagram(tmp_path):
    """The diagram can fail: a unit importing another at module level draws a solid arrow,
    only inside a function a dashed one."""
    root = tmp_path / "handtune"
    (root / "low").mkdir(parents=True)
    (root / "__init__.py").write_text("")
    (root / "low" / "__init__.py").write_text("")
    (root / "low" / "a.py").write_text("")
    (root / "high.py").write_text("from .low import a\n")
    (root / "side.py").write_text("def f():\n    from .low.a import x\n")
    drawn = graphs.mermaid(root).splitlines()
    assert "  high --> low" in drawn and "  side -.-> low" in drawn
