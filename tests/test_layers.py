"""The import contract: layers point down only, and no module imports itself back through others.

Layers, lowest first (a module may import its own layer and the ones below):

0. foundation: errors, tolerances, result records, grasp metrics, surface model, robots, parallel,
   progress reporting;
1. ``p2popt.hands``;
2. kinematics, collision, objects, ``p2popt.arms`` (a hand mounted on an arm);
3. ``p2popt.problems``, ``p2popt.forces`` (grip forces of a solved grasp);
4. ``p2popt.sim``, ``p2popt.design``, ``p2popt.control``, classify, viz;
5. ``p2popt.cli``, ``p2popt.batch``, ``p2popt.learn`` (its datasets are batches of simulated grasps).

Every import counts, also those inside functions and under ``TYPE_CHECKING``: a lazy import hides a
cycle, it does not remove it.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "p2popt"

LAYERS: dict[str, int] = {
    "p2popt": 0,
    "p2popt.errors": 0,
    "p2popt.tol": 0,
    "p2popt.results": 0,
    "p2popt.grasp": 0,
    "p2popt.surface": 0,
    "p2popt.robots": 0,
    "p2popt.parallel": 0,
    "p2popt.progress": 0,
    "p2popt.hands": 1,
    "p2popt.kinematics": 2,
    "p2popt.collision": 2,
    "p2popt.convex_distance": 2,
    "p2popt.objects": 2,
    "p2popt.arms": 2,
    "p2popt.problems": 3,
    "p2popt.forces": 3,
    "p2popt.sim": 4,
    "p2popt.design": 4,
    "p2popt.control": 4,
    "p2popt.classify": 4,
    "p2popt.viz": 4,
    "p2popt.cli": 5,
    "p2popt.batch": 5,
    "p2popt.learn": 5,
}


def _modules() -> dict[str, Path]:
    out = {}
    for f in sorted(PACKAGE.rglob("*.py")):
        parts = f.relative_to(PACKAGE.parent).with_suffix("").parts
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = f
    return out


MODULES = _modules()


def _layer(module: str) -> int:
    key = module
    while key not in LAYERS or (key == "p2popt" and module != "p2popt"):
        if "." not in key or key == "p2popt":
            raise AssertionError(f"module {module} has no layer: add it (or its package) to LAYERS in {__file__}")
        key = key.rsplit(".", 1)[0]
    return LAYERS[key]


def _imports(module: str) -> set[str]:
    """The p2popt modules ``module`` imports (``from pkg import submodule`` resolves to the submodule)."""
    tree = ast.parse(MODULES[module].read_text())
    is_pkg = MODULES[module].name == "__init__.py"
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names if a.name.split(".")[0] == "p2popt"}
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:  # relative import
                pkg = module.split(".") if is_pkg else module.split(".")[:-1]
                pkg = pkg[: len(pkg) - (node.level - 1)]
                base = ".".join(pkg + ([base] if base else []))
            if base.split(".")[0] != "p2popt":
                continue
            for a in node.names:
                sub = f"{base}.{a.name}"
                out.add(sub if sub in MODULES else base)
    out.discard(module)
    return {m for m in out if m in MODULES}


GRAPH = {m: _imports(m) for m in MODULES}


def test_every_module_has_a_layer():
    for m in MODULES:
        _layer(m)


@pytest.mark.parametrize("module", sorted(MODULES))
def test_imports_point_down(module):
    mine = _layer(module)
    up = sorted(d for d in GRAPH[module] if _layer(d) > mine)
    assert not up, f"{module} (layer {mine}) imports higher layers: {', '.join(f'{d} ({_layer(d)})' for d in up)}"


def test_no_import_cycles():
    """Tarjan's strongly connected components of the module graph; any with two or more modules is a
    cycle. A package's ``__init__`` importing its own submodules is not a cycle unless one of them
    imports it back."""
    index, low, stack, on, sccs, counter = {}, {}, [], set(), [], [0]

    def visit(v: str) -> None:
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in GRAPH[v]:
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
                sccs.append(sorted(comp))

    for v in sorted(GRAPH):
        if v not in index:
            visit(v)
    assert not sccs, "import cycles: " + "; ".join(" <-> ".join(c) for c in sccs)


def test_the_contract_catches_an_upward_import(tmp_path):
    """The checker itself: a problems module importing the CLI is reported."""
    assert _layer("p2popt.problems.precise") < _layer("p2popt.cli.solve")
    tree = ast.parse("from p2popt.cli.base import cli\n")
    names = {n.module for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)}
    assert any(_layer(n) > _layer("p2popt.problems.precise") for n in names)
