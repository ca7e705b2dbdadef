"""Reading `p2dbm collect` output and turning an episode into training samples.

A collection is DIR/{train,val}/<scenario>__s<seed>.scenes (concatenated msgpack `bin`
objects, each an `encode_scene` payload, one every 0.5 s) plus DIR/manifest.json.
"""
from __future__ import annotations

import hashlib
from pathlib import Path
from typing import Iterator

import msgpack
import numpy as np

from planner_service.model.config import FeatureConfig
from planner_service.model.features import featurize_scene
from planner_service.data.search_plans import plan_choice, plan_future
from planner_service.wire import Scene, Target, decode_scene, wrap_angle

SPLITS = ("train", "val")


class DataError(ValueError):
    """A collection directory that is missing or malformed (a user can fix it)."""


def episode_files(root: Path, split: str) -> list[Path]:
    d = Path(root) / split
    if not d.is_dir():
        raise DataError(f"{d} does not exist: expected the output of `p2dbm collect --out {root}`")
    files = sorted(d.glob("*.scenes"))
    if not files:
        raise DataError(f"{d} holds no *.scenes episode files")
    return files


def manifest_hash(root: Path) -> str:
    """sha256 of DIR/manifest.json (data provenance for checkpoints); '' if there is none."""
    p = Path(root) / "manifest.json"
    return hashlib.sha256(p.read_bytes()).hexdigest() if p.is_file() else ""


def data_fingerprint(root: Path) -> str:
    """sha256 of the episode files' names and sizes, both splits: equal for a collection
    regenerated with the same seeds (episodes are deterministic), unlike the manifest, which
    records the command and the outcomes of the last invocation."""
    h = hashlib.sha256()
    for split in SPLITS:
        d = Path(root) / split
        for f in sorted(d.glob("*.scenes")) if d.is_dir() else []:
            h.update(f"{split}/{f.name} {f.stat().st_size}\n".encode())
    return h.hexdigest()


def raw_payloads(path: Path) -> Iterator[bytes]:
    with open(path, "rb") as f:
        for obj in msgpack.Unpacker(f, raw=False, max_bin_len=1 << 26):
            if not isinstance(obj, (bytes, bytearray)):
                raise DataError(f"{path}: expected msgpack bin objects (encode_scene payloads)")
            yield obj


def read_episode(path: Path) -> list[Scene]:
    try:
        return [decode_scene(b) for b in raw_payloads(path)]
    except (ValueError, msgpack.UnpackException) as e:
        raise DataError(f"{path}: not a valid episode file ({e})") from None


def _world(poses: np.ndarray, ego_world: np.ndarray) -> np.ndarray:
    """Ego-frame (x, y, yaw) rows -> world frame, float64."""
    c, s = np.cos(ego_world[2]), np.sin(ego_world[2])
    x, y = poses[:, 0].astype(np.float64), poses[:, 1].astype(np.float64)
    return np.stack([ego_world[0] + c * x - s * y, ego_world[1] + s * x + c * y, ego_world[2] + poses[:, 2]], -1)


def futures(scenes: list[Scene], i: int, ids: np.ndarray, fc: FeatureConfig) -> tuple[np.ndarray, np.ndarray]:
    """The next `fc.horizon` steps of the vehicles `ids` (-1 = padding) of scene i, each in its
    own frame at scene i: fut [A, H, 4] = (x/scale, y/scale, yaw, (v - v0)/scale), mask [A, H].
    A vehicle counts at a step only if present in that scene (so one that leaves the ego's
    50 m is masked from then on); future scenes are matched by time, not by position."""
    A, H = len(ids), fc.horizon
    fut, mask = np.zeros((A, H, 4), np.float32), np.zeros((A, H), bool)
    cur = scenes[i]
    rows = {int(v): r for r, v in enumerate(cur.vehicle_ids) if cur.vehicles_mask[r]}
    valid = [a for a, v in enumerate(ids) if v >= 0 and int(v) in rows]
    if not valid:
        return fut, mask
    cur_rows = np.array([rows[int(ids[a])] for a in valid])
    p0 = _world(cur.vehicles[cur_rows, :3], cur.ego_world)
    v0 = cur.vehicles[cur_rows, 3].astype(np.float64)
    by_time = {round(s.t_s / fc.step_s): j for j, s in enumerate(scenes)}
    k0 = round(cur.t_s / fc.step_s)
    c, s = np.cos(p0[:, 2]), np.sin(p0[:, 2])
    for h in range(H):
        j = by_time.get(k0 + h + 1)
        if j is None or abs(scenes[j].t_s - cur.t_s - (h + 1) * fc.step_s) > 0.05:
            continue
        sc = scenes[j]
        rj = {int(v): r for r, v in enumerate(sc.vehicle_ids) if sc.vehicles_mask[r]}
        for n, a in enumerate(valid):
            r = rj.get(int(ids[a]))
            if r is None:
                continue
            p = _world(sc.vehicles[r : r + 1, :3], sc.ego_world)[0]
            dx, dy = p[0] - p0[n, 0], p[1] - p0[n, 1]
            fut[a, h] = (( c[n] * dx + s[n] * dy) / fc.scale_m, (-s[n] * dx + c[n] * dy) / fc.scale_m,
                         wrap_angle(p[2] - p0[n, 2]), (sc.vehicles[r, 3] - v0[n]) / fc.scale_m)
            mask[a, h] = True
    return fut, mask


def episode_samples(scenes: list[Scene], fc: FeatureConfig,
                    targets: list[Target | None] | None = None) -> Iterator[dict[str, np.ndarray]]:
    """Every scene with at least one future step of any vehicle -> features + fut + fut_mask;
    with `targets` (the driver's answer to each scene, None where it has none) also ego_plan,
    ego_plan_mask and ego_choice (data/search_plans.py)."""
    for i in range(len(scenes)):
        feats = featurize_scene(scenes[i], fc)
        fut, fm = futures(scenes, i, feats["veh_ids"], fc)
        if fm.any():
            feats["fut"], feats["fut_mask"] = fut, fm
            if targets is not None:
                t = targets[i] if i < len(targets) else None
                feats["ego_plan"], feats["ego_plan_mask"] = plan_future(scenes[i], t, fc)
                feats["ego_choice"] = plan_choice(scenes[i], t)
            yield feats
