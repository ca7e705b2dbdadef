"""The architecture's import rules: bridge/ never imports torch; planner_service/ never imports
SUMO nor bridge/; importing any module does nothing heavy (no libsumo, no torch, no Zenoh
session). Each rule twice: no such import statement anywhere in the folder (even inside a
function), and a real import of the modules loads none of it."""
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def imported_after(code: str) -> set[str]:
    out = subprocess.run([sys.executable, "-c", code + "\nimport sys; print(' '.join(sys.modules))"],
                         capture_output=True, text=True, timeout=60, cwd=ROOT, check=True)
    return set(out.stdout.split())


def test_bridge_runs_a_heuristic_episode_path_without_torch():
    mods = imported_after(
        "import p2dbm_cli, bridge.episode, bridge.client, bridge.collect, bridge.evaluate, bridge.render, "
        "bridge.scene_builder, bridge.commands.run\n"
        "from planner_service import planners; planners.names(); planners.make('autopilot')")
    assert "torch" not in mods


def test_planner_service_never_imports_sumo():
    mods = imported_after(
        "import planner_service.service, planner_service.transport, planner_service.wire, planner_service.train, "
        "planner_service.model.network, planner_service.data.store, planner_service.planners.heuristic")
    assert not mods & {"libsumo", "traci", "sumolib", "sumo"}


def test_imports_do_nothing_heavy():
    mods = imported_after("import bridge.episode, bridge.sumo_world, planner_service.planners.learned")
    assert not mods & {"libsumo", "torch", "zenoh"}


def static_imports(folder: str, banned: set[str]) -> list[str]:
    """Every import statement under `folder` (top level or inside a function) of a banned
    top-level package, as 'path:line module'."""
    import ast

    offenders = []
    for path in sorted((ROOT / folder).rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            names = [a.name for a in node.names] if isinstance(node, ast.Import) else (
                [node.module or ""] if isinstance(node, ast.ImportFrom) and not node.level else [])
            offenders += [f"{path.relative_to(ROOT)}:{node.lineno} {n}" for n in names if n.split(".")[0] in banned]
    return offenders


def test_no_module_of_the_bridge_imports_torch():
    assert not static_imports("bridge", {"torch"})


def test_no_module_of_the_planner_side_imports_sumo():
    assert not static_imports("planner_service", {"libsumo", "traci", "sumolib", "sumo", "sumo_scenarios"})


def test_planner_service_never_imports_bridge():
    """The arrow runs one way: the bridge imports the planner side (wire, cli), never back."""
    offenders = static_imports("planner_service", {"bridge"})
    assert not offenders, offenders
    mods = imported_after(
        "import planner_service.errors, planner_service.arguments, planner_service.service, planner_service.transport, "
        "planner_service.commands.serve, planner_service.commands.dataset\n"
        "from planner_service import planners; planners.names()")
    assert not {m for m in mods if m.split(".")[0] == "bridge"}
