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
