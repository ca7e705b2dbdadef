"""Raw world state -> Scene (ego frame, padded, masked). Pure numpy, no SUMO.

Selection rules (reference §1.3): vehicles within OBS_RADIUS_M of the ego (centre to centre);
if more than the cap, those with the smallest "biased" distance are kept, where the
longitudinal offset of vehicles behind the ego counts three times (vehicles ahead matter
more). Road points within ROAD_RADIUS_M, nearest first. Route points from the ego's progress
point forward. Lights, stops and pedestrians within OBS_RADIUS_M, nearest first.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from bridge.roadmap import RoadMap, RoutePath
from planner_service.geometry import to_frame
from planner_service.wire import CAPS, OBS_RADIUS_M, ROAD_RADIUS_M, Caps, Scene, empty_scene

BACKWARD_BIAS = 3.0


@dataclass
class IdTable:
    """Stable integer ids per run: the ego is 0, others numbered in order of first sight."""

    ids: dict[str, int] = field(default_factory=dict)

    def get(self, sumo_id: str, is_ego: bool = False) -> int:
        if is_ego:
            return 0
        if sumo_id not in self.ids:
            self.ids[sumo_id] = len(self.ids) + 1
        return self.ids[sumo_id]


@dataclass
class RawState:
    """World-frame inputs of one tick. Vehicle arrays [N] with the ego at index 0."""

    t_s: float
    veh_ids: list[str]
    veh: np.ndarray  # [N, 7] x, y, yaw, speed, length, width, speed_limit (world frame)
    pedestrians: np.ndarray = field(default_factory=lambda: np.zeros((0, 6)))  # [P, 6] world
    light_states: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))  # [L, 3] red, yellow, green of roadmap.lights


def _fill(dst: np.ndarray, mask: np.ndarray, rows: np.ndarray) -> None:
    n = min(len(rows), len(dst))
    dst[:n] = rows[:n]
    mask[:n] = True


def select_vehicles(local_xy: np.ndarray, cap: int) -> np.ndarray:
    """Indices of the vehicles to keep (ego first), given their ego-frame positions [N, 2]."""
    dist = np.hypot(local_xy[:, 0], local_xy[:, 1])
    within = np.flatnonzero(dist <= OBS_RADIUS_M)
    biased = np.hypot(np.where(local_xy[:, 0] < 0, BACKWARD_BIAS * local_xy[:, 0], local_xy[:, 0]), local_xy[:, 1])
    order = within[np.argsort(biased[within], kind="stable")]
    order = np.concatenate([[0], order[order != 0]])
    return order[:cap]


def build_scene(run_id: str, seq: int, raw: RawState, roadmap: RoadMap, route: RoutePath, progress: int,
                goal_xy: tuple[float, float], ids: IdTable, scenario: str = "", seed: int = 0,
                dt_s: float = 0.1, caps: Caps = CAPS) -> Scene:
    """Assemble the Scene of one tick; `progress` is the ego's index on `route`."""
    s = empty_scene(run_id, seq, caps)
    s.t_s, s.scenario, s.seed, s.dt_s = float(raw.t_s), scenario, int(seed), float(dt_s)
    ex, ey, eyaw, ev = (float(v) for v in raw.veh[0, :4])
    origin = np.array([ex, ey])
    s.ego_world[:] = (ex, ey, eyaw, ev)

    # vehicles
    lxy, lyaw = to_frame(raw.veh[:, :2], raw.veh[:, 2], origin, eyaw)
    keep = select_vehicles(lxy, caps.vehicles)
    rows = np.concatenate([lxy[keep], lyaw[keep, None], raw.veh[keep, 3:7]], 1)
    rows[0, :3] = 0.0
    _fill(s.vehicles, s.vehicles_mask, rows)
    s.vehicle_ids[: len(keep)] = [ids.get(raw.veh_ids[i], is_ego=(i == 0)) for i in keep]

    # road points
    idx = roadmap.query(ex, ey, ROAD_RADIUS_M)[: caps.road]
    rxy, ryaw = to_frame(roadmap.xy[idx], roadmap.yaw[idx], origin, eyaw)
    rows = np.stack([rxy[:, 0], rxy[:, 1], ryaw, roadmap.width[idx], roadmap.in_junction[idx],
                     roadmap.can_left[idx], roadmap.can_right[idx], roadmap.speed[idx]], 1)
    _fill(s.road, s.road_mask, rows)

    # route ahead
    sl = slice(progress, progress + caps.route)
    qxy, qyaw = to_frame(route.xy[sl], route.yaw[sl], origin, eyaw)
    _fill(s.route, s.route_mask, np.concatenate([qxy, qyaw[:, None], route.width[sl, None]], 1))

    # goal
    gxy, _ = to_frame(np.asarray([goal_xy], float), np.zeros(1), origin, eyaw)
    s.goal[:2] = gxy[0]
    s.goal[2] = 0.0

    # lights / stops / pedestrians within the observation radius, nearest first
    def near(boxes: np.ndarray, extra: np.ndarray | None = None) -> np.ndarray:
        if len(boxes) == 0:
            return np.zeros((0, boxes.shape[1] + (0 if extra is None else extra.shape[1])))
        bxy, byaw = to_frame(boxes[:, :2], boxes[:, 2], origin, eyaw)
        d = np.hypot(bxy[:, 0], bxy[:, 1])
        order = np.argsort(d, kind="stable")
        order = order[d[order] <= OBS_RADIUS_M]
        out = np.concatenate([bxy, byaw[:, None], boxes[:, 3:]] + ([] if extra is None else [extra]), 1)
        return out[order]

    if len(roadmap.light_boxes):
        _fill(s.lights, s.lights_mask, near(roadmap.light_boxes, raw.light_states.reshape(-1, 3)))
    _fill(s.stops, s.stops_mask, near(roadmap.stop_boxes))
    if len(raw.pedestrians):
        _fill(s.pedestrians, s.pedestrians_mask, near(raw.pedestrians[:, [0, 1, 2, 4, 5]], raw.pedestrians[:, 3:4])[:, [0, 1, 2, 5, 3, 4]])
    return s
