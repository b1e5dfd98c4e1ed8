"""The repository's import graph, from the source (ast, nothing imported): its facts and its cycles.

A node is a subpackage of `rig` (`rig.agent`, `rig.experiment`, ...), one of `rig`'s own modules
(`rig.config`, `rig.bus`, ...), or a top-level package (`processes`, `firmware_protocol`). An edge is any
import of one node from another, at module top or inside a function alike (a lazy import still ties the
two together). tests/test_import_graph.py holds the graph to no cycles.

    .venv/bin/python bench/import_graph.py [--root ANOTHER_CHECKOUT]

prints the number of modules and source lines, the largest module, and every package-level cycle.
"""

from __future__ import annotations

import argparse
import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("rig", "processes", "firmware_protocol")


def modules(root: Path = ROOT) -> dict[str, Path]:
    """Dotted module name -> file, for every module of the project's packages."""
    found = {}
    for package in PACKAGES:
        for path in sorted((root / package).rglob("*.py")):
            parts = path.relative_to(root).with_suffix("").parts
            if parts[-1] == "__init__":
                parts = parts[:-1]
            found[".".join(parts)] = path
    return found


def imported_names(name: str, path: Path) -> set[str]:
    """The dotted names `name` imports (relative imports resolved), whatever is done with them."""
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    names = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join(anchor + ([base] if base else []))
            names.add(base)
            names.update(f"{base}.{alias.name}" for alias in node.names)  # `from pkg import module`
    return names


def node_of(module: str) -> str | None:
    """The graph node a module belongs to; None for anything outside the project."""
    parts = module.split(".")
    if parts[0] not in PACKAGES:
        return None
    if parts[0] == "rig" and len(parts) > 1:
        return ".".join(parts[:2])
    return parts[0]


def package_graph(root: Path = ROOT) -> dict[str, set[str]]:
    """Node -> the nodes it imports (itself left out)."""
    found = modules(root)
    graph: dict[str, set[str]] = {node_of(m): set() for m in found}
    for name, path in found.items():
        here = node_of(name)
        for target in imported_names(name, path):
            while target and target not in found:  # `from rig.x import Name`: the module is rig.x
                target = target.rpartition(".")[0]
            there = node_of(target) if target else None
            if there is not None and there != here:
                graph[here].add(there)
    return graph


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components with more than one node (Tarjan), each sorted: every group of
    nodes that import each other, directly or round a loop."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

    def visit(node: str) -> None:
        index[node] = low[node] = len(index)
        stack.append(node)
        on_stack.add(node)
        for other in sorted(graph.get(node, ())):
            if other not in index:
                visit(other)
                low[node] = min(low[node], low[other])
            elif other in on_stack:
                low[node] = min(low[node], index[other])
        if low[node] == index[node]:
            component = []
            while True:
                member = stack.pop()
                on_stack.discard(member)
                component.append(member)
                if member == node:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for node in sorted(graph):
        if node not in index:
            visit(node)
    return sorted(found)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--root", type=Path, default=ROOT, help="the checkout to read (default: this one)")
    root = parser.parse_args(argv).root
    found = modules(root)
    lines = {name: len(path.read_text().splitlines()) for name, path in found.items()}
    largest = max(lines, key=lines.get)
    graph = package_graph(root)
    loops = cycles(graph)
    print(
        f"modules: {len(found)}  source lines: {sum(lines.values())}  nodes: {len(graph)}  "
        f"edges: {sum(len(v) for v in graph.values())}"
    )
    print(f"largest module: {largest} ({lines[largest]} lines)")
    print(f"package-level cycles: {len(loops)}")
    for loop in loops:
        inside = [f"{a} -> {b}" for a in loop for b in sorted(graph[a]) if b in loop]
        print(f"  {' <-> '.join(loop)}: {', '.join(inside)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
