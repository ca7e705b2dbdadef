"""The one featurizer: Scene(s) -> the model's input arrays. Training and inference both call it.

Every output array is in the **ego frame of its scene** (as the Scene itself), with distances,
sizes and speeds divided by `FeatureConfig.scale_m` (50, as the paper). The model reads only
relative poses built from columns 0-2 (x, y, yaw) and the non-pose columns; it never reads
`ego_world`.

Output of `featurize` (numpy, B scenes):
  veh     [B, A, 7]  x, y, yaw, speed, length, width, speed_limit   (A = max_vehicles)
  road    [B, R, 9]  x, y, yaw, lane_width, in_junction, can_left, can_right, speed_limit,
                     unobserved (1 if the point is > radius from the ego; reference 2.2)
  lights  [B, L, 8], stops [B, S, 5], peds [B, P, 6], route [B, Q, 4] (wire column order)
  <name>_mask [B, N] bool; veh_ids [B, A] int64 (-1 = padding; for tracking, not the model)
Valid rows come first in every block (the ego is row 0), so a batch can be trimmed to the
longest valid prefix (`trim`).
"""
from __future__ import annotations

from typing import Sequence

import numpy as np

from planner_service.model.config import FeatureConfig
from planner_service.wire import Scene, col

# columns divided by scale_m, per block (x and y always)
_SCALED = {
    "vehicles": ("x_m", "y_m", "speed_mps", "length_m", "width_m", "speed_limit_mps"),
    "road": ("x_m", "y_m", "lane_width_m", "speed_limit_mps"),
    "lights": ("x_m", "y_m", "length_m", "width_m"),
    "stops": ("x_m", "y_m", "length_m", "width_m"),
    "pedestrians": ("x_m", "y_m", "speed_mps", "length_m", "width_m"),
    "route": ("x_m", "y_m", "lane_width_m"),
}
# feature name -> Scene block
BLOCK_OF = {"veh": "vehicles", "road": "road", "lights": "lights", "stops": "stops",
            "peds": "pedestrians", "route": "route"}
FEATURE_DIMS = {"veh": 7, "road": 9, "lights": 8, "stops": 5, "peds": 6, "route": 4}
TOKEN_NAMES = ("veh", "road", "lights", "stops", "peds", "route")


def _normalise(block: str, a: np.ndarray, scale: float) -> np.ndarray:
    a = a.astype(np.float32, copy=True)
    for name in _SCALED[block]:
        a[:, col(block, name)] /= scale
    return a


def _to_frame(xy: np.ndarray, pose: np.ndarray) -> np.ndarray:
    """Points [N, 2] into the frame of pose (x, y, yaw)."""
    c, s = np.cos(pose[2]), np.sin(pose[2])
    d = xy - pose[:2]
    return np.stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]], -1)


def _select_vehicles(scene: Scene, cap: int) -> np.ndarray:
    """Indices of kept vehicles: the ego, then the others by distance to it."""
    v = scene.vehicles
    valid = np.flatnonzero(scene.vehicles_mask)
    others = valid[valid != 0]
    d = np.hypot(*(v[others, :2] - v[0, :2]).T)
    return np.concatenate([[0], others[np.argsort(d, kind="stable")]])[:cap].astype(np.int64)


def _select_road(road_xy: np.ndarray, veh_xy: np.ndarray, fc: FeatureConfig) -> np.ndarray:
    """The union of every vehicle's `road_neighbours` nearest points, at most `max_road`,
    keeping first the points that are nearest to some vehicle (by rank)."""
    if len(road_xy) <= fc.max_road:
        order = np.argsort(np.hypot(*(road_xy - veh_xy[0]).T), kind="stable")
        return order
    d = np.linalg.norm(road_xy[None] - veh_xy[:, None], axis=-1)  # [A, R]
    k = min(fc.road_neighbours, len(road_xy))
    near = np.argpartition(d, k - 1, axis=1)[:, :k]  # [A, k]
    rank = np.full(len(road_xy), np.inf)
    ranks = np.argsort(np.argsort(np.take_along_axis(d, near, 1), axis=1), axis=1)
    np.minimum.at(rank, near.ravel(), ranks.ravel())
    chosen = np.flatnonzero(np.isfinite(rank))
    chosen = chosen[np.lexsort((np.hypot(*(road_xy[chosen] - veh_xy[0]).T), rank[chosen]))]
    return chosen[: fc.max_road]


def _select_route(route: np.ndarray, ego: np.ndarray, fc: FeatureConfig) -> np.ndarray:
    """Route points ahead of the ego within the radius, every route_stride-th of the nearest
    (reference 1.4 keeps 2 points; we keep route_points)."""
    local = _to_frame(route[:, :2], ego)
    d = np.hypot(*local.T)
    ahead = np.flatnonzero((local[:, 0] >= 0) & (d <= fc.radius_m))
    ahead = ahead[np.argsort(d[ahead], kind="stable")]
    if len(ahead) == 0:
        return ahead
    picks = np.minimum(np.arange(1, fc.route_points + 1) * fc.route_stride - 1, len(ahead) - 1)
    return ahead[np.unique(picks)]


def featurize_scene(scene: Scene, fc: FeatureConfig = FeatureConfig()) -> dict[str, np.ndarray]:
    """One Scene -> unbatched feature arrays (see the module docstring)."""
    out: dict[str, np.ndarray] = {}
    vi = _select_vehicles(scene, fc.max_vehicles)
    ego = scene.vehicles[0, :3].astype(np.float64)
    veh_xy = scene.vehicles[vi, :2].astype(np.float64)
    sel = {"veh": vi}
    rv = np.flatnonzero(scene.road_mask)
    sel["road"] = rv[_select_road(scene.road[rv, :2].astype(np.float64), veh_xy, fc)] if len(rv) else rv
    qv = np.flatnonzero(scene.route_mask)
    sel["route"] = qv[_select_route(scene.route[qv].astype(np.float64), ego, fc)] if len(qv) else qv
    for name in ("lights", "stops", "peds"):
        sel[name] = np.flatnonzero(getattr(scene, BLOCK_OF[name] + "_mask"))
    caps = {"veh": fc.max_vehicles, "road": fc.max_road, "route": fc.route_points}
    for name, idx in sel.items():
        block = BLOCK_OF[name]
        src = getattr(scene, block)
        cap = caps.get(name, src.shape[0])
        idx = idx[:cap]
        arr = np.zeros((cap, FEATURE_DIMS[name]), np.float32)
        rows = _normalise(block, src[idx], fc.scale_m)
        if name == "road":
            far = np.hypot(*(src[idx, :2] - ego[:2]).T) > fc.radius_m
            rows = np.concatenate([rows, far[:, None].astype(np.float32)], 1)
        arr[: len(idx)] = rows
        mask = np.zeros(cap, bool)
        mask[: len(idx)] = True
        out[name], out[name + "_mask"] = arr, mask
    ids = np.full(fc.max_vehicles, -1, np.int64)
    ids[: len(vi)] = scene.vehicle_ids[vi]
    out["veh_ids"] = ids
    return out


def featurize(scenes: Sequence[Scene], fc: FeatureConfig = FeatureConfig()) -> dict[str, np.ndarray]:
    """Scenes -> batched feature arrays [B, ...] (see the module docstring)."""
    per = [featurize_scene(s, fc) for s in scenes]
    return {k: np.stack([p[k] for p in per]) for k in per[0]}


def trim(batch: dict, names: Sequence[str] = TOKEN_NAMES) -> dict:
    """Cut every block of a batch to its longest valid prefix (at least 1 row): padding
    columns cost nothing then (reference 1.3). Works on numpy arrays and torch tensors."""
    out = dict(batch)
    for name in names:
        m = batch[name + "_mask"]
        n = max(int(m.sum(1).max()), 1)  # valid rows are a prefix of every row
        out[name], out[name + "_mask"] = batch[name][:, :n], m[:, :n]
        if name == "veh":
            for k in ("veh_ids", "fut", "fut_mask"):
                if k in batch:
                    out[k] = batch[k][:, :n]
    return out


def to_tensors(batch: dict, device: str = "cpu") -> dict:
    """numpy feature batch -> torch tensors, trimmed to the valid prefix of each block."""
    import torch  # lazy: featurizing (p2dbm dataset, the sample store) runs without torch

    return trim({k: torch.as_tensor(v, device=device) for k, v in batch.items()})
