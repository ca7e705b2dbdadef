import math

import numpy as np
import pytest

import sumo_scenarios
from bridge.roadmap import RoadMap, RoutePath
from bridge.scene_builder import IdTable, RawState, build_scene, select_vehicles
from planner_service.wire import CAPS, col, decode_scene, encode_scene


@pytest.fixture(scope="module")
def roadmap():
    return RoadMap.load(sumo_scenarios.load("onramp_short").net_file)


def straight_route(x0, y0, yaw, n=200):
    s = np.arange(n) * 2.0
    xy = np.stack([x0 + s * math.cos(yaw), y0 + s * math.sin(yaw)], 1)
    return RoutePath(xy=xy, yaw=np.full(n, yaw), width=np.full(n, 3.5), s=s)


def raw(ego, others, ids=None):
    rows = [list(ego) + [4.5, 1.8, 27.0]] + [list(o) + [4.5, 1.8, 27.0] for o in others]
    return RawState(t_s=1.0, veh_ids=ids or ["ego"] + [f"v{i}" for i in range(len(others))], veh=np.array(rows, float))


def test_frame_transform_and_masks(roadmap):
    ego = (100.0, 50.0, math.pi / 2, 10.0)  # heading north
    others = [(100.0, 60.0, math.pi / 2, 8.0),  # 10 m ahead
              (95.0, 50.0, math.pi, 3.0),  # 5 m to the west = to the ego's left
              (100.0, 120.0, 0.0, 1.0)]  # 70 m away: dropped
    s = build_scene("r", 3, raw(ego, others), roadmap, straight_route(100, 50, math.pi / 2), 0, (100.0, 150.0), IdTable())
    V = s.vehicles
    assert s.num_vehicles == 3 and s.vehicles_mask[:3].all() and not s.vehicles_mask[3:].any()
    assert np.allclose(V[0, :3], 0) and V[0, col("vehicles", "speed_mps")] == pytest.approx(10.0)
    # nearest first: the car 5 m to the left, then the one 10 m ahead
    assert np.allclose(V[1, :3], [0.0, 5.0, math.pi / 2], atol=1e-5)  # facing west = +90 deg from north
    assert np.allclose(V[2, :3], [10.0, 0.0, 0.0], atol=1e-5)
    assert V[2, col("vehicles", "speed_mps")] == pytest.approx(8.0)
    assert (V[3:] == 0).all() and (s.vehicle_ids[3:] == -1).all()
    assert np.allclose(s.goal[:2], [100.0, 0.0], atol=1e-4)
    assert np.allclose(s.route[0, :3], [0.0, 0.0, 0.0], atol=1e-5) and s.route_mask.sum() == CAPS.route
    assert np.allclose(s.ego_world, ego)
    # the scene satisfies its own wire contract
    back = decode_scene(encode_scene(s))
    assert np.array_equal(back.vehicles, s.vehicles) and back.seq == 3


def test_road_points_nearest_first_within_radius(roadmap):
    x, y = roadmap.xy[len(roadmap.xy) // 2]
    s = build_scene("r", 0, raw((x, y, 0.0, 0.0), []), roadmap, straight_route(x, y, 0.0), 0, (x + 100, y), IdTable())
    pts = s.road[s.road_mask]
    d = np.hypot(pts[:, 0], pts[:, 1])
    assert len(pts) > 20 and (np.diff(d) >= -1e-4).all() and d.max() <= 100.0 + 1e-3
    assert set(np.unique(pts[:, col("road", "in_junction")])) <= {0.0, 1.0}
    assert (pts[:, col("road", "lane_width_m")] > 2.0).all()


def test_ids_are_stable_across_ticks(roadmap):
    table = IdTable()
    route = straight_route(0, 0, 0)
    a = build_scene("r", 0, raw((0, 0, 0, 5), [(10, 0, 0, 5), (20, 0, 0, 5)], ["ego", "a", "b"]), roadmap, route, 0, (90, 0), table)
    b = build_scene("r", 1, raw((0, 0, 0, 5), [(20, 0, 0, 5), (10, 0, 0, 5)], ["ego", "b", "a"]), roadmap, route, 0, (90, 0), table)
    ida = dict(zip(a.vehicles[:3, 0].round(3), a.vehicle_ids[:3]))
    idb = dict(zip(b.vehicles[:3, 0].round(3), b.vehicle_ids[:3]))
    assert ida == idb and ida[0.0] == 0


def test_cap_keeps_ego_first_and_prefers_vehicles_ahead():
    rng = np.random.default_rng(0)
    ahead = np.stack([rng.uniform(1, 40, 80), rng.uniform(-10, 10, 80)], 1)
    behind = np.stack([rng.uniform(-40, -1, 80), rng.uniform(-10, 10, 80)], 1)
    xy = np.concatenate([[[0.0, 0.0]], ahead, behind])
    keep = select_vehicles(xy, 100)
    assert keep[0] == 0 and len(keep) == 100
    assert (xy[keep[1:], 0] > 0).sum() > (xy[keep[1:], 0] < 0).sum()
