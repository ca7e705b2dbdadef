"""Route scoring (Table II): route completion, the infraction penalty and its coefficients, on
constructed episodes with real SUMO, and a town route end to end."""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys

import numpy as np
import pytest

from bridge.route_score import COEFFICIENTS, RouteScore, StopLines, infraction_penalty
from fixtures import ROOT
from planner_service import wire

STRAIGHT = np.stack([np.arange(0, 200, 2.0), np.zeros(100)], 1)  # a route along +x, every 2 m


def _score(kind: str = "light") -> RouteScore:
    lines = StopLines(xy=np.array([[100.0, 0.0]]), yaw=np.zeros(1), width=np.full(1, 3.5), kind=(kind,),
                      edge=("a",), links=((("b", "tls", 3),),) if kind == "light" else ((),))
    return RouteScore(STRAIGHT, np.arange(100) * 2.0, 90, ("a", "b"), lines)


def _drive(sc: RouteScore, xs, speed=5.0, light="r", hits=lambda x: []) -> None:
    for k, x in enumerate(xs):
        sc.update(0.1 * k, (x - 2.25, 0.0), (x, 0.0), speed, hits(x), lambda tls, i: light)


def test_infraction_penalty_is_the_product_of_the_leaderboard_coefficients():
    assert COEFFICIENTS == {"collision_pedestrian": 0.50, "collision_vehicle": 0.60, "collision_static": 0.65,
                            "red_light": 0.70, "stop_sign": 0.80}
    assert infraction_penalty({}) == 1.0
    for k, c in COEFFICIENTS.items():
        assert infraction_penalty({k: 1}) == pytest.approx(c)
    assert infraction_penalty({"collision_vehicle": 2, "red_light": 1}) == pytest.approx(0.6 * 0.6 * 0.7)
    with pytest.raises(ValueError, match="unknown infraction"):
        infraction_penalty({"speeding": 1})


def test_a_red_light_counts_once_a_green_one_not():
    red, green = _score(), _score()
    _drive(red, np.arange(90, 110, 0.5))
    _drive(green, np.arange(90, 110, 0.5), light="G")
    assert [e["kind"] for e in red.events] == ["red_light"] and green.events == []
    s = red.summary("timeout")
    assert s["infractions"]["red_light"] == 1 and s["infraction_penalty"] == pytest.approx(0.7)
    assert s["driving_score"] == pytest.approx(s["route_completion"] * 0.7, abs=1e-3)


def test_a_stop_sign_needs_a_stop_within_5_m_before_its_line():
    rolled, stopped, early = _score("stop"), _score("stop"), _score("stop")
    _drive(rolled, np.arange(90, 110, 0.5))
    _drive(stopped, np.arange(90, 97, 0.5))
    _drive(stopped, [97.0], speed=0.0)  # front 3 m before the line, standing
    _drive(stopped, np.arange(97, 110, 0.5))
    _drive(early, [90.0], speed=0.0)  # 10 m before the line is no stop at it
    _drive(early, np.arange(90, 110, 0.5))
    assert [e["kind"] for e in rolled.events] == ["stop_sign"] and stopped.events == []
    assert [e["kind"] for e in early.events] == ["stop_sign"]


def test_a_contact_counts_once_the_same_road_user_again_after_2_s_apart():
    sc = _score("stop")
    touching = {"f0.1": [(50, 55), (80, 82)], "p0.2": [(60, 61)]}  # x ranges of each contact
    hits = lambda x: [(w, "pedestrian" if w.startswith("p") else "vehicle")  # noqa: E731
                      for w, spans in touching.items() if any(a <= x <= b for a, b in spans)]
    for k, x in enumerate(np.arange(40, 95, 0.5)):  # 0.5 m per 0.1 s: 55 -> 80 m is 5 s apart
        sc.update(0.1 * k, (x - 2.25, 0.0), (x, 0.0), 5.0, hits(x), lambda tls, i: "G")
    s = sc.summary("timeout")
    assert s["infractions"]["collision_vehicle"] == 2 and s["infractions"]["collision_pedestrian"] == 1
    assert s["infraction_penalty"] == pytest.approx(0.6 * 0.6 * 0.5)


def test_route_completion_is_the_farthest_point_reached_along_the_route():
    sc = _score()
    _drive(sc, np.arange(2.25, 92.25, 1.0), light="G")  # centre from 0 to 89 m
    _drive(sc, [150.0 + 2.25], light="G")  # a jump ahead (a projection slip) is not progress
    _drive(sc, [60.0], light="G")  # nor is driving back
    s = sc.summary("timeout")
    assert s["route_length_m"] == 180.0 and s["route_completion"] == pytest.approx(100 * 88 / 180, abs=1.5)
    assert sc.summary("success")["route_completion"] == 100.0
    off = sc.summary("offroad")  # leaving the road: the town's collision with the layout
    assert off["infractions"]["collision_static"] == 1 and off["infraction_penalty"] == pytest.approx(0.65)


# ---- constructed episodes with real SUMO ----------------------------------------------------

class RouteFollower:
    """Drives along the route at a constant speed, blind to lights, signs and road users."""

    def __init__(self, speed_mps: float):
        self.speed_mps = speed_mps

    def reset(self, run_id: str, seed: int) -> None:
        pass

    def plan(self, scene: wire.Scene) -> wire.Target:
        r = scene.route[scene.route_mask]  # [Nq, 4] ego frame, nearest first
        d = np.hypot(r[:, 0], r[:, 1])
        i = min(int(np.searchsorted(d, max(4.0, 0.5 * scene.ego_speed_mps))), len(r) - 1)
        return wire.Target(scene.run_id, scene.seq, float(r[i, 0]), float(r[i, 1]), float(r[i, 2]), self.speed_mps)


def _folder(tmp_path, name: str, net, toml: str):
    import sumo_scenarios

    folder = tmp_path / name
    folder.mkdir()
    shutil.copy(net, folder / "net.net.xml")
    (folder / "scenario.toml").write_text(toml)
    return sumo_scenarios.load(str(folder))


def _toml(route, depart_pos, goal, flow, time_limit=40.0, warmup=0.0, speed_factor="[0.7, 1.3]", route_mode=True):
    return (f'description = "constructed"\ntime_limit_s = {time_limit}\n'
            + ('[scoring]\nmode = "route"\n' if route_mode else "")
            + f'[ego]\nroute = {json.dumps(route)}\ndepart_lane = 0\ndepart_pos_m = {depart_pos}\n'
            f"goal_xy_m = {json.dumps(goal)}\nmerge_xy_m = [0.0, 0.0]\n"
            f"[traffic]\nwarmup_s = {warmup}\nspeed_factor_range = {speed_factor}\n"
            f'[[traffic.flow]]\nroute = {json.dumps(flow)}\ndepart_lane = 0\nrate_vps = 0.05\n')


def _run(scen, speed_mps: float, seed: int = 100, time_limit_s: float | None = None):
    from bridge.episode import EpisodeConfig, run_episode

    return run_episode(EpisodeConfig(scenario=scen.name, seed=seed, planner="follower", time_limit_s=time_limit_s),
                       RouteFollower(speed_mps), scenario=scen).to_dict()


@pytest.fixture(scope="module")
def crossing(tmp_path_factory):
    pytest.importorskip("libsumo")
    from sumo_scenarios import byo_networks

    return byo_networks.build("signal_crossing", tmp_path_factory.mktemp("crossing"))


@pytest.mark.integration
def test_running_a_red_light_costs_0_7_and_route_completion_follows_the_drive(tmp_path, crossing):
    # west-east: green 0-10 s, yellow 10-13 s, red 13-53 s; at 10 m/s the ego reaches the line at ~20 s
    scen = _folder(tmp_path, "red", crossing, _toml(["w_in", "e_out"], 5.0, [180.0, -1.75], ["e_in", "w_out"]))
    d = _run(scen, 10.0)
    s = d["score"]
    assert d["outcome"] == "success" and s["infractions"]["red_light"] == 1, (d["detail"], s)
    assert sum(s["infractions"].values()) == 1 and s["route_completion"] == 100.0
    assert s["infraction_penalty"] == pytest.approx(0.7) and s["driving_score"] == pytest.approx(70.0)
    assert 13.0 < s["events"][0]["t_s"] < 53.0  # it crossed while the light was red
    part = _run(scen, 10.0, time_limit_s=8.0)["score"]  # stopped by the time limit half way
    assert part["infractions"]["red_light"] == 0 and 10.0 < part["route_completion"] < 60.0
    assert part["route_completion"] / 100 * part["route_length_m"] == pytest.approx(
        _run(scen, 10.0, time_limit_s=8.0)["distance_m"], abs=5.0)


@pytest.mark.integration
def test_rolling_through_a_stop_sign_costs_0_8(tmp_path):
    pytest.importorskip("libsumo")
    net = ROOT / "sumo_scenarios" / "stop_right_turn" / "net.net.xml"
    scen = _folder(tmp_path, "stop", net, _toml(["sc", "ce"], 60.0, [67.5, -1.75], ["ec_in", "ec", "cw", "cw_out"]))
    d = _run(scen, 6.0)
    s = d["score"]
    assert d["outcome"] == "success" and s["infractions"] == {**dict.fromkeys(COEFFICIENTS, 0), "stop_sign": 1}, s
    assert s["driving_score"] == pytest.approx(80.0)


@pytest.mark.integration
def test_a_collision_is_an_infraction_and_the_route_goes_on(tmp_path):
    pytest.importorskip("libsumo")
    net = ROOT / "sumo_scenarios" / "stop_right_turn" / "net.net.xml"
    main = ["wc_in", "wc", "ce", "ce_out"]  # along the main road, behind crawling cars (0.1 x the limit)
    toml = _toml(main, 5.0, [240.0, -1.75], main, warmup=30.0, speed_factor="[0.1, 0.1]", time_limit=60.0)
    d = _run(_folder(tmp_path, "hit", net, toml), 10.0)
    s = d["score"]
    n = s["infractions"]["collision_vehicle"]
    assert d["outcome"] == "success" and n >= 1 and d["crash"] is None, (d["detail"], s)
    assert len({e["with"] for e in s["events"]}) == n  # each car it drove through counted once
    assert s["infraction_penalty"] == pytest.approx(0.6**n) and s["route_completion"] == 100.0
    suite = _run(_folder(tmp_path, "hit_suite", net, toml.replace('[scoring]\nmode = "route"\n', "")), 10.0)
    assert suite["outcome"] == "crash" and "score" not in suite  # outcome scoring: the first contact ends it


# ---- the town ---------------------------------------------------------------------------------

@pytest.mark.integration
def test_the_town_regenerates_as_its_digest_says():
    pytest.importorskip("sumolib")
    out = subprocess.run([sys.executable, "-m", "sumo_scenarios.town", "--check"], capture_output=True, text=True,
                         cwd=ROOT, timeout=300)
    assert out.returncode == 0, out.stderr


@pytest.mark.integration
def test_a_town_route_runs_end_to_end_and_summarizes_in_driving_score(tmp_path):
    pytest.importorskip("libsumo")
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    cli = [sys.executable, "-m", "p2dbm_cli"]
    build = subprocess.run([sys.executable, "-m", "sumo_scenarios.town", "--out", str(tmp_path / "town")],
                           capture_output=True, text=True, cwd=ROOT, env=env, timeout=300)
    assert build.returncode == 0, build.stderr
    assert len(list((tmp_path / "town").glob("town_*/scenario.toml"))) == 36
    routes = json.loads((tmp_path / "town" / "town" / "routes.json").read_text())
    assert all(1000 <= r["length_m"] <= 3000 and len(r["kinds"]) >= 3 for r in routes)
    kinds = set().union(*(r["kinds"] for r in routes))
    assert kinds >= {"signal", "priority", "stop", "roundabout", "zebra", "onramp", "lane_drop"}
    ev = subprocess.run([*cli, "eval", "--planners", "autopilot", "--scenarios", str(tmp_path / "town" / "town_02"),
                         "--seeds", "100", "--time-limit", "10", "--inproc", "--workers", "1", "--out",
                         str(tmp_path / "ev")], capture_output=True, text=True, cwd=ROOT, env=env, timeout=600)
    assert ev.returncode == 0, ev.stderr
    d = json.loads((tmp_path / "ev" / "episodes" / "autopilot" / "town_02" / "s100" / "episode.json").read_text())
    assert d["config"]["scenario"]["scoring"] == "route" and d["outcome"] == "timeout"
    assert 0.0 < d["score"]["route_completion"] < 20.0 and d["score"]["route_length_m"] > 2000
    summ = subprocess.run([*cli, "summarize", str(tmp_path / "ev")], capture_output=True, text=True, cwd=ROOT,
                          env=env, timeout=300)
    assert summ.returncode == 0, summ.stderr
    assert "Driving score (Table II)" in summ.stdout and "44.6 ± 1.6 / 84.0 ± 1.1 / 0.546 ± 0.040" in summ.stdout


def test_a_scoring_mode_that_does_not_exist_is_one_line(tmp_path):
    import sumo_scenarios

    net = ROOT / "sumo_scenarios" / "stop_right_turn" / "net.net.xml"
    toml = _toml(["sc", "ce"], 60.0, [67.5, -1.75], ["ec_in", "ec", "cw", "cw_out"]).replace('"route"', '"lap"')
    with pytest.raises(ValueError, match="scoring mode must be one of outcome, route, got 'lap'"):
        _folder(tmp_path, "lap", net, toml)
    assert sumo_scenarios.load("stop_right_turn").scoring == "outcome"
    out = subprocess.run([sys.executable, "-m", "sumo_scenarios.town"], capture_output=True, text=True, cwd=ROOT)
    assert out.returncode == 2 and len(out.stderr.strip().splitlines()) == 1
