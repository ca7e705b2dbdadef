"""Imports run one way: the `p2dbm` dispatcher (p2dbm_cli) above both sides, the bridge above
the planner side, and no two modules importing each other, even inside a function. Read from
the source with ast (every import statement, at the top or in a function), so a circle that
only a function-local import keeps from failing at import time is found too."""
from __future__ import annotations

import ast
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("p2dbm_cli", "bridge", "planner_service", "sumo_scenarios")
MODULE_NAME = re.compile(r"^(p2dbm_cli|bridge|planner_service|sumo_scenarios)(\.\w+)*$")


def _modules() -> dict[str, Path]:
    """Dotted module name -> file, for every .py of the project's packages."""
    out = {}
    for pkg in PACKAGES:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            parts = list(path.relative_to(ROOT).with_suffix("").parts)
            out[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path
    return out


MODULES = _modules()


def _resolve(name: str) -> str | None:
    """The project module an imported name lands in (the longest known prefix), or None."""
    parts = name.split(".")
    for i in range(len(parts), 0, -1):
        if ".".join(parts[:i]) in MODULES:
            return ".".join(parts[:i])
    return None


def _imports(module: str, path: Path) -> dict[str, int]:
    """Project modules that `module` (the file at `path`) imports anywhere in it -> first line."""
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    out: dict[str, int] = {}
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:  # relative: from the package, `level - 1` packages up
                up = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join(up + ([base] if base else []))
            names = [base] + [f"{base}.{a.name}" for a in node.names]  # `from pkg import submodule`
        else:
            continue
        for name in names:
            target = _resolve(name)
            if target is not None and target != module:
                out.setdefault(target, node.lineno)
    return out


GRAPH = {m: _imports(m, p) for m, p in MODULES.items()}


def _named_modules(module: str) -> list[tuple[int, str]]:
    """String constants of `module` that are a whole project module name (importlib, registries)."""
    path = MODULES[module]
    return [(node.lineno, node.value) for node in ast.walk(ast.parse(path.read_text(), str(path)))
            if isinstance(node, ast.Constant) and isinstance(node.value, str) and MODULE_NAME.match(node.value)]


def _side(module: str) -> str:
    return module.split(".")[0]


def test_the_planner_side_never_imports_nor_names_the_bridge_or_the_dispatcher():
    offenders = [f"{m} -> {t} (line {line})" for m, targets in GRAPH.items() if _side(m) == "planner_service"
                 for t, line in targets.items() if _side(t) in ("bridge", "p2dbm_cli")]
    offenders += [f"{m} names {s!r} (line {line})" for m in MODULES if _side(m) == "planner_service"
                  for line, s in _named_modules(m) if _side(s) in ("bridge", "p2dbm_cli")]
    assert not offenders, offenders


def test_only_the_dispatcher_sits_above_both_sides():
    """Nothing imports p2dbm_cli; the scenarios import neither side."""
    offenders = [f"{m} -> {t} (line {line})" for m, targets in GRAPH.items() if _side(m) != "p2dbm_cli"
                 for t, line in targets.items() if _side(t) == "p2dbm_cli"]
    offenders += [f"{m} -> {t} (line {line})" for m, targets in GRAPH.items() if _side(m) == "sumo_scenarios"
                  for t, line in targets.items() if _side(t) in ("bridge", "planner_service")]
    assert not offenders, offenders


def test_the_dispatcher_names_a_module_for_every_command_and_each_exists():
    named = [s for _, s in _named_modules("p2dbm_cli")]
    commands = sorted(m for m in MODULES if ".commands." in m)
    assert sorted(s for s in named if ".commands." in s) == commands


def _cycles(graph: dict[str, dict[str, int]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan), each sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def test_no_import_circles_even_inside_functions():
    cycles = _cycles(GRAPH)
    detail = [[f"{a} -> {b} (line {GRAPH[a][b]})" for a in c for b in c if b in GRAPH[a]] for c in cycles]
    assert not cycles, detail


def test_the_check_reads_imports_inside_functions_and_finds_a_circle(tmp_path):
    src = tmp_path / "m.py"
    src.write_text("import json\n\n\ndef f():\n    from bridge import episode\n    from . import realtime\n")
    assert _imports("bridge.m", src) == {"bridge": 5, "bridge.episode": 5, "bridge.realtime": 6}
    assert _cycles({"a": {"b": 1}, "b": {"c": 1}, "c": {"a": 1}, "d": {"a": 1}}) == [["a", "b", "c"]]
    assert _cycles({"a": {"b": 1}, "b": {}}) == []
