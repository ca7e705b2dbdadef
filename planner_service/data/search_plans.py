"""What a search driver planned, beside what it did: training targets for expert iteration.

`p2dbm collect` writes, beside each episode's `<name>.scenes`, `<name>.targets`: the driver's
`encode_target` payload for every saved scene, in the same order. For a search planner
(`p2dbm_route`) a target carries the chosen candidate (`mode`), every candidate's value
(`mode_values`) and the planned ego trajectory (`plan` [T, 4]: x_m, y_m, yaw_rad, speed_mps in
the ego frame of the scene, one row every 0.5 s). The logged future says what the ego did; the
plan says what the search meant to do over the whole horizon, from this scene: the behaviour a
learned ego mode stands for.

Store fields (added to a sample only where the collection has targets files):
ego_plan [H, 4] in the units of `fut` (x/scale, y/scale, yaw, (v - v0)/scale; the ego's frame),
ego_plan_mask [H] (False where the driver gave no plan, or a held one);
ego_choice [2] int32: (the chosen candidate, the number of candidates) of a replan's answer,
(-1, 0) where there is none. Where the driver is the paper's planner on the model being trained
(`p2dbm`: its candidates are the model's K ego modes, in order), the chosen candidate is the
ego mode the search chose: `--ego-target choice` trains the ego's mode logits on it.
"""
from __future__ import annotations

from pathlib import Path

import msgpack
import numpy as np

from planner_service.model.config import FeatureConfig
from planner_service.wire import Scene, Target, decode_target

TARGETS_SUFFIX = ".targets"
EGO_TARGETS = ("logged", "plan", "choice")  # what the ego's modes are trained on (train --ego-target)
LOGIT_TARGET = "ego_logit_target"
"""Batch key (set by `ego_targets(..., "choice")`): the loss's target for the ego's mode logits."""


def targets_path(scenes_path: Path) -> Path:
    return Path(scenes_path).with_suffix(TARGETS_SUFFIX)


def has_targets(files: list[Path]) -> bool:
    """True if any episode of the list has a targets file (then every sample gets the fields)."""
    return any(targets_path(f).is_file() for f in files)


def read_targets(scenes_path: Path) -> list[Target] | None:
    """The targets beside an episode file, or None if it has none."""
    p = targets_path(scenes_path)
    if not p.is_file():
        return None
    with p.open("rb") as f:
        return [decode_target(b) for b in msgpack.Unpacker(f, raw=False, max_bin_len=1 << 24)]


def plan_future(scene: Scene, target: Target | None, fc: FeatureConfig) -> tuple[np.ndarray, np.ndarray]:
    """The target's plan as the ego's future in `fut` units: ([H, 4], mask [H]). Masked out
    where the target is not the answer to this scene or is a held plan (no candidate values:
    a replan's answer carries them), and beyond the plan's length."""
    H = fc.horizon
    fut, mask = np.zeros((H, 4), np.float32), np.zeros(H, bool)
    if target is None or target.seq != scene.seq or len(target.mode_values) == 0 or len(target.plan) == 0:
        return fut, mask
    n = min(H, len(target.plan))
    p = target.plan[:n].astype(np.float64)
    v0 = float(scene.ego_speed_mps)
    fut[:n] = np.stack([p[:, 0] / fc.scale_m, p[:, 1] / fc.scale_m, p[:, 2], (p[:, 3] - v0) / fc.scale_m], 1)
    mask[:n] = np.isfinite(fut[:n]).all(1)
    return fut, mask


def plan_choice(scene: Scene, target: Target | None) -> np.ndarray:
    """(chosen candidate, number of candidates) of the target if it is a replan's answer to this
    scene, else (-1, 0). -> [2] int32."""
    if target is None or target.seq != scene.seq or len(target.mode_values) == 0 or target.mode < 0:
        return np.array([-1, 0], np.int32)
    return np.array([int(target.mode), len(target.mode_values)], np.int32)


def ego_targets(batch: dict[str, np.ndarray], ego_target: str) -> dict[str, np.ndarray]:
    """A store batch with the ego's future (vehicle row 0) taken from the search's plan where
    it has one (`ego_target="plan"`); with "choice", the logged future and the search's chosen
    mode as the target of the ego's mode logits (batch[LOGIT_TARGET]: ego_choice, which the loss
    uses where the number of candidates is the model's K); unchanged for "logged" or a store
    without plans."""
    if ego_target not in EGO_TARGETS:
        raise ValueError(f"ego_target must be one of {', '.join(EGO_TARGETS)}, got {ego_target!r}")
    if ego_target == "choice":
        if "ego_choice" not in batch:
            raise ValueError("--ego-target choice: the sample store has no ego_choice (a collection without "
                             "targets files, or a store built before the field: delete it to rebuild)")
        return {**batch, LOGIT_TARGET: batch["ego_choice"]}
    if ego_target == "logged" or "ego_plan" not in batch:
        return batch
    has = batch["ego_plan_mask"].any(1)  # [B]
    fut, fm = batch["fut"].copy(), batch["fut_mask"].copy()
    fut[has, 0], fm[has, 0] = batch["ego_plan"][has], batch["ego_plan_mask"][has]
    return {**batch, "fut": fut, "fut_mask": fm}
