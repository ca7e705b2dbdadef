"""Learned imitation planners (reference 5: multimodal and unimodal IL baselines), and the
one loaded model per process that every learned planner shares.

One forward pass of the forecasting model; the ego mode with the highest logit; its first
waypoint (0.5 s ahead, in the ego frame) is the Target, speed = current + its first Δspeed.
torch is imported only when a planner is built.
"""
from __future__ import annotations

import hashlib
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from planner_service.model.features import featurize, to_tensors
from planner_service.planners import register
from planner_service.planners.base import Planner
from planner_service.planners.options import Option, OptionSet
from planner_service.wire import Scene, Target

CHECKPOINT_DIR = Path(__file__).resolve().parents[1] / "checkpoints"
DEFAULT_CHECKPOINTS = {"il": "cpu_multimodal.pt", "il_unimodal": "cpu_unimodal.pt"}


@dataclass(frozen=True)
class LoadedModel:
    """A checkpoint loaded once per process. The model (eval mode, no gradients) is shared
    read-only by every planner built from the same file, across runs and worker threads;
    what is per run (random generator, held plan) stays in the planner."""

    model: Any  # planner_service.model.network.P2DBM
    meta: dict[str, Any]
    sha256: str  # of the file's bytes, as read
    path: Path


_LOADED: dict[tuple[str, int, int], LoadedModel] = {}
_LOADED_LOCK = threading.Lock()


def checkpoint_path(checkpoint: str | Path | None, default: Path) -> Path:
    """The checkpoint a planner was given: `default` for None; a bare file name that is not a
    file here is looked up among the shipped checkpoints (`checkpoint=cpu_unimodal.pt`)."""
    if not checkpoint:
        return default
    path = Path(checkpoint)
    if not path.is_file() and path.parent == Path(".") and (CHECKPOINT_DIR / path).is_file():
        return CHECKPOINT_DIR / path
    return path


def load_model(path: str | Path) -> LoadedModel:
    """The checkpoint at `path`, read, hashed and built once per process (a file rewritten in
    place, with a new mtime or size, is loaded again). CheckpointError (a ValueError) if it is
    missing or corrupt."""
    from planner_service.model import checkpoint as ckpt  # torch: loaded only when a planner is built

    path = Path(path)
    if not path.is_file():
        ckpt.load(path)  # raises the CheckpointError that says what to do
    st = path.stat()
    key = (str(path.resolve()), st.st_mtime_ns, st.st_size)
    with _LOADED_LOCK:
        if key not in _LOADED:
            data = path.read_bytes()
            model, meta = ckpt.load(path, data=data)
            model.requires_grad_(False)
            _LOADED[key] = LoadedModel(model, meta, hashlib.sha256(data).hexdigest(), path)
        return _LOADED[key]


def load_variant(checkpoint: str | Path | None, default: Path, variant: str, planner: str) -> tuple[Path, LoadedModel]:
    """The checkpoint a planner was given (`checkpoint_path`), loaded; ValueError naming the
    file if its model is not the `variant` the planner needs."""
    path = checkpoint_path(checkpoint, default)
    loaded = load_model(path)  # read, hashed and built once per process, shared read-only
    if loaded.model.cfg.variant != variant:
        raise ValueError(f"{path}: the {planner} planner needs a {variant} checkpoint, got {loaded.model.cfg.variant}")
    return path, loaded


class ImitationPlanner(Planner):
    """The most likely ego mode, one pass a tick: its first waypoint (0.5 s ahead) is the target.
    `speed_step`: the mode's step whose speed is the target speed (0 = at 0.5 s, the default;
    1 = at 1 s, ...): a mode that pulls away from a standstill is slow at its first step."""

    def __init__(self, name: str, checkpoint: str | Path | None = None, speed_step: int = 0):
        if not 0 <= int(speed_step) < 8:
            raise ValueError(f"speed_step must be in 0..7 (a step of the 8-step horizon), got {speed_step}")
        self.speed_step = int(speed_step)
        import torch  # torch: loaded only when a planner is built

        self.name = name
        self.path = checkpoint_path(checkpoint, CHECKPOINT_DIR / DEFAULT_CHECKPOINTS[name])
        loaded = load_model(self.path)
        self.model, self.meta, self.sha256 = loaded.model, loaded.meta, loaded.sha256
        self._torch = torch

    def info(self) -> dict[str, Any]:
        return {"planner": self.name, "model": f"P2DBM {self.model.cfg.variant}", "checkpoint": str(self.path),
                "checkpoint_sha256": self.sha256, "config": self.meta.get("model", {}),
                "git_commit": self.meta.get("git_commit", "")}

    def plan(self, scene: Scene) -> Target:
        t0 = time.perf_counter()
        scale = self.model.fc.scale_m
        with self._torch.no_grad():
            pred = self.model(to_tensors(featurize([scene], self.model.fc)))
        logits = pred.logits[0, 0]  # [K] the ego's modes
        k = int(logits.argmax())
        traj = pred.mean[0, 0, k].double().numpy()  # [H, 4] in the ego frame (ego = vehicle 0)
        v0 = scene.ego_speed_mps
        plan = np.stack([traj[:, 0] * scale, traj[:, 1] * scale, traj[:, 2], v0 + traj[:, 3] * scale], 1)
        x, y, yaw, _ = plan[0]
        speed = plan[min(self.speed_step, len(plan) - 1), 3]
        return Target(scene.run_id, scene.seq, float(x), float(y), float(yaw), float(max(speed, 0.0)), mode=k,
                      mode_values=logits.softmax(-1).numpy().astype(np.float32), plan=plan.astype(np.float32),
                      compute_ms=(time.perf_counter() - t0) * 1e3)


def _il_options() -> OptionSet:
    return OptionSet({"speed_step": Option("speed_step", "int", 0, lo=0, hi=7)}, checkpoint=True)  # as ImitationPlanner


def _no_options() -> OptionSet:
    return OptionSet({}, checkpoint=True)


@register("il", options=_il_options)
def _il(**kw: Any) -> Planner:
    return ImitationPlanner("il", **kw)


@register("il_unimodal", options=_il_options)
def _il_unimodal(**kw: Any) -> Planner:
    return ImitationPlanner("il_unimodal", **kw)


@register("plant", options=_no_options)
def _plant(**kw: Any) -> Planner:
    """PlanT (Renz et al. 2022), the paper's sixth baseline: an object-level transformer trained
    by imitation (planner_service/plant/); checkpoint: planner_service/checkpoints/plant.pt."""
    from planner_service.plant.planner import make_plant  # lazy: torch, only when the planner is built

    return make_plant(**kw)
