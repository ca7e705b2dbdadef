"""Bring your own network: the network's own demand (--routes / --sumocfg) or seeded flows on
every lane feeding or crossing the ego's path; the time limit follows the route. On networks
the project generates (sumo_scenarios), copied out as if they came from elsewhere."""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys

import pytest

from fixtures import ROOT

pytest.importorskip("sumolib")

ONRAMP = ROOT / "sumo_scenarios" / "onramp_short" / "net.net.xml"
ROUNDABOUT = ROOT / "sumo_scenarios" / "roundabout_entry" / "net.net.xml"
DENSE_MAIN = """<routes>
    <flow id="main" begin="0" end="600" from="up" to="out" departLane="best" departSpeed="max" vehsPerHour="1800"/>
</routes>
"""


def test_seeded_traffic_feeds_and_crosses_the_ego_path():
    from bridge.byo import byo_scenario

    ramp = byo_scenario(ONRAMP, "ramp", "out", 0.5)
    assert ramp.ego_route == ("ramp", "accel", "out")
    main_line = [f for f in ramp.flows if f.route[:2] == ("up", "main")]
    assert {f.depart_lane for f in main_line} == {0, 1}  # every lane of the main line the ramp merges into
    assert all(f.route[-2:] == ("accel", "out") for f in main_line)
    ring = byo_scenario(ROUNDABOUT, "s_in", "e_out", 0.5)
    assert any("ring_ws" in f.route and f.route[0] != "s_in" for f in ring.flows)  # circulating traffic


def test_time_limit_follows_the_route_unless_given():
    from bridge.byo import byo_scenario

    short = byo_scenario(ONRAMP, "accel", "out", 0.5)
    long = byo_scenario(ONRAMP, "up", "out", 0.5)
    assert 30.0 <= short.time_limit_s < long.time_limit_s <= 600.0
    assert byo_scenario(ONRAMP, "up", "out", 0.5, time_limit_s=12.0).time_limit_s == 12.0


def _run(tmp_path, *args: str) -> tuple[int, int]:
    """(distinct vehicles seen, most vehicles in one scene) of a 15 s in-process BYO run, ego included."""
    import numpy as np

    from bridge.recording import read_recording

    rec = tmp_path / "run.mcap"
    out = subprocess.run([sys.executable, "-m", "p2dbm_cli", "run", "--planner", "autopilot", "--inproc",
                          "--quiet", "--time-limit", "15", "--out", str(tmp_path / "o"), "--record", str(rec), *args],
                         capture_output=True, text=True, timeout=180, cwd=ROOT, env=dict(os.environ, PYTHONPATH=str(ROOT)))
    assert out.returncode == 0, out.stderr
    assert json.loads((tmp_path / "o" / "episode.json").read_text())["ticks"] > 0
    seen: set[int] = set()
    most = 0
    for kind, scene in read_recording(rec):
        if kind == "scene":
            seen |= set(np.asarray(scene.vehicle_ids)[scene.vehicles_mask].tolist())
            most = max(most, int(scene.vehicles_mask.sum()))
    return len(seen), most


@pytest.mark.integration
def test_an_onramp_sees_main_line_traffic(tmp_path):
    pytest.importorskip("libsumo")
    net = tmp_path / "onramp.net.xml"
    shutil.copy(ONRAMP, net)
    seen, most = _run(tmp_path, "--net", str(net), "--from", "ramp", "--to", "out")
    assert seen >= 5 and most >= 4, (seen, most)  # flows behind the ego on the ramp only gave 3 and 2


@pytest.mark.integration
def test_the_networks_own_demand_from_routes_or_sumocfg(tmp_path):
    pytest.importorskip("libsumo")
    net = tmp_path / "onramp.net.xml"
    shutil.copy(ONRAMP, net)
    (tmp_path / "dense.rou.xml").write_text(DENSE_MAIN)
    (tmp_path / "empty.rou.xml").write_text("<routes/>\n")
    dense = _run(tmp_path, "--net", str(net), "--from", "ramp", "--to", "out", "--routes", str(tmp_path / "dense.rou.xml"))
    assert dense[0] >= 5 and dense[1] >= 4, dense
    empty = _run(tmp_path, "--net", str(net), "--from", "ramp", "--to", "out", "--routes", str(tmp_path / "empty.rou.xml"))
    assert empty == (1, 1)  # no generated flows beside the user's demand: only the ego
    (tmp_path / "x.sumocfg").write_text('<configuration><input><net-file value="onramp.net.xml"/>'
                                        '<route-files value="dense.rou.xml"/></input></configuration>\n')
    assert _run(tmp_path, "--sumocfg", str(tmp_path / "x.sumocfg"), "--from", "ramp", "--to", "out") == dense


@pytest.fixture(scope="module")
def nets(tmp_path_factory):
    """The networks of sumo_scenarios.byo_networks, built once (plain XML + netconvert)."""
    from sumo_scenarios import byo_networks

    root = tmp_path_factory.mktemp("byo_nets")
    return {name: byo_networks.build(name, root / name) for name in byo_networks.NETWORKS}


class _Standing:
    """Hook: the longest stretch (s) the ego stood (<= 1 km/h) in the episode's scenes."""

    def __init__(self) -> None:
        self.run_s = self.longest_s = 0.0

    def on_scene(self, scene) -> None:
        self.run_s = self.run_s + scene.dt_s if scene.ego_speed_mps <= 1 / 3.6 else 0.0
        self.longest_s = max(self.longest_s, self.run_s)


def _episode(net, frm, to, planner, seed=100, hooks=(), **kw):
    from bridge.byo import byo_scenario
    from bridge.episode import EpisodeConfig, run_episode

    scen = byo_scenario(net, frm, to, 0.5, **kw)
    return run_episode(EpisodeConfig(scenario=scen.name, seed=seed, planner=getattr(planner, "name", "sumo")),
                       planner, list(hooks), scenario=scen)


@pytest.mark.integration
def test_waiting_at_a_red_light_is_not_static_but_a_frozen_ego_is(nets):
    pytest.importorskip("libsumo")
    from fixtures.services import FixedTarget

    standing = _Standing()
    r = _episode(nets["signal_crossing"], "w_in", "e_out", None, hooks=[standing])  # SUMO's driver stops at red
    assert r.outcome == "success", r.detail
    assert standing.longest_s > 6.5, standing.longest_s  # it stood through the red: more than 6 s was static before
    frozen = _episode(nets["signal_crossing"], "w_in", "e_out", FixedTarget(1.0, 0.0, 0.0, 0.0, name="frozen"))
    assert (frozen.outcome, frozen.detail) == ("static", "stood still for 6.1 s with the way ahead free")


@pytest.mark.integration
def test_the_goal_of_a_bending_last_edge_lies_on_its_lane(nets):
    pytest.importorskip("libsumo")
    import numpy as np

    from bridge.byo import byo_scenario
    from bridge.roadmap import RoadMap

    scen = byo_scenario(nets["curved_exit"], "approach", "bend", 0.5)
    roadmap = RoadMap.load(scen.net_file)
    assert roadmap.lateral_offset(*scen.goal_xy_m) <= 0.0  # on a lane
    import sumolib

    shape = np.asarray(sumolib.net.readNet(str(scen.net_file)).getEdge("bend").getLanes()[0].getShape())
    chord = shape[-1] - 0.1 * (shape[-1] - shape[0])  # where the goal used to be
    assert roadmap.lateral_offset(*chord) > 10.0
    from planner_service import planners

    r = _episode(nets["curved_exit"], "approach", "bend", planners.make("autopilot"))
    assert r.outcome == "success", r.detail  # before: it stopped at the route's end, static


@pytest.mark.integration
@pytest.mark.parametrize("seed", [100, 101])
def test_the_autopilot_drives_a_motorway_on_ramp_at_speed(nets, seed):
    pytest.importorskip("libsumo")
    from planner_service import planners

    r = _episode(nets["motorway_onramp"], "ramp", "out", planners.make("autopilot"), seed=seed)
    assert r.outcome == "success", r.detail  # before: 29 km/h, crashed (seed 100) and rear-ended
    assert r.mean_speed_mps * 3.6 > 60.0, r.mean_speed_mps  # ramp 80 km/h, motorway 120 km/h


@pytest.mark.integration
def test_eval_runs_a_scenario_folder_of_ones_own(nets, tmp_path):
    pytest.importorskip("libsumo")
    env = dict(os.environ, PYTHONPATH=str(ROOT))

    def p2dbm(*args):
        return subprocess.run([sys.executable, "-m", "p2dbm_cli", *args], capture_output=True, text=True,
                              timeout=300, cwd=tmp_path, env=env)

    made = p2dbm("scenario", "new", "my_crossing", "--net", str(nets["signal_crossing"]), "--from", "w_in",
                 "--to", "e_out", "--out", str(tmp_path / "my_crossing"))
    assert made.returncode == 0, made.stderr
    again = p2dbm("scenario", "new", "my_crossing", "--net", str(nets["signal_crossing"]), "--from", "w_in",
                  "--to", "e_out", "--out", str(tmp_path / "my_crossing"))
    assert again.returncode == 2 and "exists" in again.stderr and "Traceback" not in again.stderr
    out = p2dbm("eval", "--planners", "autopilot,sumo", "--scenarios", "my_crossing,onramp_short", "--seeds", "100",
                "--inproc", "--workers", "1", "--time-limit", "5", "--no-progress", "--out", "ev")
    assert out.returncode == 0, out.stderr
    rows = (tmp_path / "ev" / "results.csv").read_text().splitlines()
    assert len(rows) == 5 and sum(",my_crossing,100," in r for r in rows) == 2, rows
    doc = json.loads((tmp_path / "ev" / "episodes" / "autopilot" / "my_crossing" / "s100" / "episode.json").read_text())
    assert doc["scenario"] == "my_crossing" and doc["ticks"] > 0
    bad = p2dbm("eval", "--inproc", "--scenarios", "no_such_folder", "--out", "ev2")
    assert bad.returncode == 2 and "unknown scenario" in bad.stderr and "Traceback" not in bad.stderr
