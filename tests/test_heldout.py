"""The held-out family (sumo_scenarios/heldout.py): deterministic networks whose drawn geometry
stays in its stated ranges, valid scenario folders (connected routes, goals on the last edge's
lane), and an episode with real SUMO on one network of each kind."""
from __future__ import annotations

import filecmp
import json

import pytest

from sumo_scenarios import heldout, load

sumolib = pytest.importorskip("sumolib")

DEV = range(heldout.DEV_START, heldout.DEV_START + 40)


def _first_of_each_kind() -> dict[str, int]:
    out: dict[str, int] = {}
    for i in DEV:
        out.setdefault(heldout.spec(i)["kind"], i)
    return out


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    root = tmp_path_factory.mktemp("heldout")
    return {k: heldout.build(i, root) for k, i in _first_of_each_kind().items()}


def test_specs_are_deterministic_and_in_their_ranges():
    specs = [heldout.spec(i) for i in list(heldout.RESERVED) + list(DEV)]
    assert specs == [heldout.spec(s["id"]) for s in specs]
    assert {s["kind"] for s in specs} == set(heldout.KINDS)
    for s in specs:
        if s["kind"] == "onramp":
            assert 2 <= s["lanes"] <= 4 and 60 <= s["accel_m"] <= 250 and 60 <= s["speed_kmh"] <= 130
        elif s["kind"] == "lane_drop":
            assert 2 <= s["lanes"] <= 4 and 30 <= s["speed_kmh"] <= 100
        elif s["kind"] == "roundabout":
            assert 12 <= s["radius_m"] <= 40 and s["exit"] in (1, 2, 3)
        assert all(0.4 <= r <= 0.8 for r in s["rates_vps"])
    with pytest.raises(ValueError, match=">= 0"):
        heldout.spec(-1)
    assert heldout.parse_ids("0-2,1000") == [0, 1, 2, 1000]
    with pytest.raises(ValueError, match="A-B"):
        heldout.parse_ids("5-2")


def test_every_kind_builds_a_valid_scenario_folder(built, tmp_path):
    assert set(built) == set(heldout.KINDS)
    for kind, folder in built.items():
        sc = load(str(folder))
        net = sumolib.net.readNet(str(sc.net_file))
        for route in [sc.ego_route] + [f.route for f in sc.flows]:
            for a, b in zip(route, route[1:]):
                assert net.getEdge(b) in net.getEdge(a).getOutgoing(), (kind, a, b)
        last = [ln for ln in net.getEdge(sc.ego_route[-1]).getLanes() if ln.allows("passenger")][0]
        d = sumolib.geomhelper.distancePointToPolygon(sc.goal_xy_m, last.getShape())
        assert d < 0.1, (kind, d)  # the goal lies on the last edge's lane
        assert json.loads((folder / "spec.json").read_text())["kind"] == kind
    i = _first_of_each_kind()["signal"]
    assert any(n.getType() == "traffic_light" for n in sumolib.net.readNet(str(built["signal"] / "net.net.xml")).getNodes())
    again = heldout.build(i, tmp_path)  # deterministic: byte-identical files
    for f in ("net.net.xml", "scenario.toml"):
        assert filecmp.cmp(again / f, built["signal"] / f, shallow=False)


@pytest.mark.parametrize("kind", heldout.KINDS)
def test_sumos_driver_runs_an_episode_on_each_kind(built, kind, tmp_path):
    from bridge.episode import EpisodeConfig, run_episode

    sc = load(str(built[kind]))
    res = run_episode(EpisodeConfig(scenario=sc.name, seed=1000, planner="sumo", time_limit_s=15.0), None, scenario=sc)
    assert res.ticks > 0 and res.outcome in ("success", "timeout"), (kind, res.outcome, res.detail)
    assert res.distance_m > 10.0, (kind, res.distance_m)


def test_a_folder_of_scenario_folders_selects_them_all(built):
    from sumo_scenarios import select

    root = next(iter(built.values())).parent
    got = select(f"{root},onramp_short")
    assert got[:-1] == sorted(str(f.resolve()) for f in built.values()) and got[-1] == "onramp_short"
    with pytest.raises(ValueError, match="folder of such folders"):
        select(str(root / "nothing_here"))
