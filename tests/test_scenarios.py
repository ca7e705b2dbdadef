"""The ten merge scenarios: loader, generator, traffic files, and (integration) real libsumo runs."""
from __future__ import annotations

import math
import re
import subprocess
import sys

import pytest

import sumo_scenarios
from bridge.traffic import sumo_args, write_routes

NAMES = sumo_scenarios.names()
# Vehicles within 50 m of the merge point, mean over the last 10 s of warm-up (seed 0), at least
# (measured after the congestion zones: 4.1-10.9 per scenario; 3.0 before them).
MIN_NEAR_MERGE = 4.0


def test_ten_scenarios_load_and_goals_are_past_the_merge():
    assert len(NAMES) == 10
    for name in NAMES:
        sc = sumo_scenarios.load(name)
        assert sc.name == name and sc.net_file.is_file() and sc.flows
        assert 40.0 <= math.dist(sc.goal_xy_m, sc.merge_xy_m) <= 150.0, name
        assert sc.speed_factor_range == (0.7, 1.3) and sc.min_gap_range_m == (2.0, 6.0)


def test_unknown_scenario_names_the_valid_ones():
    with pytest.raises(ValueError, match=r"unknown scenario 'nope'; valid: cross_to_exit, .*stop_right_turn"):
        sumo_scenarios.load("nope")


def test_malformed_toml_names_file_and_field(tmp_path, monkeypatch):
    good = (sumo_scenarios.ROOT / "onramp_short" / "scenario.toml").read_text()
    folder = tmp_path / "bad"
    folder.mkdir()
    (folder / "net.net.xml").write_text("<net/>")
    monkeypatch.setattr(sumo_scenarios, "ROOT", tmp_path)
    (folder / "scenario.toml").write_text(good.replace("time_limit_s", "time_limit"))
    with pytest.raises(ValueError, match=r"bad/scenario.toml: missing field 'time_limit_s'"):
        sumo_scenarios.load("bad")
    (folder / "scenario.toml").write_text(re.sub(r"rate_vps = [0-9.]+", "rate_vps = -1.0", good, count=1))
    with pytest.raises(ValueError, match=r"bad/scenario.toml: flow rate_vps must be in \(0, 3\]"):
        sumo_scenarios.load("bad")
    (folder / "scenario.toml").write_text(good.replace("[ego]", "[ego"))
    with pytest.raises(ValueError, match=r"not valid TOML"):
        sumo_scenarios.load("bad")


def test_generator_check_regenerates_identical_files():
    res = subprocess.run([sys.executable, "-m", "sumo_scenarios.generate", "--check"], capture_output=True, text=True)
    assert res.returncode == 0, res.stderr


def test_routes_are_connected_paths_and_goal_lies_on_the_goal_edge():
    sumolib = pytest.importorskip("sumolib")
    for name in NAMES:
        sc = sumo_scenarios.load(name)
        net = sumolib.net.readNet(str(sc.net_file))
        for route, lane in [(sc.ego_route, sc.ego_depart_lane)] + [(f.route, f.depart_lane) for f in sc.flows]:
            edges = [net.getEdge(e) for e in route]
            assert lane < edges[0].getLaneNumber(), (name, route)
            assert edges[0].getLane(lane).allows("passenger"), (name, route, lane)
            for a, b in zip(edges, edges[1:]):
                assert b in a.getOutgoing(), (name, a.getID(), b.getID())
        goal_d = min(sumolib.geomhelper.distancePointToPolygon(sc.goal_xy_m, l.getShape())
                     for l in net.getEdge(sc.ego_route[-1]).getLanes())
        assert goal_d < 2.0, (name, goal_d)
        assert sc.ego_depart_pos_m < net.getEdge(sc.ego_route[0]).getLength()


def test_same_seed_same_bytes_other_seed_differs(tmp_path):
    sc = sumo_scenarios.load("driveway_exit")
    a = write_routes(sc, 3, tmp_path / "a.rou.xml", 60.0).read_bytes()
    b = write_routes(sc, 3, tmp_path / "b.rou.xml", 60.0).read_bytes()
    c = write_routes(sc, 4, tmp_path / "c.rou.xml", 60.0).read_bytes()
    assert a == b and a != c
    text = a.decode()
    departs = [float(t) for t in re.findall(r'<(?:vehicle|person) [^>]*depart="([0-9.]+)"', text)]
    assert departs == sorted(departs) and len(departs) > 30
    vehicles = re.findall(r'<vehicle [^>]*type="([^"]+)"', text)
    assert len(set(vehicles)) == len(vehicles)            # every driver its own vType
    factors = [float(x) for x in re.findall(r'speedFactor="([0-9.]+)"', text)[1:]]  # [0] is the ego's
    assert min(factors) >= 0.7 and max(factors) <= 1.3 and max(factors) - min(factors) > 0.3
    assert '<vType id="ego"' in text and '<route id="ego_route" edges="drv_out eb_out"/>' in text
    assert "<person " in text


def test_sumo_args_each_option_once(tmp_path):
    sc = sumo_scenarios.load("onramp_short")
    args = sumo_args(sc, tmp_path / "r.rou.xml", 7)
    keys = args[0::2]
    assert len(keys) == len(set(keys))
    assert dict(zip(keys, args[1::2]))["--seed"] == "7"
    assert {"--collision.action", "--time-to-teleport", "--step-length"} <= set(keys)


@pytest.mark.integration
@pytest.mark.parametrize("name", NAMES)
def test_dense_traffic_and_ego_insertion_in_libsumo(name, tmp_path):
    libsumo = pytest.importorskip("libsumo")
    sc = sumo_scenarios.load(name)
    route_file = write_routes(sc, 0, tmp_path / "r.rou.xml", sc.warmup_s + 20.0)
    libsumo.start(["sumo"] + sumo_args(sc, route_file, 0))
    try:
        near, collisions = [], 0
        for k in range(int(round(sc.warmup_s * 10))):
            libsumo.simulationStep()
            collisions += len(libsumo.simulation.getCollisions())
            if k >= (sc.warmup_s - 10.0) * 10 and k % 10 == 0:
                near.append(sum(math.dist(libsumo.vehicle.getPosition(v), sc.merge_xy_m) < 50.0
                                for v in libsumo.vehicle.getIDList()))
        assert sum(near) / len(near) >= MIN_NEAR_MERGE, (name, near)
        assert collisions == 0, name
        libsumo.vehicle.add("ego", "ego_route", typeID="ego", departLane=str(sc.ego_depart_lane),
                            departPos=str(sc.ego_depart_pos_m))
        for _ in range(30):                          # inserted within 3 s
            libsumo.simulationStep()
            if "ego" in libsumo.vehicle.getIDList():
                break
        assert "ego" in libsumo.vehicle.getIDList(), name
        assert libsumo.vehicle.getRoute("ego") == sc.ego_route
        assert libsumo.vehicle.getRoadID("ego") == sc.ego_route[0]
        assert libsumo.vehicle.getLaneIndex("ego") == sc.ego_depart_lane
        assert libsumo.vehicle.getTypeID("ego") == "ego"
        for _ in range(100):                          # 10 s more: traffic keeps flowing
            libsumo.simulationStep()
        speeds = [libsumo.vehicle.getSpeed(v) for v in libsumo.vehicle.getIDList() if v != "ego"]
        assert sum(speeds) / len(speeds) > 2.0, name
    finally:
        libsumo.close()
