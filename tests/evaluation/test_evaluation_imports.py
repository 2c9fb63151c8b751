"""Imports run downward only: no circle inside graphloc.evaluation, and evaluation imports
nothing above it (the experiment, the batch, the CLI)."""

from __future__ import annotations

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[2] / "graphloc"
ABOVE = ("graphloc.experiment", "graphloc.distributed", "graphloc.cli")


def _modules() -> dict[str, Path]:
    out = {}
    for f in PACKAGE.rglob("*.py"):
        parts = f.relative_to(PACKAGE.parent).with_suffix("").parts
        out[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = f
    return out


def _imports(path: Path, modules: dict[str, Path]) -> set[str]:
    """The graphloc modules ``path`` imports, at the top or in a function; ``from pkg import
    submodule`` counts as the submodule."""
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            found |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            subs = {f"{node.module}.{a.name}" for a in node.names} & set(modules)
            found |= subs if len(subs) == len(node.names) else subs | {node.module}
    return {m for m in found if m.startswith("graphloc")}


def test_evaluation_has_no_import_circle_and_imports_nothing_above_it():
    modules = _modules()
    ours = {m for m in modules if m.startswith("graphloc.evaluation.")}
    graph = {m: _imports(modules[m], modules) & ours for m in ours}
    for m in ours:
        above = [i for i in _imports(modules[m], modules) if i.startswith(ABOVE)]
        assert not above, f"{m} imports {above}"

    def walk(m: str, path: tuple[str, ...]) -> None:
        for n in graph[m]:
            assert n not in path, " -> ".join((*path, n))
            walk(n, (*path, n))

    for m in ours:
        walk(m, (m,))
