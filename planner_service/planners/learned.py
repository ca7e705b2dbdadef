"""Learned imitation planners (reference 5: multimodal and unimodal IL baselines).

One forward pass of the forecasting model; the ego mode with the highest logit; its first
waypoint (0.5 s ahead, in the ego frame) is the Target, speed = current + its first Δspeed.
torch is imported only when a planner is built.
"""
from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np

from planner_service.planners import register
from planner_service.planners.base import Planner
from planner_service.wire import Scene, Target

CHECKPOINT_DIR = Path(__file__).resolve().parents[1] / "checkpoints"
DEFAULT_CHECKPOINTS = {"il": "cpu_multimodal.pt", "il_unimodal": "cpu_unimodal.pt"}


class ImitationPlanner(Planner):
    def __init__(self, name: str, checkpoint: str | Path | None = None, threads: int | None = None):
        import torch

        from planner_service.model import checkpoint as ckpt

        self.name = name
        self.path = Path(checkpoint) if checkpoint else CHECKPOINT_DIR / DEFAULT_CHECKPOINTS[name]
        if threads:
            torch.set_num_threads(threads)
        self.model, self.meta = ckpt.load(self.path)  # CheckpointError (a ValueError) if missing/corrupt
        self.sha256 = ckpt.file_sha256(self.path)
        self._torch = torch

    def info(self) -> dict[str, Any]:
        return {"planner": self.name, "model": f"P2DBM {self.model.cfg.variant}", "checkpoint": str(self.path),
                "checkpoint_sha256": self.sha256, "config": self.meta.get("model", {}),
                "git_commit": self.meta.get("git_commit", "")}

    def plan(self, scene: Scene) -> Target:
        from planner_service.model.features import featurize, to_tensors

        t0 = time.perf_counter()
        scale = self.model.fc.scale_m
        with self._torch.no_grad():
            pred = self.model(to_tensors(featurize([scene], self.model.fc)))
        logits = pred.logits[0, 0]  # [K] the ego's modes
        k = int(logits.argmax())
        traj = pred.mean[0, 0, k].double().numpy()  # [H, 4] in the ego frame (ego = vehicle 0)
        v0 = scene.ego_speed_mps
        plan = np.stack([traj[:, 0] * scale, traj[:, 1] * scale, traj[:, 2], v0 + traj[:, 3] * scale], 1)
        x, y, yaw, speed = plan[0]
        return Target(scene.run_id, scene.seq, float(x), float(y), float(yaw), float(max(speed, 0.0)), mode=k,
                      mode_values=logits.softmax(-1).numpy().astype(np.float32), plan=plan.astype(np.float32),
                      compute_ms=(time.perf_counter() - t0) * 1e3)


@register("il")
def _il(**kw: Any) -> Planner:
    return ImitationPlanner("il", **kw)


@register("il_unimodal")
def _il_unimodal(**kw: Any) -> Planner:
    return ImitationPlanner("il_unimodal", **kw)
