"""Collection-only ego variants: every variant is a connected route on its network with its
goal on the route, the draw is seeded, and `p2dbm collect --variants` drives them."""
from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

import sumo_scenarios
from bridge.roadmap import route_polyline
from sumo_scenarios import variants

ALL = [(s, v) for s in sumo_scenarios.names() for v in variants.names(s)]


def test_every_scenario_but_one_has_variants_and_the_benchmark_is_unchanged():
    have = {s for s, _ in ALL}
    assert have == set(sumo_scenarios.names()) - {"onramp_yield"}, have
    assert len(ALL) >= 30
    for s in sumo_scenarios.names():
        assert variants.load(s, "") == sumo_scenarios.load(s)


@pytest.mark.parametrize("scenario,variant", ALL)
def test_variant_route_is_connected_and_its_goal_is_on_it(scenario, variant):
    sc = variants.load(scenario, variant)
    base = sumo_scenarios.load(scenario)
    assert sc.name == f"{scenario}@{variant}" and variants.split_name(sc.name) == (scenario, variant)
    assert sc.net_file == base.net_file and sc.flows == base.flows
    route = route_polyline(sc.net_file, sc.ego_route, sc.ego_depart_lane, sc.ego_depart_pos_m, sc.goal_xy_m)
    assert np.hypot(*(route.xy - sc.goal_xy_m).T).min() < 1.0
    assert np.hypot(*(route.xy[0] - sc.goal_xy_m)) > 30.0  # the goal is a drive away


def test_some_start_has_several_exits():
    """The point of the variants: from one start, the route alone decides where to go."""
    starts: dict[tuple, set] = {}
    for s, v in ALL + [(s, "") for s in sumo_scenarios.names()]:
        sc = variants.load(s, v)
        starts.setdefault((s, sc.ego_route[0], sc.ego_depart_lane), set()).add(sc.ego_route[-1])
    assert len(starts[("roundabout_entry", "s_in", 0)]) == 3  # first, second and third exit
    assert len(starts[("stop_right_turn", "sc", 0)]) == 2
    assert len(starts[("cross_to_exit", "main", 1)]) >= 1 and len(starts[("cross_to_exit", "main", 2)]) == 2


def test_draw_is_seeded_and_covers_every_option():
    a = [variants.draw("roundabout_entry", s) for s in range(1000, 1400)]
    assert a == [variants.draw("roundabout_entry", s) for s in range(1000, 1400)]
    assert set(a) == {"", *variants.names("roundabout_entry")}
    assert variants.draw("onramp_yield", 1234) == ""


def test_unknown_variant_and_bad_file_are_clear_errors(tmp_path, monkeypatch):
    with pytest.raises(ValueError, match=r"unknown variant 'nope' of roundabout_entry; valid: s_to_n"):
        variants.load("roundabout_entry", "nope")
    bad = tmp_path / "variants.toml"
    bad.write_text('[[roundabout_entry]]\nname = "x"\nroute = ["s_in", "e_out"]\ndepart_lane = 0\ndepart_pos_m = 5.0\n')
    monkeypatch.setattr(variants, "VARIANTS_FILE", bad)
    variants._table.cache_clear()
    try:
        with pytest.raises(ValueError, match=r"edge 's_in' does not lead to 'e_out'"):
            variants.load("roundabout_entry", "x")
        bad.write_text('[[nowhere]]\nname = "x"\n')
        variants._table.cache_clear()
        with pytest.raises(ValueError, match=r"unknown scenario\(s\) nowhere"):
            variants.names("roundabout_entry")
    finally:
        variants._table.cache_clear()


@pytest.mark.integration
def test_collect_with_variants_writes_variant_episodes(tmp_path):
    """Real SUMO: a small collection on one scenario; file names and scenes carry the variant,
    the route in the scenes is the variant's."""
    from planner_service.data.episodes import read_episode

    out = tmp_path / "c"
    r = subprocess.run([sys.executable, "-m", "p2dbm_cli", "collect", "--planner", "autopilot,data_policy",
                        "--variants", "--scenarios", "roundabout_entry", "--seeds", "1000-", "--samples", "150",
                        "--val-samples", "1", "--workers", "2", "--out", str(out)],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    files = sorted((out / "train").glob("*.scenes"))
    expect = {f"roundabout_entry{'@' + v if v else ''}__s{s}.scenes"
              for s in range(1000, 1000 + len(files)) if (v := variants.draw("roundabout_entry", s)) is not None}
    assert {f.name for f in files} <= expect
    exits = set()
    for f in files:
        scenes = read_episode(f)
        if not scenes:
            continue  # a start that stayed blocked is recorded with no scenes
        assert scenes[0].scenario == f.name.split("__s")[0]
        sc = variants.load(*variants.split_name(scenes[0].scenario))
        exits.add(sc.ego_route[-1])
        gx, gy = scenes[0].goal[:2]  # ego frame
        ego = scenes[0].ego_world
        c, s = np.cos(ego[2]), np.sin(ego[2])
        world = (ego[0] + c * gx - s * gy, ego[1] + s * gx + c * gy)
        assert np.hypot(world[0] - sc.goal_xy_m[0], world[1] - sc.goal_xy_m[1]) < 0.5
    assert len(exits) >= 2, exits
