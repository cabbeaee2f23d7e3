"""Imports run one way (DESIGN.md, "The layout"): no cycle among the modules of the three
packages, no private name taken across a package boundary, and the packages depend on each
other in one direction only (``lexi_tabular`` <- ``lexi_deep`` <- ``proofs_check``).

The import graph is read from the source with ``ast`` (every ``import`` statement, at
module level or inside a function: a cycle hidden in a function is still a cycle), so the
test sees what the code says, not what happened to be imported first.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("lexi_tabular", "lexi_deep", "proofs_check")
#: Which packages each package may import (its own modules always).
ALLOWED = {
    "lexi_tabular": set(),
    "lexi_deep": {"lexi_tabular"},
    "proofs_check": {"lexi_tabular", "lexi_deep"},
}
#: Third-party modules a package must not import (lexi_tabular is torch-free).
FORBIDDEN_EXTERNAL = {"lexi_tabular": {"torch"}}


def module_name(path: Path, root: Path) -> str:
    parts = list(path.relative_to(root).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def read_sources(root: Path, packages=PACKAGES) -> dict[str, tuple[str, bool]]:
    """``{module: (source, is_package)}`` for every module of ``packages`` below ``root``,
    test modules (``test_*.py``, ``conftest.py``) left out: they are not library code."""
    out = {}
    for pkg in packages:
        for path in sorted((root / pkg).rglob("*.py")):
            if path.name.startswith("test_") or path.name == "conftest.py":
                continue
            out[module_name(path, root)] = (path.read_text(), path.name == "__init__.py")
    return out


def _resolve(module: str, is_package: bool, node: ast.ImportFrom) -> str:
    if node.level == 0:
        return node.module or ""
    base = module.split(".")
    if not is_package:
        base = base[:-1]
    base = base[: len(base) - (node.level - 1)]
    return ".".join(base + ([node.module] if node.module else []))


def import_edges(sources: dict[str, tuple[str, bool]]):
    """``(edges, private)``: ``edges[m]`` the set of modules ``m`` imports (only modules of
    ``sources``, or their external top-level names), and ``private`` the list of
    ``(importer, module, name)`` where a private name is taken across packages."""
    known = set(sources)
    edges: dict[str, set[str]] = {m: set() for m in sources}
    private: list[tuple[str, str, str]] = []
    for mod, (src, is_pkg) in sources.items():
        for node in ast.walk(ast.parse(src)):
            targets: list[tuple[str, str | None]] = []
            if isinstance(node, ast.Import):
                targets = [(alias.name, None) for alias in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = _resolve(mod, is_pkg, node)
                for alias in node.names:
                    sub = f"{base}.{alias.name}"
                    targets.append((sub, None) if sub in known else (base, alias.name))
            for target, name in targets:
                # the longest known module that the target names
                parts = target.split(".")
                while parts and ".".join(parts) not in known:
                    parts.pop()
                dest = ".".join(parts) if parts else target.split(".")[0]
                if dest != mod:
                    edges[mod].add(dest)
                if (
                    name is not None
                    and name.startswith("_")
                    and not name.startswith("__")
                    and dest.split(".")[0] in PACKAGES
                    and dest.split(".")[0] != mod.split(".")[0]
                ):
                    private.append((mod, dest, name))
    return edges, private


def cycles(edges: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components with more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []
    counter = [0]

    def visit(v: str) -> None:
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in edges.get(v, ()):
            if w not in edges:
                continue
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(edges):
        if v not in index:
            visit(v)
    return out


def direction_violations(edges: dict[str, set[str]]) -> list[tuple[str, str]]:
    bad = []
    for mod, targets in edges.items():
        pkg = mod.split(".")[0]
        for t in targets:
            top = t.split(".")[0]
            if top in PACKAGES and top != pkg and top not in ALLOWED[pkg]:
                bad.append((mod, t))
            if top in FORBIDDEN_EXTERNAL.get(pkg, ()):
                bad.append((mod, t))
    return sorted(bad)


@pytest.fixture(scope="module")
def graph():
    return import_edges(read_sources(ROOT))


def test_no_import_cycle(graph):
    edges, _ = graph
    assert cycles(edges) == []


def test_no_private_name_across_packages(graph):
    _, private = graph
    assert private == []


def test_packages_depend_one_way(graph):
    edges, _ = graph
    assert direction_violations(edges) == []


def test_the_graph_is_read_whole(graph):
    """The walk finds the modules and edges it should (guards against an empty graph)."""
    edges, _ = graph
    assert "lexi_tabular.solvers.lexicographic" in edges
    assert "lexi_tabular.solvers.program" in edges["lexi_tabular.solvers.lexicographic"]
    assert "lexi_tabular.solvers.base" in edges["lexi_tabular.solvers.program"]
    assert any(t.startswith("lexi_tabular") for t in edges["lexi_deep"]) or any(
        t.startswith("lexi_tabular")
        for m, ts in edges.items()
        if m.startswith("lexi_deep")
        for t in ts
    )


# ------------------------------------------------------------------ negative controls
def _tree(tmp_path: Path, files: dict[str, str]) -> dict[str, tuple[str, bool]]:
    for rel, src in files.items():
        p = tmp_path / rel
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(src)
    return read_sources(tmp_path)


def test_control_a_cycle_through_a_function_level_import_is_found(tmp_path):
    src = _tree(
        tmp_path,
        {
            "lexi_tabular/__init__.py": "",
            "lexi_tabular/a.py": "from .b import g\n",
            "lexi_tabular/b.py": "def g():\n    from .a import f\n",
            "lexi_deep/__init__.py": "",
            "proofs_check/__init__.py": "",
        },
    )
    edges, _ = import_edges(src)
    assert cycles(edges) == [["lexi_tabular.a", "lexi_tabular.b"]]


def test_control_a_private_import_across_packages_is_found(tmp_path):
    src = _tree(
        tmp_path,
        {
            "lexi_tabular/__init__.py": "",
            "lexi_tabular/solvers.py": "def _check(): ...\n",
            "lexi_deep/__init__.py": "",
            "lexi_deep/x.py": "from lexi_tabular.solvers import _check\n",
            "proofs_check/__init__.py": "",
            "proofs_check/y.py": "from lexi_deep.x import __doc__\n",
        },
    )
    _, private = import_edges(src)
    assert private == [("lexi_deep.x", "lexi_tabular.solvers", "_check")]


def test_control_a_reverse_dependency_and_torch_are_found(tmp_path):
    src = _tree(
        tmp_path,
        {
            "lexi_tabular/__init__.py": "import torch\n",
            "lexi_tabular/m.py": "from lexi_deep import config\n",
            "lexi_deep/__init__.py": "",
            "lexi_deep/config.py": "",
            "proofs_check/__init__.py": "",
        },
    )
    edges, _ = import_edges(src)
    assert direction_violations(edges) == [
        ("lexi_tabular", "torch"),
        ("lexi_tabular.m", "lexi_deep.config"),
    ]
