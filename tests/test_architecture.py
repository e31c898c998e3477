"""The package's shape: no import cycle among peglab's modules (imports inside functions included), nor among the
benchmarks', and no module of peglab's over MAX_LINES lines. Read from the source with `ast`, nothing imported."""

from __future__ import annotations

import ast
import re
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "peglab"
BENCHMARKS = PACKAGE.parent / "benchmarks"  # a package at the repository's root: `python -m benchmarks.bench`
MAX_LINES = 400


def _module_name(path: Path, package: Path = PACKAGE) -> str:
    parts = path.relative_to(package.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def modules(package: Path = PACKAGE) -> dict[str, Path]:
    return {_module_name(p, package): p for p in sorted(package.rglob("*.py"))}


def imports_of(name: str, path: Path, known: set[str]) -> set[str]:
    """The peglab modules `path` imports anywhere in its body (module level or inside a function): for
    `from a.b import c`, a.b.c where that is a module, else a.b. A package's own __init__ counts as its name."""
    tree = ast.parse(path.read_text(), filename=str(path))
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join([*anchor, base] if base else anchor)
            targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in known else base for a in node.names]
        else:
            continue
        for t in targets:
            while t and t not in known:  # `import peglab.x.y` where y is an attribute: its module
                t = t.rpartition(".")[0]
            if t and t != name:
                out.add(t)
    return out


def import_graph(package: Path = PACKAGE) -> dict[str, set[str]]:
    mods = modules(package)
    known = set(mods)
    return {name: imports_of(name, path, known) for name, path in mods.items()}


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components of more than one module (Tarjan), each sorted."""
    index, low, stack, on, out = {}, {}, [], set(), []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in sorted(graph.get(v, ())):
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

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def test_the_cycle_finder_finds_a_cycle():
    assert cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert cycles({"a": {"b"}, "b": set()}) == []


def test_the_import_reader_sees_function_level_and_relative_imports(tmp_path):
    src = tmp_path / "mod.py"
    src.write_text("import os\nfrom peglab import names\n\ndef f():\n    from peglab.aggregate import stats\n"
                   "    import peglab.cells.store\n")
    known = {"peglab", "peglab.names", "peglab.aggregate", "peglab.aggregate.stats", "peglab.cells.store"}
    assert imports_of("peglab.x", src, known) == {"peglab.names", "peglab.aggregate.stats", "peglab.cells.store"}


def test_no_import_cycles_among_peglab_modules():
    found = cycles(import_graph())
    assert not found, "import cycles (function-level imports included): " + "; ".join(" <-> ".join(c) for c in found)


def test_no_import_cycles_among_the_benchmarks():
    """bench.py runs phases.py's section and both use what they share from common.py, a leaf."""
    graph = import_graph(BENCHMARKS)
    assert {"benchmarks.phases", "benchmarks.common"} <= graph["benchmarks.bench"]
    assert "benchmarks.common" in graph["benchmarks.phases"] and not graph["benchmarks.common"]
    found = cycles(graph)
    assert not found, "import cycles among the benchmarks: " + "; ".join(" <-> ".join(c) for c in found)


def test_no_module_over_the_line_limit():
    long = {name: n for name, path in modules().items() if (n := len(path.read_text().splitlines())) > MAX_LINES}
    assert not long, f"modules over {MAX_LINES} lines: {long}"


def test_the_wheel_lists_every_package():
    """pyproject.toml names its packages one by one: a new subpackage missing there installs without its code."""
    import tomllib

    listed = set(tomllib.loads((PACKAGE.parent / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"])
    found = {_module_name(p) for p in PACKAGE.rglob("__init__.py")}
    assert found <= listed, f"packages missing from pyproject.toml: {sorted(found - listed)}"


def reachable(graph: dict[str, set[str]], start: str) -> set[str]:
    seen, todo = set(), [start]
    while todo:
        for w in graph.get(todo.pop(), ()):
            if w not in seen:
                seen.add(w)
                todo.append(w)
    return seen


def test_the_runner_never_imports_the_aggregator():
    """Data flows one way: the jobs and `peglab reproduce` reach no `peglab.aggregate` module, at any depth (the
    CLI draws the landscape figure after its job; reproduce runs the aggregator in its own process)."""
    graph = import_graph()
    for start in [m for m in graph if m.startswith("peglab.jobs")] + ["peglab.cli.reproduce"]:
        bad = sorted(m for m in reachable(graph, start) if m.startswith("peglab.aggregate"))
        assert not bad, f"{start} imports the aggregator: {bad}"


def test_the_registries_stay_torch_free_at_every_depth():
    """The schema, the algorithm registry (not the `*_mean` modules) and the presets import no torch module of
    peglab's (the import graph; test_config checks sys.modules too)."""
    graph = import_graph()
    top_level_torch = re.compile(r"^(import torch|from torch)", re.M)  # function-level imports run only when called
    torch_modules = {m for m, p in modules().items() if top_level_torch.search(p.read_text())}
    for start in ("peglab.config", "peglab.schema.validation", "peglab.algos", "peglab.schema.presets"):
        bad = sorted(reachable(graph, start) & torch_modules)
        assert not bad, f"{start} reaches torch through {bad}"


# The layout (docs/architecture.md, "The map"): the top level holds the front doors and the shared vocabulary; every
# other module sits in its room. A new top-level module goes into a room, or here with the reason it stays.
TOP_LEVEL = {
    "__init__", "__main__", "api",  # the front doors (`import peglab`, `python -m peglab`, the Python API)
    "config", "names",  # the vocabulary every room imports: the schema, the files', columns' and metrics' names
    "locations",  # its own path finds conf/ (an installed wheel's copy or the checkout's)
    "reproduce", "status",  # the `python -m peglab.reproduce` and `python -m peglab.status` aliases
}
ROOMS = {"aggregate", "algos", "cells", "cli", "envs", "evaluation", "jobs", "learning", "runtime", "schema",
         "stability"}


def test_the_top_level_reads_as_the_flow():
    modules_here = {p.stem for p in PACKAGE.glob("*.py")}
    packages_here = {p.parent.name for p in PACKAGE.glob("*/__init__.py")} - {"conf"}
    assert modules_here == TOP_LEVEL, f"top-level modules outside a room: {sorted(modules_here - TOP_LEVEL)}"
    assert packages_here == ROOMS, f"rooms the map does not show: {sorted(packages_here ^ ROOMS)}"


def test_a_room_imports_nothing_on_entry():
    """Each room's __init__ of the layout is its docstring only, so that a torch-free module of a torch room
    (evaluation/confusion.py, runtime/threads.py, cells/store.py, ...) imports without the room's torch."""
    for room in ("cells", "evaluation", "learning", "runtime", "schema"):
        tree = ast.parse((PACKAGE / room / "__init__.py").read_text())
        assert all(isinstance(n, ast.Expr) for n in tree.body), f"peglab/{room}/__init__.py runs code"


def test_the_torch_free_modules_of_torch_rooms_import_no_torch():
    import subprocess
    import sys

    free = ["peglab.schema.validation", "peglab.schema.budget", "peglab.cells.store", "peglab.cells.identity",
            "peglab.cells.objective", "peglab.evaluation.confusion", "peglab.evaluation.costs",
            "peglab.runtime.threads", "peglab.runtime.compiling", "peglab.runtime.logs"]
    code = f"import sys, {', '.join(free)}; sys.exit('torch' in sys.modules)"
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr or f"one of {free} imports torch"
