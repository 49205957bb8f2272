"""The import rules of docs/ARCHITECTURE.md, checked on the source of every module (ast)."""

from __future__ import annotations

from collections import defaultdict

import pytest

from tests._imports import ROOTS, Import, imports, module_map, modules

TORCH = {"torch", "torchvision"}
#: asgpose's training side: the runtime reaches none of it, not even through another module.
TRAINING = ("asgpose.train", "asgpose.config", "asgpose.checkpoint", "asgpose.ema",
            "asgpose.sampling", "asgpose.precision", "asgpose.asg", "asgpose.evaluate",
            "asgpose.cli", "asgpose.models", "asgpose.datasets.augment",
            "asgpose.datasets.packed", "asgpose.datasets.torch_dataset",
            "asgpose.datasets.batch_augment", "asgpose.synth", "asgpose.points_head",
            "asgexport")


@pytest.fixture(scope="module")
def mods():
    return modules()


@pytest.fixture(scope="module")
def edges(mods) -> list[Import]:
    return imports(mods)


def _graph(mods, edges: list[Import]) -> dict[str, set[str]]:
    g: dict[str, set[str]] = {m: set() for m in mods}
    for e in edges:
        if e.target in mods and e.target != e.importer:
            g[e.importer].add(e.target)
    return g


def _reach(g: dict[str, set[str]], start: str) -> dict[str, str]:
    """Modules reachable from ``start`` -> the module that first imported each (a path)."""
    seen = {start: ""}
    todo = [start]
    while todo:
        m = todo.pop()
        for t in sorted(g[m]):
            if t not in seen:
                seen[t] = m
                todo.append(t)
    return seen


def _path(seen: dict[str, str], end: str) -> str:
    chain = [end]
    while seen[chain[-1]]:
        chain.append(seen[chain[-1]])
    return " -> ".join(reversed(chain))


def _covered(module: str, prefixes: tuple[str, ...]) -> bool:
    return any(module == p or module.startswith(p + ".") for p in prefixes)


def test_every_module_is_in_the_module_map(mods):
    rules = module_map()
    assert not sorted(set(mods) - set(rules)), \
        f"add a row to docs/ARCHITECTURE.md's module map: {sorted(set(mods) - set(rules))}"
    assert not sorted(set(rules) - set(mods)), \
        f"the module map lists modules that do not exist: {sorted(set(rules) - set(mods))}"


def test_every_import_is_one_the_map_allows(mods, edges):
    rules = module_map()
    bad = [f"{e.importer}:{e.line} imports {e.target}{' (lazily)' if e.lazy else ''}"
           for e in edges
           if e.target in rules and e.target != e.importer
           and not rules[e.target].allows(e.importer, e.lazy)]
    assert not bad, "imports the module map (docs/ARCHITECTURE.md) does not allow:\n" + \
        "\n".join(bad)


def test_the_runtime_never_reaches_torch(mods, edges):
    """Neither asgapp nor a module the map opens to it (``any``) imports torch, directly or
    through any project module it imports (inside functions too)."""
    g = _graph(mods, edges)
    external = defaultdict(set)
    for e in edges:
        if e.target.split(".")[0] not in ROOTS:
            external[e.importer].add(e.target)
    rules = module_map()
    starts = [m for m in mods if m.split(".")[0] == "asgapp" or rules[m].anyone]
    bad = []
    for start in starts:
        seen = _reach(g, start)
        bad += [f"{_path(seen, m)} imports torch" for m in seen if external[m] & TORCH]
    assert not bad, "\n".join(bad)


def test_the_runtime_never_reaches_training_code(mods, edges):
    g = _graph(mods, edges)
    bad = []
    for start in (m for m in mods if m.split(".")[0] == "asgapp"):
        seen = _reach(g, start)
        bad += [_path(seen, m) for m in seen if _covered(m, TRAINING)]
    assert not bad, "\n".join(bad)


def test_asgpose_imports_asgapp_only_lazily(edges):
    """``asgpose`` must import (and train) where ``asgapp`` is absent."""
    bad = [f"{e.importer}:{e.line} imports {e.target} at module level" for e in edges
           if e.importer.split(".")[0] == "asgpose" and e.target.split(".")[0] == "asgapp"
           and not e.lazy]
    assert not bad, "\n".join(bad)


def test_no_import_cycles(mods, edges):
    g = _graph(mods, edges)
    state: dict[str, int] = {}  # 1: on the current path, 2: done
    stack: list[str] = []
    cycles: list[str] = []

    def visit(m: str) -> None:
        state[m] = 1
        stack.append(m)
        for t in sorted(g[m]):
            if state.get(t) == 1:
                cycles.append(" -> ".join(stack[stack.index(t):] + [t]))
            elif t not in state:
                visit(t)
        stack.pop()
        state[m] = 2

    for m in sorted(g):
        if m not in state:
            visit(m)
    assert not cycles, "import cycles:\n" + "\n".join(cycles)


def test_the_parser_sees_lazy_and_relative_imports(mods, edges):
    """The checks above are only as good as the import list: spot-check known statements."""
    seen = {(e.importer, e.target, e.lazy) for e in edges}
    assert ("asgapp.sinks", "asgapp.errors", False) in seen  # from .errors import ...
    assert ("asgapp.sinks", "asgpose.atomic", False) in seen
    assert ("asgpose.evaluate", "asgapp.estimator", True) in seen  # inside a function
    assert ("asgpose.evaluate", "asgpose.models", True) in seen
    assert ("asgapp.estimator", "asgpose.crop", False) in seen  # from asgpose import crop
    assert {"asgapp.cli", "asgpose.cli", "asgexport.onnx_export"} <= set(mods)
