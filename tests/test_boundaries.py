"""The architecture's import rules: bridge/ never imports torch; planner_service/ never imports
SUMO; importing any module does nothing heavy (no libsumo, no torch, no Zenoh session)."""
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
        "import bridge.cli, bridge.episode, bridge.client, bridge.collect, bridge.evaluate, bridge.render, "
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


def test_planner_service_never_imports_bridge():
    """The arrow runs one way: the bridge imports the planner side (wire, cli), never back."""
    import ast

    offenders = []
    for path in sorted((ROOT / "planner_service").rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            names = [a.name for a in node.names] if isinstance(node, ast.Import) else (
                [node.module or ""] if isinstance(node, ast.ImportFrom) else [])
            offenders += [f"{path.relative_to(ROOT)}:{node.lineno} {n}" for n in names if n.split(".")[0] == "bridge"]
    assert not offenders, offenders
    mods = imported_after(
        "import planner_service.cli, planner_service.service, planner_service.transport, "
        "planner_service.commands.serve, planner_service.commands.dataset\n"
        "from planner_service import planners; planners.names()")
    assert not {m for m in mods if m.split(".")[0] == "bridge"}
