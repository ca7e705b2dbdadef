"""Collection-only ego variants of the benchmark scenarios (`variants.toml`): the same network
and traffic, another ego start, route and exit, so that the route decides the manoeuvre.

`names(scenario)` lists a scenario's variants, `load(scenario, variant)` gives the `Scenario`
with the ego replaced (`variant = ""` is the benchmark scenario itself) and `draw(scenario,
seed)` picks one of [benchmark, *variants] per episode, seeded. The goal (`goal_xy_m`) is
`goal_pos_m` along the goal edge's rightmost car lane, read from the network with sumolib;
the benchmark scenarios' files are never touched. Importing this module does nothing.
"""
from __future__ import annotations

import dataclasses
import functools
import tomllib

import numpy as np

import sumo_scenarios
from sumo_scenarios import ROOT, Scenario

VARIANTS_FILE = ROOT / "variants.toml"
SEP = "@"
"""A variant's Scenario.name is `<scenario>@<variant>` (scenes carry it in `Scene.scenario`)."""
DEFAULT_GOAL_POS_M = 40.0


@functools.lru_cache(maxsize=1)
def _table() -> dict[str, list[dict]]:
    with VARIANTS_FILE.open("rb") as f:
        d = tomllib.load(f)
    valid = set(sumo_scenarios.names())
    bad = sorted(set(d) - valid)
    if bad:
        raise ValueError(f"{VARIANTS_FILE}: unknown scenario(s) {', '.join(bad)}")
    for scen, rows in d.items():
        seen = [r.get("name", "") for r in rows]
        if "" in seen or len(set(seen)) != len(seen) or any(SEP in n for n in seen):
            raise ValueError(f"{VARIANTS_FILE}: [{scen}] variants need unique names without {SEP!r}")
    return d


def names(scenario: str) -> list[str]:
    """The variant names of a benchmark scenario, in file order."""
    return [r["name"] for r in _table().get(scenario, [])]


def split_name(name: str) -> tuple[str, str]:
    """'roundabout_entry@s_to_n' -> ('roundabout_entry', 's_to_n'); a plain name -> (name, '')."""
    base, _, variant = name.partition(SEP)
    return base, variant


@functools.lru_cache(maxsize=16)
def _net(net_file: str):
    import sumolib  # lazy: sumolib (the sim extra; 0.2 s to import); static geometry only, never libsumo

    return sumolib.net.readNet(net_file)


def _goal_xy(net_file, edge: str, pos_m: float) -> tuple[float, float]:
    import sumolib  # lazy: sumolib (the sim extra; 0.2 s to import)

    e = _net(str(net_file)).getEdge(edge)
    lane = [ln for ln in e.getLanes() if ln.allows("passenger")][0]
    x, y = sumolib.geomhelper.positionAtShapeOffset(lane.getShape(), min(pos_m, lane.getLength() - 1.0))
    return round(float(x), 2), round(float(y), 2)


def _check_route(scen: Scenario, row: dict, what: str) -> None:
    net = _net(str(scen.net_file))
    route = row["route"]
    for e in route:
        if not net.hasEdge(e):
            raise ValueError(f"{what}: edge {e!r} is not in {scen.net_file.name}")
    for a, b in zip(route, route[1:]):
        if net.getEdge(b) not in net.getEdge(a).getOutgoing():
            raise ValueError(f"{what}: edge {a!r} does not lead to {b!r}")
    first = net.getEdge(route[0])
    lane = row["depart_lane"]
    if not 0 <= lane < first.getLaneNumber() or not first.getLane(lane).allows("passenger"):
        raise ValueError(f"{what}: depart_lane {lane} is not a car lane of {route[0]!r}")
    if not 0 <= row["depart_pos_m"] < first.getLength():
        raise ValueError(f"{what}: depart_pos_m {row['depart_pos_m']} is off edge {route[0]!r}")


def load(scenario: str, variant: str = "") -> Scenario:
    """The benchmark scenario (variant '') or one of its variants, validated against the net."""
    scen = sumo_scenarios.load(scenario)
    if not variant:
        return scen
    rows = {r["name"]: r for r in _table().get(scenario, [])}
    if variant not in rows:
        raise ValueError(f"unknown variant {variant!r} of {scenario}; valid: {', '.join(rows) or '(none)'}")
    row, what = rows[variant], f"{VARIANTS_FILE.name} [{scenario}] {variant}"
    _check_route(scen, row, what)
    route = tuple(row["route"])
    first_end = _goal_xy(scen.net_file, route[0], 1e9)
    extra = {"time_limit_s": float(row["time_limit_s"])} if "time_limit_s" in row else {}
    return dataclasses.replace(
        scen, name=f"{scenario}{SEP}{variant}", ego_route=route, ego_depart_lane=int(row["depart_lane"]),
        ego_depart_pos_m=float(row["depart_pos_m"]),
        goal_xy_m=_goal_xy(scen.net_file, route[-1], float(row.get("goal_pos_m", DEFAULT_GOAL_POS_M))),
        merge_xy_m=first_end, **extra)


def draw(scenario: str, seed: int) -> str:
    """The variant of one collection episode: uniform over ['' (benchmark), *names], seeded by
    (seed, scenario) so every scenario's sequence is independent and reproducible."""
    options = ["", *names(scenario)]
    key = sum(scenario.encode())  # stable across processes (str hash is salted)
    return options[int(np.random.default_rng([seed, key]).integers(len(options)))]
