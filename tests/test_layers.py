"""The house's layering, checked on the installed packages' source: no import runs upward, no cycles.

Imports are read with ``ast`` from every module, those inside functions included, and resolved to
fmulink's own modules. Layers from the floor up (docs/layout.md): a module may import its own
layer and those below, never one above; within a layer no two modules import each other, directly
or round a cycle. Inside the bridge and cosim the rooms (sub-packages) are layered the same way
(``ROOMS``). Control laws and estimators import neither pymavlink nor the MAVLink bridge. Every
package says in its ``__init__`` what it holds and what it may import.
"""

from __future__ import annotations

import ast
import importlib.util
from pathlib import Path

import pytest

LAYERS = [("base", "scenarios"), ("fmus",), ("cosim",), ("estimators",), ("controllers",), ("bridge",),
          ("experiments",), ("fmulink",)]
LAYER = {pkg: i for i, pkgs in enumerate(LAYERS) for pkg in pkgs}
# the rooms of a package from the floor up ("cosim": the modules of cosim itself, the core)
ROOMS = {
    "cosim": ["cosim.verdicts", "cosim", "cosim.campaigns"],
    "bridge": ["bridge.link", "bridge.vehicle", "bridge.stack", "bridge.fleet", "bridge.physics", "bridge.firmware",
               "bridge"],
    "fmulink": ["fmulink.cli.common", "fmulink.cli", "fmulink"],
}


def room(module: str) -> tuple[str, int] | None:
    """(the room of ``module``, its floor) in its package's ROOMS, or None (a package without rooms)."""
    rooms = ROOMS.get(module.split(".")[0])
    if rooms is None:
        return None
    best = max((r for r in rooms if module == r or module.startswith(r + ".")), key=len)
    return best, rooms.index(best)


def _modules() -> dict[str, Path]:
    mods = {}
    for pkg in LAYER:
        spec = importlib.util.find_spec(pkg)
        assert spec is not None and spec.submodule_search_locations, f"package {pkg} is not installed"
        root = Path(next(iter(spec.submodule_search_locations)))
        for f in root.rglob("*.py"):
            parts = (pkg,) + f.relative_to(root).with_suffix("").parts
            mods[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = f
    return mods


def _imports(name: str, path: Path, mods: dict[str, Path]) -> tuple[set[str], set[str]]:
    """(fmulink modules imported, other top-level packages imported) by module ``name``."""
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    ours, theirs = set(), set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        targets = []
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - (node.level - 1)]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module
            targets = [mod] + [f"{mod}.{a.name}" for a in node.names if f"{mod}.{a.name}" in mods]
        for t in targets:
            if t.split(".")[0] not in LAYER:
                theirs.add(t.split(".")[0])
                continue
            while t not in mods and "." in t:
                t = t.rpartition(".")[0]
            if t in mods and t != name:
                ours.add(t)
    return ours, theirs


@pytest.fixture(scope="module")
def graph():
    mods = _modules()
    return mods, {m: _imports(m, p, mods) for m, p in mods.items()}


def test_no_import_runs_upward(graph):
    _, edges = graph
    upward = [f"{a} -> {b}" for a, (ours, _) in edges.items() for b in ours
              if LAYER[b.split(".")[0]] > LAYER[a.split(".")[0]]]
    assert not upward, "imports that run upward: " + "; ".join(sorted(upward))


def test_no_import_runs_up_from_room_to_room(graph):
    """Inside a package with rooms, a module imports its own room and those below it, never one above."""
    _, edges = graph
    upward = [f"{a} -> {b}" for a, (ours, _) in edges.items() for b in ours
              if a.split(".")[0] == b.split(".")[0] and room(a) and room(b)[1] > room(a)[1]]
    assert not upward, "imports that run up a room: " + "; ".join(sorted(upward))


def test_every_package_says_what_it_holds_and_what_it_may_import(graph):
    mods, _ = graph
    silent = [m for m, path in mods.items() if path.name == "__init__.py"
              and "May import:" not in (ast.get_docstring(ast.parse(path.read_text())) or "")]
    assert not silent, f"packages whose __init__ docstring lacks 'May import:': {sorted(silent)}"


def test_the_room_check_sees_an_import_up_a_room():
    assert room("bridge.link.channel") == ("bridge.link", 0) and room("bridge.sitl") == ("bridge", 6)
    assert room("cosim.verdicts.expect")[1] < room("cosim.run")[1] < room("cosim.campaigns.runner")[1]
    assert room("estimators.filters") is None and room("fmulink.__main__") == ("fmulink", 2)


def _cycle(nodes, succ) -> list[str] | None:
    """A cycle of the directed graph, or None (depth-first search, colours white/grey/black)."""
    colour, stack = {n: 0 for n in nodes}, []

    def visit(n):
        colour[n] = 1
        stack.append(n)
        for m in sorted(succ(n)):
            if colour[m] == 1:
                return stack[stack.index(m):] + [m]
            if colour[m] == 0 and (c := visit(m)):
                return c
        colour[n] = 2
        stack.pop()
        return None

    for n in sorted(nodes):
        if colour[n] == 0 and (c := visit(n)):
            return c
    return None


def test_no_cycles_between_modules_or_packages(graph):
    _, edges = graph
    cycle = _cycle(edges, lambda m: edges[m][0])
    assert cycle is None, "modules import each other round a cycle: " + " -> ".join(cycle)
    pkg_edges = {p: set() for p in LAYER}
    for a, (ours, _) in edges.items():
        pkg_edges[a.split(".")[0]] |= {b.split(".")[0] for b in ours} - {a.split(".")[0]}
    cycle = _cycle(pkg_edges, lambda p: pkg_edges[p])
    assert cycle is None, "packages import each other round a cycle: " + " -> ".join(cycle)


def test_control_laws_and_estimators_know_no_mavlink(graph):
    _, edges = graph
    bad = [f"{m} -> {', '.join(sorted(x for x in ours if x.startswith('bridge')) + sorted(theirs & {'pymavlink', 'mavsdk'}))}"
           for m, (ours, theirs) in edges.items() if m.split(".")[0] in ("estimators", "controllers")
           and ({x.split('.')[0] for x in ours} & {"bridge"} or theirs & {"pymavlink", "mavsdk"})]
    assert not bad, "; ".join(bad)


def test_the_check_sees_an_upward_import(tmp_path):
    """The graph reader is not blind: an import inside a function, relative or absolute, is an edge."""
    f = tmp_path / "m.py"
    f.write_text("def f():\n    from bridge.stack.client import Stack\n    from . import pd\n")
    mods = {"controllers.m": f, "bridge.stack.client": f, "controllers.pd": f}
    assert _imports("controllers.m", f, mods)[0] == {"bridge.stack.client", "controllers.pd"}


def test_every_package_is_installed():
    """pyproject's explicit package list names every package of the source tree (subpackages too), so
    that `pip install .` installs what the code imports."""
    import tomllib

    from tests.conftest import REPO

    listed = set(tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"])
    found = {".".join(p.parent.relative_to(REPO).parts) for top in LAYER for p in (REPO / top).rglob("__init__.py")}
    assert found <= listed, f"not installed: {sorted(found - listed)}"
