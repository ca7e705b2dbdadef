"""`p2dbm scenarios`: list the merge scenarios (name, time limit, ego route length, flows, description)."""
from __future__ import annotations

import argparse
import math
import xml.etree.ElementTree as ET

import sumo_scenarios


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--names", action="store_true", help="print only the names, one a line")


def _project_m(shape: list[tuple[float, float]], p: tuple[float, float]) -> tuple[float, float]:
    """(distance from p to the polyline, arc length of the nearest point)."""
    best, s0 = (math.inf, 0.0), 0.0
    for (ax, ay), (bx, by) in zip(shape, shape[1:]):
        seg = math.hypot(bx - ax, by - ay)
        u = 0.0 if seg == 0 else max(0.0, min(1.0, ((p[0] - ax) * (bx - ax) + (p[1] - ay) * (by - ay)) / seg**2))
        d = math.hypot(ax + u * (bx - ax) - p[0], ay + u * (by - ay) - p[1])
        best = min(best, (d, s0 + u * seg))
        s0 += seg
    return best


def _route_length_m(sc: sumo_scenarios.Scenario) -> float:
    """Distance from the ego depart position to the goal along its route edges (junction lanes not counted)."""
    lanes: dict[str, list[tuple[float, list[tuple[float, float]]]]] = {}
    for edge in ET.parse(sc.net_file).getroot().iter("edge"):
        if edge.get("function") is None:
            lanes[edge.get("id")] = [(float(l.get("length")),
                                      [tuple(map(float, xy.split(","))) for xy in l.get("shape").split()])
                                     for l in edge.findall("lane")]
    if any(e not in lanes for e in sc.ego_route):
        return math.nan
    *before, last = sc.ego_route
    to_goal = min(_project_m(shape, sc.goal_xy_m) for _, shape in lanes[last])[1]
    return sum(max(l for l, _ in lanes[e]) for e in before) + to_goal - sc.ego_depart_pos_m


def main(args: argparse.Namespace) -> int:
    names = sumo_scenarios.names()
    if args.names:
        print("\n".join(names))
        return 0
    rows = []
    for name in names:
        sc = sumo_scenarios.load(name)
        rows.append((name, f"{sc.time_limit_s:.0f} s", f"{_route_length_m(sc):.0f} m", str(len(sc.flows)), sc.description))
    header = ("scenario", "limit", "route", "flows", "description")
    widths = [max(len(r[i]) for r in rows + [header]) for i in range(4)]
    for r in [header] + rows:
        print("  ".join(c.ljust(w) for c, w in zip(r[:4], widths)) + "  " + r[4])
    print(f"{len(rows)} scenarios")
    return 0
