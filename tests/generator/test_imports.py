"""The generator package's imports: all at module top, and no circle between its modules."""

from __future__ import annotations

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[2] / "generator"
PROJECT = ("cdmp", "generator", "controller", "drivers", "library")


def _imports(path: Path) -> tuple[set[str], list[str]]:
    """(generator modules imported at module top, project imports found inside a body)."""
    tree = ast.parse(path.read_text())
    top, nested = set(), []
    top_nodes = set(map(id, tree.body))
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            names = [f"generator.{node.module}" if node.level else node.module or ""]
            if node.level and node.module is None:
                names = [f"generator.{a.name}" for a in node.names]
        elif isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        else:
            continue
        for name in names:
            if name.split(".")[0] not in PROJECT:
                continue
            if id(node) not in top_nodes:
                nested.append(f"{path.name}:{node.lineno} {name}")
            elif name.startswith("generator."):
                top.add(name)
    return top, nested


def _graph() -> tuple[dict[str, set[str]], list[str]]:
    graph, nested = {}, []
    for path in sorted(PACKAGE.glob("*.py")):
        name = "generator" if path.stem == "__init__" else f"generator.{path.stem}"
        top, inner = _imports(path)
        graph[name] = {m for m in top if m != name}
        nested += inner
    return graph, nested


def test_every_project_import_is_at_module_top():
    _, nested = _graph()
    assert nested == []


def test_no_import_circle_between_generator_modules():
    graph, _ = _graph()
    assert graph["generator.serialize"].isdisjoint({"generator.primitive", "generator.learning"})
    done: set[str] = set()

    def visit(node: str, path: tuple[str, ...]) -> None:
        assert node not in path, f"import circle: {' -> '.join((*path, node))}"
        if node in done:
            return
        for dep in sorted(graph.get(node, ())):
            if dep != "generator":  # the package's __init__ re-exports; modules never use it
                visit(dep, (*path, node))
        done.add(node)

    for module in graph:
        visit(module, ())
    assert "generator" not in set().union(*(graph[m] for m in graph if m != "generator"))
