"""Synthetic scenes for tests and benchmarks (no SUMO).

`synthetic_scene`: one valid Scene with random content (codec, transport and planner tests).
`make_episode`: vehicles on straight or curved parallel lanes at constant speed, lane-centre
road points, the ego's route; `write_collection` writes them in the collection format of
`p2dbm collect` (DIR/{train,val}/<scenario>__s<seed>.scenes + DIR/manifest.json)."""
from __future__ import annotations

import json
import math
from pathlib import Path

import msgpack
import numpy as np

from planner_service.geometry import to_frame
from planner_service.wire import (CAPS, OBS_RADIUS_M, ROAD_RADIUS_M, ROAD_SPACING_M, ROUTE_SPACING_M, Caps, Scene,
                                  empty_scene, encode_scene)

STEP_M = 0.5  # lane polyline resolution


def synthetic_scene(run_id: str = "synthetic", seq: int = 0, vehicles: int = 50, road: int = 1000,
                    seed: int = 0, caps: Caps = CAPS) -> Scene:
    """A plausible, valid Scene with random content (tests and benchmarks; no SUMO needed).

    Vehicles are scattered within OBS_RADIUS_M of the ego, road points along a few straight
    lanes; every other block has a couple of rows."""
    rng = np.random.default_rng(seed)
    s = empty_scene(run_id, seq, caps)
    s.scenario, s.seed, s.t_s = "synthetic", seed, round(seq * s.dt_s, 6)
    v = s.vehicles
    v[:vehicles, 0:2] = rng.uniform(-OBS_RADIUS_M, OBS_RADIUS_M, (vehicles, 2)) * 0.7
    v[:vehicles, 2] = rng.uniform(-0.3, 0.3, vehicles)
    v[:vehicles, 3] = rng.uniform(0, 15, vehicles)
    v[:vehicles, 4:6] = (4.5, 1.8)
    v[:vehicles, 6] = 13.9
    v[0, 0:3] = 0.0
    s.vehicles_mask[:vehicles] = True
    s.vehicle_ids[:vehicles] = np.arange(vehicles, dtype=np.int32)
    r = s.road
    lane = np.arange(road) % 4
    r[:road, 0] = (np.arange(road) // 4) * ROAD_SPACING_M / 2 - ROAD_RADIUS_M
    r[:road, 1] = (lane - 1.5) * 3.2
    r[:road, 3] = 3.2
    r[:road, 5] = lane < 3
    r[:road, 6] = lane > 0
    r[:road, 7] = 13.9
    s.road_mask[:road] = True
    for block, n in (("lights", 1), ("stops", 1), ("pedestrians", 2), ("route", 20)):
        a = getattr(s, block)
        a[:n, 0] = np.arange(1, n + 1) * ROUTE_SPACING_M
        a[:n, 3:] = 1.0
        getattr(s, block + "_mask")[:n] = True
    s.goal[:] = (40.0, 0.0, 0.0)
    s.ego_world[:] = (100.0, 50.0, 0.5, float(v[0, 3]))
    return s


def _lanes(rng: np.random.Generator, n: int, length_m: float = 500.0) -> list[np.ndarray]:
    """n parallel lanes 3.5 m apart, constant curvature; each [S, 3] (x, y, yaw) every STEP_M."""
    kappa = rng.uniform(-1 / 80, 1 / 80) if rng.random() < 0.7 else 0.0
    h0 = rng.uniform(-math.pi, math.pi)
    s = np.arange(0, length_m, STEP_M)
    yaw = h0 + kappa * s
    base = np.stack([np.cumsum(np.cos(yaw)) * STEP_M, np.cumsum(np.sin(yaw)) * STEP_M], -1)
    base += rng.uniform(-300, 300, 2)
    normal = np.stack([-np.sin(yaw), np.cos(yaw)], -1)
    return [np.concatenate([base + normal * 3.5 * k, yaw[:, None]], -1) for k in range(n)]


def _pose_at(lane: np.ndarray, s: float) -> np.ndarray | None:
    i = int(round(s / STEP_M))
    return lane[i] if 0 <= i < len(lane) else None


def _to_ego(xy: np.ndarray, yaw: np.ndarray, ego: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return to_frame(xy, yaw, ego[:2], float(ego[2]))


def make_episode(seed: int, n_scenes: int = 20, step_s: float = 0.5, n_lanes: int | None = None,
                 n_vehicles: int | None = None, scenario: str = "synthetic") -> list[Scene]:
    rng = np.random.default_rng(seed)
    lanes = _lanes(rng, n_lanes or int(rng.integers(1, 4)))
    nv = n_vehicles if n_vehicles is not None else int(rng.integers(3, 12))
    # (lane, s0, speed); vehicle 0 is the ego on lane 0
    agents = [(0, 100.0, rng.uniform(5, 14))]
    for _ in range(nv):
        agents.append((int(rng.integers(len(lanes))), rng.uniform(40, 180), rng.uniform(3, 15)))
    road = np.concatenate([lane[:: int(4 / STEP_M)] for lane in lanes])
    scenes = []
    for t in range(n_scenes):
        ts = t * step_s
        poses = [_pose_at(lanes[l], s0 + v * ts) for l, s0, v in agents]
        ego = poses[0]
        if ego is None:
            break
        sc = empty_scene(f"{scenario}-{seed}", t)
        sc.t_s, sc.scenario, sc.seed = ts, scenario, seed
        sc.ego_world = np.array([ego[0], ego[1], ego[2], agents[0][2]], np.float64)
        rows = []
        for vid, (p, (_, _, v)) in enumerate(zip(poses, agents)):
            if p is None or math.hypot(p[0] - ego[0], p[1] - ego[1]) > OBS_RADIUS_M:
                continue
            xy, yaw = _to_ego(p[None, :2], np.array([p[2]]), ego)
            rows.append((vid, [xy[0, 0], xy[0, 1], yaw[0], v, 4.5, 1.8, 15.0]))
        rows = rows[: CAPS.vehicles]
        for r, (vid, vals) in enumerate(rows):
            sc.vehicles[r], sc.vehicles_mask[r], sc.vehicle_ids[r] = vals, True, vid
        sc.vehicles[0, :3] = 0.0
        d = np.hypot(*(road[:, :2] - ego[:2]).T)
        near = np.argsort(d)[: CAPS.road]
        near = near[d[near] <= ROAD_RADIUS_M]
        xy, yaw = _to_ego(road[near, :2], road[near, 2], ego)
        sc.road[: len(near), :3] = np.concatenate([xy, yaw[:, None]], 1)
        sc.road[: len(near), 3], sc.road[: len(near), 7] = 3.5, 15.0
        sc.road_mask[: len(near)] = True
        s_ego = agents[0][1] + agents[0][2] * ts
        ahead = [_pose_at(lanes[0], s_ego + 2.0 * k) for k in range(CAPS.route)]
        ahead = np.array([a for a in ahead if a is not None])
        if len(ahead):
            xy, yaw = _to_ego(ahead[:, :2], ahead[:, 2], ego)
            sc.route[: len(ahead), :3] = np.concatenate([xy, yaw[:, None]], 1)
            sc.route[: len(ahead), 3] = 3.5
            sc.route_mask[: len(ahead)] = True
            sc.goal[:] = sc.route[len(ahead) - 1, :3]
        scenes.append(sc)
    return scenes


def write_collection(root: Path, train_seeds: range, val_seeds: range, n_scenes: int = 20) -> Path:
    """Write the `p2dbm collect` format under root; returns root."""
    root = Path(root)
    counts = {}
    for split, seeds in (("train", train_seeds), ("val", val_seeds)):
        (root / split).mkdir(parents=True, exist_ok=True)
        n = 0
        for seed in seeds:
            eps = make_episode(seed, n_scenes)
            with open(root / split / f"synthetic__s{seed}.scenes", "wb") as f:
                for sc in eps:
                    f.write(msgpack.packb(encode_scene(sc), use_bin_type=True))  # a bin per scene
            n += len(eps)
        counts[split] = n
    manifest = {"command": "tests/synthetic.py", "seeds": {"train": [train_seeds.start, train_seeds.stop],
                "val": [val_seeds.start, val_seeds.stop]}, "counts": counts}
    (root / "manifest.json").write_text(json.dumps(manifest, indent=1))
    return root
