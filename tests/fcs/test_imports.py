"""The import graph of fcs/: no cycle, and the control code needs nothing of the MAVLink adapter but its outbox
and records.

The graph is read from the sources (module-level imports; imports inside functions and ``if TYPE_CHECKING:`` blocks
are lazy by intent and left out). ``from package import name`` is an edge to the submodule ``package.name`` when
there is one, else to the package itself; a package's parents are not counted (Python runs them first, whatever
imports what).
"""

from __future__ import annotations

import ast
from pathlib import Path

from tests.paths import REPO

FCS = REPO / "fcs"


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(REPO).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _modules() -> dict[str, Path]:
    return {_module_name(path): path for path in sorted(FCS.rglob("*.py"))}


def _is_type_checking(node: ast.If) -> bool:
    test = node.test
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING")


def _top_level_imports(tree: ast.Module) -> list[ast.Import | ast.ImportFrom]:
    """Imports run when the module is: its body's, and those of its try / if blocks (not TYPE_CHECKING's)."""
    out: list[ast.Import | ast.ImportFrom] = []
    pending: list[ast.stmt] = list(tree.body)
    while pending:
        node = pending.pop(0)
        if isinstance(node, (ast.Import, ast.ImportFrom)):
            out.append(node)
        elif isinstance(node, ast.If) and not _is_type_checking(node):
            pending.extend(node.body + node.orelse)
        elif isinstance(node, ast.Try):
            pending.extend(node.body + node.orelse + node.finalbody + [s for h in node.handlers for s in h.body])
    return out


def import_graph() -> dict[str, set[str]]:
    """fcs module -> the fcs modules it imports when it is imported."""
    modules = _modules()
    graph: dict[str, set[str]] = {name: set() for name in modules}
    for name, path in modules.items():
        package = name if path.name == "__init__.py" else name.rpartition(".")[0]
        for node in _top_level_imports(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                targets = [alias.name for alias in node.names]
            else:
                base = node.module or ""
                if node.level:
                    anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
                    base = ".".join(anchor + ([base] if base else []))
                targets = [f"{base}.{alias.name}" if f"{base}.{alias.name}" in modules else base
                           for alias in node.names]
            graph[name].update(t for t in targets if t in modules and t != name)
    return graph


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One cycle of ``graph`` as [a, b, ..., a], or None (depth-first search, three colours)."""
    colour = dict.fromkeys(graph, 0)  # 0 new, 1 on the current path, 2 done
    path: list[str] = []

    def visit(node: str) -> list[str] | None:
        colour[node] = 1
        path.append(node)
        for nxt in sorted(graph[node]):
            if colour[nxt] == 1:
                return path[path.index(nxt):] + [nxt]
            if colour[nxt] == 0 and (cycle := visit(nxt)) is not None:
                return cycle
        path.pop()
        colour[node] = 2
        return None

    for start in sorted(graph):
        if colour[start] == 0 and (cycle := visit(start)) is not None:
            return cycle
    return None


def test_the_cycle_finder_finds_a_cycle_and_passes_a_tree() -> None:
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": set()}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b", "c"}, "b": {"c"}, "c": set()}) is None


def test_fcs_has_no_import_cycle() -> None:
    graph = import_graph()
    assert len(graph) >= 40 and "fcs.mavlink.link" in graph["fcs.mavlink.runtime"]  # the graph was read
    assert find_cycle(graph) is None


def test_the_control_code_imports_of_the_mavlink_adapter_only_its_outbox_and_records() -> None:
    """The step's stages may write to the outbox and make the step's record (fcs.mavlink.outbox, .telemetry), never
    use the adapter's links, decoding, commander or parameters."""
    graph = import_graph()
    control = [name for name in graph if name == "fcs.control_step" or name.startswith(("fcs.step", "fcs.control",
                                                                                          "fcs.allocation"))]
    allowed = {"fcs.mavlink.outbox", "fcs.mavlink.telemetry"}
    assert len(control) >= 20
    assert {name: sorted(t for t in graph[name] if t.startswith("fcs.mavlink") and t not in allowed)
            for name in control if any(t.startswith("fcs.mavlink") and t not in allowed for t in graph[name])} == {}
