"""The PlanT planner (the paper's sixth baseline): one forward pass a tick; the first of the
ego's predicted waypoints (0.5 s ahead, ego frame) is the Target, speed = current + its
predicted change, and the whole prediction is the plan. PlanT drives its waypoints with PID
controllers; here the bridge's own tracker follows the Target, as for every planner.
"""
from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

from planner_service.model.features import featurize, to_tensors
from planner_service.plant.model import load_plant
from planner_service.planners.base import Planner, file_sha256
from planner_service.wire import Scene, Target

DEFAULT_CHECKPOINT = Path(__file__).resolve().parents[1] / "checkpoints" / "plant.pt"


class PlanTPlanner(Planner):
    name = "plant"

    def __init__(self, checkpoint: str | Path | None = None):
        self.path = Path(checkpoint) if checkpoint else DEFAULT_CHECKPOINT
        self.model, self.meta = load_plant(self.path)  # CheckpointError (one line) if missing or corrupt
        self.model.requires_grad_(False)
        self.sha256 = file_sha256(self.path)

    def info(self) -> dict[str, Any]:
        return {"planner": self.name, "model": "PlanT", "checkpoint": str(self.path), "checkpoint_sha256": self.sha256,
                "config": self.meta.get("plant", {}), "git_commit": self.meta.get("git_commit", "")}

    def plan(self, scene: Scene) -> Target:
        t0 = time.perf_counter()
        scale = self.model.fc.scale_m
        with torch.no_grad():
            fut = self.model(to_tensors(featurize([scene], self.model.fc)))[0].double().numpy()  # [H, 4]
        v0 = scene.ego_speed_mps
        # [H, 4]: x_m, y_m, yaw_rad, speed_mps in the ego frame
        plan = np.stack([fut[:, 0] * scale, fut[:, 1] * scale, fut[:, 2], v0 + fut[:, 3] * scale], 1)
        x, y, yaw, speed = plan[0]
        return Target(scene.run_id, scene.seq, float(x), float(y), float(yaw), float(max(speed, 0.0)),
                      plan=plan.astype(np.float32), compute_ms=(time.perf_counter() - t0) * 1e3)


def make_plant(**kw: Any) -> Planner:
    """The registry's factory: `make_plant(checkpoint=PATH)` (default: the shipped plant.pt)."""
    return PlanTPlanner(**kw)
