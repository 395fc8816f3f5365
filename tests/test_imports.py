"""No import cycles in the package: every `import` / `from ... import` statement of every
module (top level, in functions, under TYPE_CHECKING alike) is an edge of one graph.

A function-level import hides a cycle from Python, not from the design: the two
modules still cannot be understood (or moved) one without the other. Importing
`a.b.c` also runs the packages `a` and `a.b`, so those are edges too, unless they
enclose the importing module (a package importing its own submodules is no cycle).
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PACKAGES = {"lasp": REPO / "lasp", "lasp.shared": REPO / "shared",
            "lasp.services": REPO / "services"}  # as pyproject's package-dir maps them


def package_modules() -> dict[str, Path]:
    """Dotted module name -> source file, for every module of the installed package."""
    mods: dict[str, Path] = {}
    for pkg, root in PACKAGES.items():
        for path in sorted(root.rglob("*.py")):
            parts = list(path.relative_to(root).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts.pop()
            mods[".".join([pkg, *parts])] = path
    return mods


def _ancestors(name: str) -> list[str]:
    parts = name.split(".")
    return [".".join(parts[:i]) for i in range(1, len(parts))]


def _loaded(node: ast.Import | ast.ImportFrom, module: str, is_package: bool,
            mods: dict[str, Path]) -> set[str]:
    """The package modules an import statement runs, enclosing packages included."""
    if isinstance(node, ast.Import):
        names = [a.name for a in node.names]
    else:
        if node.level:
            base = module if is_package else module.rpartition(".")[0]
            for _ in range(node.level - 1):
                base = base.rpartition(".")[0]
            target = f"{base}.{node.module}" if node.module else base
        else:
            target = node.module or ""
        # `from x import y`: the submodule x.y if there is one, else a name in x
        names = [f"{target}.{a.name}" if f"{target}.{a.name}" in mods else target
                 for a in node.names]
    out: set[str] = set()
    for name in names:
        while name and name not in mods:  # an outside module, or a name in a module
            name = name.rpartition(".")[0]
        if name:
            out.add(name)
            out.update(a for a in _ancestors(name) if a in mods)
    return out


def import_graph(mods: dict[str, Path]) -> dict[str, set[str]]:
    """module -> the package modules its import statements run."""
    graph: dict[str, set[str]] = {}
    for name, path in mods.items():
        is_package = path.name == "__init__.py"
        deps: set[str] = set()
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import | ast.ImportFrom):
                deps |= _loaded(node, name, is_package, mods)
        # the packages enclosing a module are running already when it imports anything
        graph[name] = deps - {name, *_ancestors(name)}
    return graph


def find_cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """One cycle (a -> b -> ... -> a) per strongly connected component that has one."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    components: list[set[str]] = []

    def visit(v: str) -> None:  # Tarjan; the package is small enough to recurse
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
            comp = set()
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.add(w)
                if w == v:
                    break
            if len(comp) > 1:
                components.append(comp)

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return [_cycle_in(graph, comp) for comp in components]


def _cycle_in(graph: dict[str, set[str]], comp: set[str]) -> list[str]:
    """A shortest cycle through the component's first module (breadth-first)."""
    start = min(comp)
    parent: dict[str, str] = {}
    frontier = [start]
    while frontier:
        nxt = []
        for v in frontier:
            for w in sorted(graph[v] & comp):
                if w == start:
                    path = [v]
                    while path[-1] != start:
                        path.append(parent[path[-1]])
                    return [*reversed(path), start]
                if w not in parent:
                    parent[w] = v
                    nxt.append(w)
        frontier = nxt
    raise AssertionError(f"no cycle in component {sorted(comp)}")


def test_the_package_has_no_import_cycle() -> None:
    graph = import_graph(package_modules())
    assert "lasp.shared.model.detector" in graph and "lasp.services.detector" in graph
    cycles = find_cycles(graph)
    assert not cycles, "import cycles:\n" + "\n".join(" -> ".join(c) for c in cycles)


def test_the_cycle_finder_finds_a_hidden_function_level_cycle(tmp_path: Path) -> None:
    pkg = tmp_path / "p"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("from .a import f\n")
    (pkg / "a.py").write_text("def f():\n    from .b import g\n    return g\n")
    (pkg / "b.py").write_text("from . import c\ng = 1\n")
    (pkg / "c.py").write_text("from .a import f\n")
    (pkg / "d.py").write_text("import p.c\n")
    (tmp_path / "q.py").write_text("from p.c import f\n")
    mods = {"p": pkg / "__init__.py", **{f"p.{m}": pkg / f"{m}.py" for m in "abcd"},
            "q": tmp_path / "q.py"}
    graph = import_graph(mods)
    assert graph["p"] == {"p.a"} and graph["p.d"] == {"p.c"}  # p is running already
    assert graph["q"] == {"p", "p.c"}  # importing p.c runs p first
    assert find_cycles(graph) == [["p.a", "p.b", "p.c", "p.a"]]
    (pkg / "c.py").write_text("g = 2\n")
    assert find_cycles(import_graph(mods)) == []


@pytest.mark.parametrize("module", ["lasp.shared.detectors.registry",
                                    "lasp.shared.detectors.base"])
def test_the_detector_registry_imports_no_plugin(module: str) -> None:
    import subprocess
    import sys

    code = (f"import sys, {module}; "
            "bad = [m for m in ('torch', 'lasp.shared.detectors.lasp', "
            "'lasp.shared.detectors.replay') if m in sys.modules]; print(bad)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True)
    assert out.stdout.strip() == "[]"


def test_the_network_imports_nothing_of_its_training() -> None:
    """shared/model/ is the network; the losses, matching, denoising targets and the
    recipe live in shared/training/, which imports the model and never the reverse."""
    graph = import_graph(package_modules())
    model = [m for m in graph if m == "lasp.shared.model" or m.startswith("lasp.shared.model.")]
    assert "lasp.shared.model.detector" in model
    back = {m: sorted(d for d in graph[m] if d.startswith("lasp.shared.training"))
            for m in model}
    assert not any(back.values()), {m: d for m, d in back.items() if d}


# lasp/'s packages by job, lowest first: each may import the ones before it, never one
# after it (the commands, the client and the viewer sit on top of them all).
LAYERS = ["lasp.launch", "lasp.engines", "lasp.experiment", "lasp.results"]
SIDE_BY_SIDE = {("lasp.engines", "lasp.experiment")}  # neither imports the other


def _package_of(module: str) -> str | None:
    return next((p for p in LAYERS if module == p or module.startswith(p + ".")), None)


def layer_violations(graph: dict[str, set[str]]) -> list[str]:
    """`a -> b` for every import of a lasp/ package by one below it (or beside it)."""
    rank = {p: i for i, p in enumerate(LAYERS)}
    out = []
    for mod, deps in sorted(graph.items()):
        here = _package_of(mod)
        if here is None:
            continue
        for dep in sorted(deps):
            there = _package_of(dep)
            on_top = dep.startswith(("lasp.commands", "lasp.cli", "lasp.client", "lasp.view"))
            beside = (here, there) in SIDE_BY_SIDE or (there, here) in SIDE_BY_SIDE
            if on_top or (there and there != here and (rank[there] > rank[here] or beside)):
                out.append(f"{mod} -> {dep}")
    return out


def test_lasp_packages_import_only_the_ones_below_them() -> None:
    """launch < engines, experiment < results: a local run knows nothing of Swarm, grids or
    published pages, so each can be read (and moved) without the ones above it."""
    graph = import_graph(package_modules())
    assert "lasp.engines.swarm_run" in graph and "lasp.results.publish" in graph
    assert not layer_violations(graph), layer_violations(graph)
    graph["lasp.launch.compose"] = graph["lasp.launch.compose"] | {"lasp.engines.stack"}
    assert layer_violations(graph) == ["lasp.launch.compose -> lasp.engines.stack"]


def test_no_module_of_lasp_is_over_450_lines() -> None:
    """A module that long holds more than one job (issue 30): split it by job. (lasp/ only:
    shared/ and services/ are being re-cut by issue 30's other items.)"""
    long = {name: n for name, path in package_modules().items()
            if name.split(".")[1:2] not in (["shared"], ["services"])
            and (n := len(path.read_text().splitlines())) > 450}
    assert not long, long
