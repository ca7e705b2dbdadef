"""The package ships the checkpoints the registered planners load, and no other."""
from __future__ import annotations

from pathlib import Path

from planner_service import planners

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = ROOT / "planner_service" / "checkpoints"


def test_every_shipped_checkpoint_is_loaded_by_a_registered_planner():
    loaded = set()
    for name in planners.names():
        path = planners.make(name).info().get("checkpoint")
        if path:
            loaded.add(Path(path).resolve())
    shipped = {p.resolve() for p in SHIPPED.glob("*.pt")}
    assert loaded <= shipped, sorted(map(str, loaded - shipped))
    assert shipped == loaded, f"shipped but loaded by no registered planner (move to results/checkpoints/): " \
                              f"{sorted(p.name for p in shipped - loaded)}"
    assert len(shipped) <= 5


def test_a_moved_checkpoint_loads_by_its_path():
    """A file outside the package is named by its path (a bare name means a shipped file)."""
    path = ROOT / "results" / "checkpoints" / "cpu_multimodal_routeframe_e10_relax.pt"
    assert planners.make("p2dbm_rf", checkpoint=str(path)).info()["checkpoint"] == str(path)
