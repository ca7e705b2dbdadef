"""Integration: real SUMO (libsumo) episodes, in subprocesses where the CLI is the subject."""
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import sumo_scenarios
from bridge.episode import EpisodeConfig, run_episode, write_episode
from bridge.rules import OUTCOMES
from planner_service import planners

pytestmark = pytest.mark.integration
ROOT = Path(__file__).resolve().parents[1]


def p2dbm(*args, timeout=120):
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return subprocess.run([sys.executable, "-m", "p2dbm_cli", *args], capture_output=True, text=True, timeout=timeout,
                          env=env, cwd=ROOT)


@pytest.mark.parametrize("name", sumo_scenarios.names())
def test_short_episode_of_every_scenario(name):
    r = run_episode(EpisodeConfig(name, 0, "autopilot", time_limit_s=20.0), planners.make("autopilot"))
    assert r.outcome in OUTCOMES
    assert 0 < r.sim_time_s <= 20.0
    assert r.ticks == round(r.sim_time_s / 0.1)
    assert r.distance_m > 1.0  # the ego moved


def strip_wall(result):
    return json.dumps({k: v for k, v in result.to_dict().items() if k != "wall"}, sort_keys=True)


def test_same_seed_gives_identical_results(tmp_path):
    a = run_episode(EpisodeConfig("onramp_short", 3, "data_policy", time_limit_s=15.0), planners.make("data_policy"))
    b = run_episode(EpisodeConfig("onramp_short", 3, "data_policy", time_limit_s=15.0), planners.make("data_policy"))
    c = run_episode(EpisodeConfig("onramp_short", 4, "data_policy", time_limit_s=15.0), planners.make("data_policy"))
    pa, pb = write_episode(a, tmp_path / "a"), write_episode(b, tmp_path / "b")
    ja, jb = json.loads(pa.read_text()), json.loads(pb.read_text())
    ja.pop("wall"), jb.pop("wall")
    assert json.dumps(ja, sort_keys=True).encode() == json.dumps(jb, sort_keys=True).encode()
    assert strip_wall(a) != strip_wall(c)


def test_sumo_driver_runs():
    r = run_episode(EpisodeConfig("onramp_yield", 0, "sumo", time_limit_s=10.0), None)
    assert r.outcome in OUTCOMES and r.distance_m > 1.0


def test_cli_run_writes_episode_and_gif(tmp_path):
    out = tmp_path / "run"
    res = p2dbm("run", "--scenario", "roundabout_entry", "--seed", "0", "--planner", "autopilot", "--inproc",
                "--out", str(out), "--render", str(tmp_path / "ep.gif"), "--time-limit", "8")
    assert res.returncode == 0, res.stderr
    ep = json.loads((out / "episode.json").read_text())
    assert ep["outcome"] in OUTCOMES and ep["scenario"] == "roundabout_entry"
    for key in ("sim_time_s", "distance_m", "mean_speed_mps", "config"):
        assert key in ep
    assert ep["wall"]["latency_ms_p99"] >= ep["wall"]["latency_ms_p50"] > 0
    assert (tmp_path / "ep.gif").read_bytes()[:6] == b"GIF89a"


@pytest.mark.parametrize("args,needle", [
    (["--scenario", "nope"], "unknown scenario 'nope'; valid:"),
    (["--planner", "nope"], "unknown planner 'nope'; valid:"),
    (["--net", "/nonexistent.net.xml", "--from", "a", "--to", "b"], "does not exist"),
])
def test_cli_bad_input_is_one_clear_line(tmp_path, args, needle):
    out = tmp_path / "keep"
    out.mkdir()
    (out / "episode.json").write_text("{\"precious\": 1}")
    res = p2dbm("run", "--inproc", "--out", str(out), *args)
    assert res.returncode == 2
    assert needle in res.stderr and "Traceback" not in res.stderr
    assert len(res.stderr.strip().splitlines()) == 1
    assert (out / "episode.json").read_text() == "{\"precious\": 1}"  # nothing already written is lost


def _small_net(tmp_path: Path) -> Path:
    import sumo

    net = tmp_path / "grid.net.xml"
    subprocess.run([os.path.join(sumo.SUMO_HOME, "bin", "netgenerate"), "--grid", "--grid.number", "3",
                    "--grid.length", "100", "--default.lanenumber", "2", "-o", str(net)],
                   check=True, capture_output=True, timeout=60)
    return net


def test_bring_your_own_network(tmp_path):
    net = _small_net(tmp_path)
    res = p2dbm("run", "--net", str(net), "--from", "A0A1", "--to", "C2C1", "--planner", "autopilot", "--inproc",
                "--out", str(tmp_path / "byo"), "--time-limit", "20")
    assert res.returncode == 0, res.stderr
    ep = json.loads((tmp_path / "byo" / "episode.json").read_text())
    assert ep["outcome"] in OUTCOMES and ep["distance_m"] > 5
    bad = p2dbm("run", "--net", str(net), "--from", "A0A1", "--to", "A0A1x", "--inproc", "--out", str(tmp_path / "b2"))
    assert bad.returncode == 2 and "not in grid.net.xml" in bad.stderr


def test_eval_grid_resumes(tmp_path):
    args = ["eval", "--planners", "autopilot", "--scenarios", "onramp_yield,stop_right_turn", "--seeds", "0-1",
            "--workers", "2", "--inproc", "--out", str(tmp_path), "--time-limit", "6", "--no-progress"]
    res = p2dbm(*args)
    assert res.returncode == 0, res.stderr
    rows = (tmp_path / "results.csv").read_text().strip().splitlines()
    assert len(rows) == 1 + 4
    assert "| `autopilot` | 4 |" in (tmp_path / "summary.md").read_text()
    marker = tmp_path / "episodes" / "autopilot" / "onramp_yield" / "s0" / "episode.json"
    before = marker.stat().st_mtime_ns
    assert p2dbm(*args).returncode == 0
    assert marker.stat().st_mtime_ns == before  # finished episodes are not redone


def test_a_crash_records_where_the_other_road_user_was():
    """Real SUMO: an ego driven straight on at 12 m/s from the side road of the T-junction runs
    into the far stream; the result names the road user, where it was and the kind of crash."""
    from planner_service.planners.base import Planner
    from planner_service.wire import Target

    class Straight(Planner):
        name = "straight"

        def reset(self, run_id, seed):
            pass

        def plan(self, scene):
            return Target(scene.run_id, scene.seq, 8.0, 0.0, 0.0, 12.0)

        def info(self):
            return {"name": "straight"}

    r = run_episode(EpisodeConfig("left_turn_far_stream", 0, "straight", time_limit_s=20.0), Straight())
    assert r.outcome == "crash", (r.outcome, r.detail)
    c = r.to_dict()["crash"]
    assert c["with"] in r.detail and c["kind"] in ("front", "rear", "left", "right")
    assert abs(c["rel_yaw_deg"]) > 45  # a car of the crossing stream
    assert np.hypot(c["x_m"], c["y_m"]) < 8.0 and c["ego_speed_mps"] > 5.0
    assert c["reported_by"] and set(c["reported_by"]) <= {"sumo", "boxes"}
    calm = run_episode(EpisodeConfig("left_turn_far_stream", 0, "autopilot", time_limit_s=3.0), planners.make("autopilot"))
    assert calm.outcome != "crash" and calm.crash is None
