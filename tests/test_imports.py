"""Imports run downward only (ARCHITECTURE: cli -> experiment / distributed -> evaluation ->
pipeline -> estimator -> ekf, graph, sources, sim -> the basics): no circle anywhere in the
package, evaluation imports nothing above it, GTSAM only under graph/, and the ROS and DDS
libraries only under ros/. Imports under ``if TYPE_CHECKING:`` are annotations, not run-time
edges, and are left out."""

from __future__ import annotations

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "graphloc"
ABOVE_EVALUATION = ("graphloc.experiment", "graphloc.distributed", "graphloc.cli")


def _modules() -> dict[str, Path]:
    out = {}
    for f in PACKAGE.rglob("*.py"):
        parts = f.relative_to(PACKAGE.parent).with_suffix("").parts
        out[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = f
    return out


def _type_checking_only(tree: ast.Module) -> set[int]:
    """ids of the import nodes inside ``if TYPE_CHECKING:`` blocks."""
    skip = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
            skip |= {id(n) for b in node.body for n in ast.walk(b)}
    return skip


def _imports(path: Path, modules: dict[str, Path]) -> set[str]:
    """Every module ``path`` imports at run time (top level or in a function); ``from pkg
    import submodule`` counts as the submodule."""
    tree = ast.parse(path.read_text())
    skip = _type_checking_only(tree)
    found: set[str] = set()
    for node in ast.walk(tree):
        if id(node) in skip:
            continue
        if isinstance(node, ast.Import):
            found |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            subs = {f"{node.module}.{a.name}" for a in node.names} & set(modules)
            found |= subs if len(subs) == len(node.names) else subs | {node.module}
    return found


def _ours(name: str, modules: dict[str, Path]) -> str | None:
    """The graphloc module ``name`` is (or is in), None for another package's."""
    while name and name not in modules:
        name = name.rpartition(".")[0]
    return name or None


def test_the_package_has_no_import_circle():
    modules = _modules()
    graph = {m: {o for i in _imports(f, modules) if (o := _ours(i, modules)) and o != m}
             for m, f in modules.items()}
    # A package's __init__ importing its own modules is how Python builds it, not an edge
    # back up; a module importing its package's __init__ is.
    done: set[str] = set()

    def walk(m: str, path: tuple[str, ...]) -> None:
        for n in graph[m]:
            if n in path and not all(p.startswith(n + ".") for p in path[path.index(n) + 1:]):
                raise AssertionError("import circle: " + " -> ".join((*path, n)))
            if n not in done and n not in path:
                walk(n, (*path, n))
        done.add(m)

    for m in sorted(modules):
        walk(m, (m,))


def test_evaluation_imports_nothing_above_it():
    modules = _modules()
    for m, f in modules.items():
        if m.startswith("graphloc.evaluation"):
            above = sorted(i for i in _imports(f, modules) if i.startswith(ABOVE_EVALUATION))
            assert not above, f"{m} imports {above}"


def test_gtsam_only_under_graph_and_ros_only_under_ros():
    modules = _modules()
    for m, f in modules.items():
        imported = {i.split(".")[0] for i in _imports(f, modules)}
        if not m.startswith("graphloc.graph"):
            assert "gtsam" not in imported, f"{m} imports gtsam"
        if not m.startswith("graphloc.ros"):
            assert not imported & {"rospy", "tf2_ros", "cyclonedds"}, f"{m} imports ROS"
