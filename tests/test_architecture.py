"""The import rules of the package layout (docs/ARCHITECTURE.md), read from the source.

Every ``import`` counts, at module level, inside a function or under
``if TYPE_CHECKING:``: an annotation-only import still ties the two modules together
(a circle of them is a circle of the design).  The rules:

* each module imports only modules of its own layer or earlier ones, in data order
  case -> contracts -> adapters -> stages (geometry -> flow -> dem) -> pipeline;
* ``post`` imports ``coupler.case``, ``coupler.contracts`` and the base modules only;
* no library module imports ``coupler.verification`` or ``coupler.bench`` (the
  ``coupler verify`` command of ``coupler.cli`` is the one door to the checks);
* the import graph has no cycle.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("coupler", "post")

# (prefix, layer); the longest matching prefix wins.
LAYERS: tuple[tuple[str, int], ...] = (
    ("coupler", 0), ("coupler.errors", 0), ("coupler.progress", 0), ("coupler.resources", 0),
    ("coupler.case", 1),
    ("coupler.contracts", 2),
    ("coupler.adapters", 3), ("coupler.provenance", 3),
    ("coupler.stages", 4), ("coupler.stages.geometry", 4),
    ("coupler.stages.flow", 5),
    ("coupler.stages.dem", 6),
    ("post", 7),
    ("coupler.pipeline", 8),
    # Above the pipeline: variants of a run (study, ensemble, sweeps) and the Slurm job chains.
    ("coupler.variants", 9), ("coupler.ensemble", 9), ("coupler.comparison", 9),
    ("coupler.sweeps", 9), ("coupler.quartz", 9), ("coupler.flowcompare", 9),
    ("coupler.jobs", 9),
    ("coupler.cli", 10), ("post.cli", 10),
    ("coupler.verification", 11), ("coupler.bench", 11),
)
POST_MAY_IMPORT = ("coupler", "coupler.errors", "coupler.progress", "coupler.resources",
                   "coupler.case", "coupler.contracts", "post")
CHECK_DOORS = ("coupler.cli.verify",)


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _imports(tree: ast.AST, modules: set[str]) -> set[str]:
    found: set[str] = set()

    def visit(node: ast.AST) -> None:
        if isinstance(node, ast.Import):
            found.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            subs = {f"{node.module}.{a.name}" for a in node.names
                    if f"{node.module}.{a.name}" in modules}
            # `from pkg import mod` is an import of the submodule pkg.mod; the package
            # itself counts only when a name from its __init__ is taken too.
            found.update(subs)
            if len(subs) < len(node.names):
                found.add(node.module)
        for child in ast.iter_child_nodes(node):
            visit(child)

    visit(tree)
    return {m for m in found if m.split(".")[0] in PACKAGES}


def _graph() -> dict[str, set[str]]:
    files = [p for pkg in PACKAGES for p in (ROOT / pkg).rglob("*.py")
             if "templates" not in p.parts and "cases" not in p.parts]
    modules = {_module_name(p) for p in files}
    graph = {}
    for p in files:
        name = _module_name(p)
        deps = _imports(ast.parse(p.read_text(encoding="utf-8")), modules)
        # an import of pkg.mod also runs pkg/__init__: count only the leaf
        graph[name] = {d for d in deps if d in modules and d != name}
    return graph


def _layer(module: str) -> int:
    best = max((p for p, _ in LAYERS if module == p or module.startswith(p + ".")), key=len)
    return dict(LAYERS)[best]


def _within(module: str, prefixes: tuple[str, ...]) -> bool:
    return any(module == p or module.startswith(p + ".") for p in prefixes)


GRAPH = _graph()


def test_the_graph_sees_the_package() -> None:
    assert "coupler.pipeline" in GRAPH and "post.report" in GRAPH
    assert "coupler.stages.flow.depth_averaged" in GRAPH["coupler.stages.flow"]
    assert "post.report" in GRAPH["coupler.pipeline"]


@pytest.mark.parametrize("module", sorted(GRAPH))
def test_layers(module: str) -> None:
    door = module in CHECK_DOORS
    later = sorted(d for d in GRAPH[module] if _layer(d) > _layer(module)
                   and not (door and _within(d, ("coupler.verification",))))
    assert not later, f"{module} (layer {_layer(module)}) imports later layers: {later}"


def test_post_reads_only_the_case_and_the_contracts() -> None:
    bad = {m: sorted(d for d in deps if not _within(d, POST_MAY_IMPORT))
           for m, deps in GRAPH.items() if _within(m, ("post",)) and m != "post.cli"}
    assert not {m: d for m, d in bad.items() if d}


def test_no_library_module_imports_checks_or_benchmarks() -> None:
    tools = ("coupler.verification", "coupler.bench")
    bad = {m: sorted(d for d in deps if _within(d, tools)) for m, deps in GRAPH.items()
           if not _within(m, tools) and m not in CHECK_DOORS}
    assert not {m: d for m, d in bad.items() if d}
    assert not any(_within(d, ("coupler.bench",)) for m in CHECK_DOORS for d in GRAPH[m])


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Every cycle a depth-first walk of ``graph`` closes, as module paths."""
    state: dict[str, int] = {}
    cycles: list[list[str]] = []

    def walk(node: str, path: list[str]) -> None:
        state[node] = 1
        for dep in sorted(graph.get(node, ())):
            if state.get(dep) == 1:
                cycles.append([*path[path.index(dep):], dep])
            elif dep not in state:
                walk(dep, [*path, dep])
        state[node] = 2

    for start in sorted(graph):
        if start not in state:
            walk(start, [start])
    return cycles


def test_no_import_cycles() -> None:
    cycles = _cycles(GRAPH)
    assert not cycles, "import cycles: " + "; ".join(" -> ".join(c) for c in cycles)


def test_type_checking_imports_count() -> None:
    """An annotation-only import is an edge: the reader of the rules sees it."""
    source = (
        "from __future__ import annotations\n"
        "from typing import TYPE_CHECKING\n"
        "if TYPE_CHECKING:\n"
        "    from coupler.case.config import Case\n"
        "def f() -> None:\n"
        "    import post.report\n"
    )
    found = _imports(ast.parse(source), {"coupler.case.config", "post.report"})
    assert found == {"coupler.case.config", "post.report"}


def test_the_checks_see_a_circle_and_an_upward_import() -> None:
    """The rules fail on what they forbid (a checker that cannot fail checks nothing)."""
    graph = {"coupler.case.geometry": {"coupler.case.config"},
             "coupler.case.config": {"coupler.case.geometry"}}
    assert _cycles(graph) == [["coupler.case.config", "coupler.case.geometry",
                               "coupler.case.config"]]
    assert _layer("coupler.case.config") < _layer("coupler.pipeline")


FLOW_PLUGINS = ("depth_averaged", "rans3d", "shallow_water")


def _plugin(module: str) -> str | None:
    parts = module.split(".")
    if parts[:3] == ["coupler", "stages", "flow"] and len(parts) > 3 and parts[3] in FLOW_PLUGINS:
        return parts[3]
    return None


def test_flow_plugins_share_code_only_through_the_common_module() -> None:
    """A model reads another model's code only through ``coupler.stages.flow.common``."""
    assert {_plugin(m) for m in GRAPH} >= set(FLOW_PLUGINS)
    bad = {m: sorted(d for d in deps if _plugin(d) not in (None, _plugin(m)))
           for m, deps in GRAPH.items() if _plugin(m) is not None}
    assert not {m: d for m, d in bad.items() if d}
