"""The package layout of docs/design.md "Layout", read off the source: which package may import which,
no import cycle between modules, and the library free of Prefect, tasks and flows.

Imports are read with `ast` from every file, including those inside functions (lazy imports are still
dependencies) and under `TYPE_CHECKING`.
"""

from __future__ import annotations

import ast
from collections import defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CORE = {"config", "errors", "digest", "threads"}
STAGES = {"anchors", "planning", "completion", "optimize"}
BELOW_STAGES = CORE | {"ids", "io", "nn", "geometry", "body", "metrics", "render"}
#: top-level part of `scenemotion` → the parts it may import (besides itself)
ALLOWED: dict[str, set[str]] = {
    "digest": set(), "errors": set(), "threads": set(), "config": {"digest", "errors"},
    "ids": CORE, "io": CORE, "nn": set(), "metrics": CORE,
    "geometry": CORE | {"io"}, "body": CORE | {"io"},
    "render": CORE | {"io", "geometry", "body"},
    "anchors": CORE | {"ids", "io", "nn", "geometry", "body", "metrics"},
    "planning": CORE | {"ids", "io", "nn", "geometry", "metrics"},
    "optimize": CORE | {"ids", "io", "geometry", "body", "metrics"},
    "completion": BELOW_STAGES - {"render"} | {"anchors", "planning"},
    "datasets": BELOW_STAGES | STAGES,
    "pipeline": BELOW_STAGES | STAGES,
    "evaluation": BELOW_STAGES | STAGES | {"datasets", "pipeline"},
    "browse": CORE | {"io"},
    "cli": BELOW_STAGES | STAGES | {"datasets", "pipeline", "evaluation", "browse"},
    "": {"pipeline"},  # scenemotion/__init__.py: the lazy `scenemotion.populate`
}
ORCHESTRATION = {"prefect", "prefect_dask", "dask", "distributed", "tasks", "flows"}


def _modules() -> dict[str, Path]:
    found = {}
    for top in ("scenemotion", "tasks", "flows"):
        for path in (ROOT / top).rglob("*.py"):
            name = ".".join(path.relative_to(ROOT).with_suffix("").parts)
            found[name.removesuffix(".__init__")] = path
    return found


def _imports(name: str, path: Path, modules: dict[str, Path]) -> set[str]:
    """Every module or package `name` imports (`from a import b` counts as a.b when that is a module)."""
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    out: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            subs = {f"{target}.{a.name}" for a in node.names} & set(modules)
            out.update(subs or {target})
    return out


def _graph() -> tuple[dict[str, Path], dict[str, set[str]]]:
    modules = _modules()
    return modules, {m: _imports(m, p, modules) for m, p in modules.items()}


def _part(module: str) -> str:
    """`scenemotion.geometry.sdf` → "geometry"; `scenemotion.cli` → "cli"; `scenemotion` → ""."""
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else ""


def test_each_library_package_imports_only_the_packages_below_it() -> None:
    _, graph = _graph()
    wrong = defaultdict(set)
    for module, targets in graph.items():
        if not module.startswith("scenemotion"):
            continue
        own = _part(module)
        for t in targets:
            if t.split(".")[0] != "scenemotion" or _part(t) == own:
                continue
            if _part(t) not in ALLOWED[own]:
                wrong[module].add(t)
    assert not wrong, f"imports against docs/design.md Layout: {dict(wrong)}"


def test_the_library_never_imports_prefect_tasks_or_flows_but_the_cli_imports_flows_lazily() -> None:
    modules, graph = _graph()
    leaks = {m: sorted(t for t in ts if t.split(".")[0] in ORCHESTRATION)
             for m, ts in graph.items() if m.startswith("scenemotion") and m != "scenemotion.cli"}
    assert not {m: t for m, t in leaks.items() if t}
    cli = ast.parse(modules["scenemotion.cli"].read_text())
    top_level = {a.name.split(".")[0] for n in cli.body if isinstance(n, ast.Import) for a in n.names} | \
        {(n.module or "").split(".")[0] for n in cli.body if isinstance(n, ast.ImportFrom)}
    assert not top_level & ORCHESTRATION  # only inside the commands that run flows
    assert {t.split(".")[0] for t in graph["scenemotion.cli"]} & ORCHESTRATION == {"flows"}


def test_tasks_never_import_flows() -> None:
    _, graph = _graph()
    assert not {m: t for m, ts in graph.items() if m.startswith("tasks") for t in ts if t.split(".")[0] == "flows"}


def test_there_is_no_import_cycle_between_modules() -> None:
    modules, graph = _graph()
    edges = {m: {t for t in ts if t in modules and t != m} for m, ts in graph.items()}
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    cycles: list[list[str]] = []

    def visit(v: str) -> None:  # Tarjan's strongly connected components
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in edges[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                cycles.append(sorted(comp))

    for v in edges:
        if v not in index:
            visit(v)
    assert not cycles, f"import cycles: {cycles}"


def test_imports_that_span_lines_are_parenthesised() -> None:
    backslashed = [f"{p.relative_to(ROOT)}:{i}" for p in [*ROOT.glob("scenemotion/**/*.py"), *ROOT.glob("tasks/*.py"),
                                                         *ROOT.glob("flows/*.py"), *ROOT.glob("tests/*.py"),
                                                         *ROOT.glob("benchmarks/*.py")]
                   for i, line in enumerate(p.read_text().splitlines(), 1)
                   if line.lstrip().startswith(("import ", "from ")) and line.rstrip().endswith("\\")]
    assert not backslashed
