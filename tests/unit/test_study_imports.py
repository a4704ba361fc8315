"""corobot.sim.study imports without cycles, counting the imports inside functions too.

A lazy (function-level) import hides a cycle from Python -- the module is
complete by the time the function runs -- but not from a reader: calibrate ->
plots -> claims -> calibrate was one. So the graph here is read from the
source with ``ast`` (module level, inside functions, under TYPE_CHECKING
alike) and must be acyclic; the statistics and figure-style modules must be
leaves. The checker itself is tested on a planted cycle (a module-level import
one way, a lazy one back; and the same with relative imports).
"""

from __future__ import annotations

import ast
from pathlib import Path

import corobot.sim.study

PACKAGE = "corobot.sim.study"
LEAVES = ("corobot.sim.study.stats", "corobot.sim.study.figure_style")


def import_graph(folder: Path, package: str) -> dict[str, set[str]]:
    """{module: the package's modules it imports anywhere in its source} for every ``*.py`` in ``folder``.

    ``folder`` is the package ``package`` (flat: no subpackages). Importing the package itself
    (its ``__init__``, already run by then) is not an edge; what ``__init__`` imports is.
    """
    modules = {package if p.stem == "__init__" else f"{package}.{p.stem}": p for p in sorted(folder.glob("*.py"))}
    graph = {}
    for name, path in modules.items():
        found: set[str] = set()
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                if node.level:  # relative to this folder's package, one level up per extra dot
                    parts = package.split(".")
                    base = ".".join(parts[: len(parts) - (node.level - 1)] + ([node.module] if node.module else []))
                else:
                    base = node.module or ""
                # `from pkg import mod` imports the submodule, `from pkg.mod import name` the module
                targets = [f"{base}.{a.name}" for a in node.names]
            else:
                continue
            for t in targets:
                while t and t not in modules:  # `pkg.mod.attr` -> `pkg.mod`
                    t = t.rpartition(".")[0]
                if t and t not in (name, package):
                    found.add(t)
        graph[name] = found
    return graph


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One cycle as a path [a, b, ..., a], or None when the graph is acyclic (depth-first, three colours)."""
    state: dict[str, int] = {}  # 1: on the current path, 2: done
    path: list[str] = []

    def visit(n: str) -> list[str] | None:
        state[n] = 1
        path.append(n)
        for m in sorted(graph.get(n, ())):
            if state.get(m) == 1:
                return path[path.index(m) :] + [m]
            if m not in state:
                found = visit(m)
                if found:
                    return found
        path.pop()
        state[n] = 2
        return None

    for n in sorted(graph):
        if n not in state:
            found = visit(n)
            if found:
                return found
    return None


def study_graph() -> dict[str, set[str]]:
    return import_graph(Path(corobot.sim.study.__file__).parent, PACKAGE)


def test_the_study_package_has_no_import_cycle():
    cycle = find_cycle(study_graph())
    assert cycle is None, "import cycle: " + " -> ".join(cycle or [])


def test_statistics_and_figure_style_are_leaves():
    graph = study_graph()
    for leaf in LEAVES:
        assert graph[leaf] == set(), f"{leaf} imports {sorted(graph[leaf])}"


def test_the_graph_sees_module_level_and_lazy_imports():
    graph = study_graph()
    assert "corobot.sim.study.claims" in graph["corobot.sim.study.report"]  # module level
    assert "corobot.sim.study.stats" in graph["corobot.sim.study.summary"]  # `from ... import X as X`
    assert "corobot.sim.study.rollout" in graph["corobot.sim.study.summary"]  # inside low_bandwidth_period
    assert "corobot.sim.study.report" in graph["corobot.sim.study.plot_cli"]  # inside plot_and_report
    assert "corobot.sim.study.calibrate" in graph["corobot.sim.study.calibrate_cli"]


def _package(tmp_path: Path, files: dict[str, str]) -> dict[str, set[str]]:
    for name, text in files.items():
        (tmp_path / name).write_text(text)
    return import_graph(tmp_path, "pkg")


def test_a_planted_lazy_cycle_is_found(tmp_path):
    graph = _package(
        tmp_path,
        {
            "__init__.py": "",
            "a.py": "from pkg import b\n",
            "b.py": "def f():\n    from pkg.a import x\n    return x\n",
            "c.py": "import pkg.a\n",
        },
    )
    assert graph == {"pkg": set(), "pkg.a": {"pkg.b"}, "pkg.b": {"pkg.a"}, "pkg.c": {"pkg.a"}}
    assert find_cycle(graph) == ["pkg.a", "pkg.b", "pkg.a"]


def test_a_planted_relative_and_type_checking_cycle_is_found(tmp_path):
    graph = _package(
        tmp_path,
        {
            "__init__.py": "",
            "a.py": "from . import b\n",
            "b.py": "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from .c import y\n",
            "c.py": "def g():\n    from .a import z\n",
        },
    )
    assert find_cycle(graph) == ["pkg.a", "pkg.b", "pkg.c", "pkg.a"]


def test_an_acyclic_package_passes(tmp_path):
    graph = _package(
        tmp_path,
        {
            "__init__.py": "",
            "a.py": "from pkg import b\nimport json\n",
            "b.py": "from pkg.c import y\n",
            "c.py": "import numpy as np\n",
        },
    )
    assert find_cycle(graph) is None and graph["pkg.c"] == set()
