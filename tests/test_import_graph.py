"""The project's import graph, read statically (ast) from relock, slam, scenarios and sim.

Every import statement counts, at module level or inside a function: a function-local import
is still a dependency (both cycles this test was written against went through one). Checks:
no cycle; no module imports another package's private (``_name``) module or name; no module
imports the package that contains it (its ``__init__`` re-exports, a cycle in waiting); the
pure rooms import neither sim, MuJoCo, Gymnasium nor each other; relock's core not its extras.
"""

from __future__ import annotations

import ast
from functools import cache
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("relock", "slam", "scenarios", "sim")
PURE = ("relock", "slam", "scenarios")


def _private(name: str) -> bool:
    return name.startswith("_") and not name.startswith("__")


def _module_name(path: Path) -> str:
    parts = path.relative_to(ROOT).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


@cache
def _sources() -> dict[str, Path]:
    return {_module_name(p): p for pkg in PACKAGES for p in sorted((ROOT / pkg).rglob("*.py"))}


def _package_of(module: str) -> str:
    """The package a module belongs to (a package's __init__ belongs to itself)."""
    path = _sources()[module]
    return module if path.name == "__init__.py" else module.rpartition(".")[0]


def _known(name: str) -> str | None:
    """The longest project module that `name` (a dotted import target) names or lies in."""
    mods = _sources()
    while name and name not in mods:
        name = name.rpartition(".")[0]
    return name or None


@cache
def _imports() -> dict[str, list[tuple[int, str, str | None]]]:
    """module -> [(line, imported module, imported name or None)] for every import statement;
    ``from a import b`` gives module a.b when that is a module, else (a, b). Relative imports
    are resolved; third-party modules are kept by their dotted name."""
    out: dict[str, list[tuple[int, str, str | None]]] = {}
    for mod, path in _sources().items():
        pkg = _package_of(mod)
        rows: list[tuple[int, str, str | None]] = []
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                rows += [(node.lineno, a.name, None) for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    up = pkg.split(".")[: len(pkg.split(".")) - (node.level - 1)]
                    base = ".".join(up + ([base] if base else []))
                for a in node.names:
                    sub = f"{base}.{a.name}"
                    rows.append((node.lineno, sub, None) if sub in _sources()
                                else (node.lineno, base, a.name))
        out[mod] = rows
    return out


def _graph() -> dict[str, set[str]]:
    """module -> project modules it imports. Importing a.b.c runs a and a.b first, so those
    count too, except the importer's own ancestors (already running when it is imported)."""
    graph: dict[str, set[str]] = {}
    for mod, rows in _imports().items():
        deps: set[str] = set()
        for _, target, _ in rows:
            known = _known(target)
            if known is None:
                continue
            parts = known.split(".")
            for i in range(1, len(parts) + 1):
                dep = ".".join(parts[:i])
                if dep in _sources() and (dep == known or not mod.startswith(dep + ".")):
                    deps.add(dep)
        graph[mod] = deps - {mod}
    return graph


def test_the_graph_sees_every_package_and_function_local_imports():
    graph = _graph()
    assert {"relock.core", "slam.pipeline", "scenarios.schema", "sim.world"} <= set(graph)
    assert "relock.extras.polarisation" in graph and len(graph) > 100
    # sim/__init__ imports sim.envs only inside a function: still an edge
    assert "sim.envs" in graph["sim"]


def test_no_import_cycles():
    graph = _graph()
    state: dict[str, int] = {}  # 1: on the current path, 2: done
    cycles: list[str] = []

    def visit(m: str, path: list[str]) -> None:
        if state.get(m) == 1:
            cycles.append(" -> ".join(path[path.index(m):] + [m]))
            return
        if state.get(m) == 2:
            return
        state[m] = 1
        for d in sorted(graph[m]):
            visit(d, path + [m])
        state[m] = 2

    for m in sorted(graph):
        visit(m, [])
    assert cycles == [], "import cycles:\n" + "\n".join(cycles)


def test_no_private_module_or_name_of_another_package_is_imported():
    bad = []
    for mod, rows in _imports().items():
        pkg = _package_of(mod)
        for line, target, name in rows:
            known = _known(target)
            if known is None:
                continue
            # the package that owns the private part: the one holding the `_x` module, or
            # the package of the module that defines the `_x` name
            parts = target.split(".")
            owner = next((".".join(parts[:i]) for i in range(1, len(parts))
                          if _private(parts[i])), None)
            if owner is None and name is not None and _private(name):
                owner = _package_of(known)
            if owner is not None and pkg != owner and not pkg.startswith(owner + "."):
                bad.append(f"{_sources()[mod].relative_to(ROOT)}:{line}: "
                           f"{target}{'' if name is None else ' ' + name}")
    assert bad == [], "private imports across packages:\n" + "\n".join(bad)


def test_no_module_imports_a_package_that_contains_it():
    bad = []
    for mod, rows in _imports().items():
        for line, target, _ in rows:
            known = _known(target)
            if known is not None and known != mod and mod.startswith(known + "."):
                bad.append(f"{_sources()[mod].relative_to(ROOT)}:{line}: {target}")
    assert bad == [], "\n".join(bad)


@pytest.mark.parametrize("room", PURE)
def test_pure_rooms_import_neither_sim_mujoco_gymnasium_nor_each_other(room):
    banned = {"sim", "mujoco", "gymnasium", *PURE} - {room}
    bad = [f"{mod}:{line}: {target}" for mod, rows in _imports().items()
           if mod.split(".")[0] == room
           for line, target, _ in rows if target.split(".")[0] in banned]
    assert bad == []


def test_relock_core_does_not_import_its_extras():
    graph = _graph()
    core = [m for m in graph if m.split(".")[0] == "relock" and not m.startswith("relock.extras")]
    assert [m for m in core if any(d.startswith("relock.extras") for d in graph[m])] == []
