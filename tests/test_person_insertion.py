"""SUMO inserts a person at its departure position without looking at the ego (which it only
moves there): a person appearing on the ego is removed as it appears; others are kept."""
import math
from pathlib import Path

import pytest

import sumo_scenarios
from bridge import traffic
from bridge.sumo_world import EGO_ID, PERSON_INSERT_CLEARANCE_M, SumoWorld
from fixtures.services import FixedTarget


@pytest.mark.integration
def test_a_person_departing_on_the_ego_is_not_inserted(tmp_path: Path):
    scen = sumo_scenarios.load("driveway_exit")
    routes = traffic.write_routes(scen, 0, tmp_path / "routes.rou.xml", duration_s=60.0)
    w = SumoWorld(traffic.sumo_args(scen, routes, 0))
    try:
        w.add_ego("ego_route", scen.ego_depart_lane, scen.ego_depart_pos_m)
        x, y, yaw, _ = w.ego_pose()
        p, edge = w.ls.person, w.ls.vehicle.getRoadID(EGO_ID)
        lane_pos = w.ls.vehicle.getLanePosition(EGO_ID)
        p.add("on_ego", edge, lane_pos - 2.0)  # 2 m behind the front bumper: inside the ego's box
        p.appendWalkingStage("on_ego", [edge], 0.0)
        p.add("ahead", edge, lane_pos + 4.0)  # 4 m ahead of the front bumper: within a stopping distance
        p.appendWalkingStage("ahead", [edge], 0.0)
        far_edge = scen.pedestrians[0].edges[0]
        p.add("far", far_edge, 5.0)
        p.appendWalkingStage("far", [far_edge], 20.0)
        w.step()
        assert "on_ego" in w.persons_dropped and "ahead" in w.persons_dropped
        assert "on_ego" not in p.getIDList()
        fx, fy = p.getPosition("far")
        assert math.hypot(fx - x, fy - y) > PERSON_INSERT_CLEARANCE_M + 4.5 and "far" in p.getIDList()
        assert "far" not in w.persons_dropped
    finally:
        w.close()


@pytest.mark.integration
def test_a_shorter_time_limit_replays_the_same_traffic():
    """`p2dbm run --time-limit 2` shows the start of the full episode, not another draw."""
    from bridge.episode import EpisodeConfig, run_episode

    def first_scenes(limit):
        seen = []

        class Hook:
            def on_scene(self, scene):
                if scene.seq < 15:
                    seen.append(scene.vehicles[scene.vehicles_mask].round(3).tolist())

        cfg = EpisodeConfig(scenario="cross_to_exit", seed=111, planner="hold", time_limit_s=limit)
        run_episode(cfg, FixedTarget(0.0, 0.0, 0.0, 0.0, name="hold"), hooks=[Hook()])
        return seen

    short = first_scenes(1.5)
    assert len(short) == 15 and short == first_scenes(None)  # None: the scenario's limit (the hold ends it as static)
