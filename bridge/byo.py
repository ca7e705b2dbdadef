"""Bring your own network: any SUMO .net.xml with a drivable route becomes a Scenario.

Traffic, in order of preference:
1. the network's own demand: `--routes FILE.rou.xml[,FILE2...]`, or `--sumocfg FILE.sumocfg`
   (its net-file and route-files); SUMO loads those files beside the ego's route;
2. otherwise seeded Poisson flows (bridge/traffic.py draws the drivers from the seed) on every
   lane that feeds or crosses the ego's path: each edge entering a junction of the path, routed
   onto the path (feeding: e.g. the main line an on-ramp merges into) or across it (crossing),
   plus the other lanes of the ego's start edge; `rate_vps` per lane (0.5 saturates a lane).

Goal: on the last edge's rightmost car lane, 5 m before its end (`route_goal`); reaching the
end of the last edge on any lane also counts (bridge/rules.py). Time limit: unless given, twice the free-flow time of the route (its edge lengths over their
speed limits) plus 20 s, within [30, 600] s. Warm-up before the ego appears: the longest
free-flow time of a seeded flow's route, within [20, 120] s (60 s with the user's demand).
"""
from __future__ import annotations

import json
import shutil
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

import sumo_scenarios

GOAL_BEFORE_END_M = 5.0
"""The goal lies this far before the end of the route's last lane (on the lane, not on the
chord of its shape: on a bending last edge the chord was tens of metres off the road)."""
EXTEND_M = 150.0
"""Seeded flows start this far upstream of the junction they feed or cross (when the network
has edges there) and run on this far beyond it, so drivers arrive at speed."""


def read_sumocfg(path: Path) -> tuple[Path, tuple[Path, ...]]:
    """(net file, route files) of a .sumocfg, paths relative to its folder."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"SUMO config {path} does not exist")
    try:
        root = ET.parse(path).getroot()
    except ET.ParseError as e:
        raise ValueError(f"{path} is not a readable SUMO config ({e})") from None

    def value(tag: str) -> str | None:
        el = root.find(f".//{tag}")
        return el.get("value") if el is not None else None

    net = value("net-file")
    if not net:
        raise ValueError(f"{path} names no <net-file>")
    routes = tuple(path.parent / r.strip() for r in (value("route-files") or "").split(",") if r.strip())
    return path.parent / net, routes


def _chain(edge, forward: bool, length_m: float, avoid: set[str]) -> list:
    """Edges continuing from `edge` (forward: downstream, else upstream), up to length_m,
    never through an edge in `avoid` (the ego's path)."""
    out, cur, total = [], edge, 0.0
    while total < length_m:
        nxt = cur.getOutgoing() if forward else cur.getIncoming()
        cands = sorted((e for e in nxt if e.allows("passenger") and e not in out and e is not edge
                        and e.getID() not in avoid), key=lambda e: e.getID())
        if not cands:
            break
        cur = cands[0]
        out.append(cur)
        total += cur.getLength()
    return out if forward else out[::-1]


def _connected(route: list) -> bool:
    return all(b in a.getOutgoing() for a, b in zip(route, route[1:]))


def ego_path_flows(net, path: list, ego_lane: int, rate_vps: float) -> tuple[sumo_scenarios.Flow, ...]:
    """Seeded flows on every lane that feeds or crosses the ego's path (see the module docstring)."""
    on_path = {e.getID(): k for k, e in enumerate(path)}
    routes: list[tuple[list, int]] = []  # (edges, lane count on edges[0])
    start = [ln.getIndex() for ln in path[0].getLanes() if ln.allows("passenger")]
    flows = [sumo_scenarios.Flow(tuple(e.getID() for e in path), i, rate_vps) for i in start if i != ego_lane]
    seen: set[tuple[str, ...]] = set()
    for node in dict.fromkeys(e.getToNode() for e in path[:-1]):
        for src in sorted(node.getIncoming(), key=lambda e: e.getID()):
            if src.getID() in on_path or not src.allows("passenger"):
                continue
            for dst in sorted(src.getOutgoing(), key=lambda e: e.getID()):
                if not dst.allows("passenger") or dst.getID() == src.getID():
                    continue
                up = _chain(src, False, EXTEND_M, set(on_path))
                if dst.getID() in on_path:  # feeding: along the rest of the ego's path
                    tail = path[on_path[dst.getID()]:]
                else:  # crossing
                    tail = [dst, *_chain(dst, True, EXTEND_M, set(on_path))]
                route = [*up, src, *tail]
                if not _connected(route):
                    route = [src, *tail]
                ids = tuple(e.getID() for e in route)
                if ids in seen or not _connected(route):
                    continue
                seen.add(ids)
                routes.append((route, len(route[0].getLanes())))
    for route, _ in routes:
        ids = tuple(e.getID() for e in route)
        for ln in route[0].getLanes():
            if ln.allows("passenger"):
                flows.append(sumo_scenarios.Flow(ids, ln.getIndex(), rate_vps))
    return tuple(flows)


def _free_flow_s(net, edge_ids: tuple[str, ...]) -> float:
    return sum(net.getEdge(e).getLength() / max(net.getEdge(e).getSpeed(), 1.0) for e in edge_ids)


def route_time_limit_s(path: list, depart_pos_m: float) -> float:
    free_flow_s = sum(e.getLength() / max(e.getSpeed(), 1.0) for e in path) - depart_pos_m / max(path[0].getSpeed(), 1.0)
    return float(np.clip(2.0 * free_flow_s + 20.0, 30.0, 600.0))


def route_goal(last_edge) -> tuple[float, float]:
    """The goal of a route ending on `last_edge` (a sumolib edge): on its rightmost car lane
    (the lane the ego's route polyline follows), GOAL_BEFORE_END_M before the lane's end, so
    the success radius covers the end of the route on that lane."""
    import sumolib  # lazy: sumolib (the sim extra)

    lane = next(ln for ln in last_edge.getLanes() if ln.allows("passenger"))
    x, y = sumolib.geomhelper.positionAtShapeOffset(lane.getShape(), max(lane.getLength() - GOAL_BEFORE_END_M, 0.0))
    return round(float(x), 2), round(float(y), 2)


def byo_scenario(net_file: Path | None, from_edge: str | None, to_edge: str | None, rate_vps: float,
                 time_limit_s: float | None = None, routes: tuple[Path, ...] = (),
                 sumocfg: Path | None = None) -> sumo_scenarios.Scenario:
    """A Scenario for `net_file` (or the net of `sumocfg`) from `from_edge` to `to_edge`.
    ValueError / FileNotFoundError with a one-line reason for a missing file, unknown edges
    or a route with no path."""
    import sumolib  # lazy: sumolib (the sim extra; 0.2 s to import), only for --net/--sumocfg

    if sumocfg is not None:
        cfg_net, cfg_routes = read_sumocfg(sumocfg)
        net_file = net_file or cfg_net
        routes = tuple(routes) or cfg_routes
    if net_file is None:
        raise ValueError("--routes needs --net FILE.net.xml (or --sumocfg)")
    net_file = Path(net_file)
    if not net_file.is_file():
        raise FileNotFoundError(f"network file {net_file} does not exist")
    for f in routes:
        if not Path(f).is_file():
            raise FileNotFoundError(f"route file {f} does not exist")
    if not from_edge or not to_edge:
        raise ValueError("--net needs --from EDGE and --to EDGE")
    try:
        net = sumolib.net.readNet(str(net_file))
    except Exception as e:  # sumolib raises plain exceptions on broken XML
        raise ValueError(f"{net_file} is not a readable SUMO network ({type(e).__name__})") from None
    for e in (from_edge, to_edge):
        if not net.hasEdge(e):
            sample = ", ".join(sorted(x.getID() for x in net.getEdges())[:8])
            raise ValueError(f"edge {e!r} is not in {net_file.name} (edges include: {sample}, ...)")
    path, _ = net.getShortestPath(net.getEdge(from_edge), net.getEdge(to_edge), vClass="passenger")
    if not path:
        raise ValueError(f"no drivable path from {from_edge} to {to_edge} in {net_file.name}")
    route = tuple(e.getID() for e in path)
    goal = route_goal(path[-1])
    lanes = [ln.getIndex() for ln in path[0].getLanes() if ln.allows("passenger")]
    ego_lane = lanes[0]
    depart_pos = min(5.0, path[0].getLength() / 2)
    # a standing ego cannot be inserted into a lane with a continuous stream: no flow starts in its lane
    flows = () if routes else ego_path_flows(net, list(path), ego_lane, rate_vps)
    if not flows and not routes:  # a lone road: traffic behind the ego in its own lane
        flows = (sumo_scenarios.Flow(route, ego_lane, rate_vps),)
    limit = time_limit_s if time_limit_s is not None else route_time_limit_s(list(path), depart_pos)
    # warm-up: long enough for the seeded drivers to fill their routes up to the ego's path
    warmup = 60.0 if routes else float(np.clip(max(_free_flow_s(net, f.route) for f in flows), 20.0, 120.0))
    return sumo_scenarios.Scenario(
        name=f"byo:{net_file.stem}", description=f"{net_file.name} from {from_edge} to {to_edge}",
        folder=net_file.parent, net_file=net_file, ego_route=route, ego_depart_lane=ego_lane,
        ego_depart_pos_m=depart_pos, goal_xy_m=goal, merge_xy_m=goal,
        time_limit_s=limit, static_limit_s=min(6.0, limit), warmup_s=warmup, flows=flows,
        route_files=tuple(Path(f) for f in routes))


def write_folder(scen: sumo_scenarios.Scenario, folder: Path) -> Path:
    """A scenario folder of `scen` (from `byo_scenario`) that `sumo_scenarios.load` reads:
    folder/net.net.xml and the route files copied in, folder/scenario.toml. Returns the toml."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(scen.net_file, folder / "net.net.xml")
    routes: list[str] = []
    for f in scen.route_files:
        name = Path(f).name if Path(f).name not in routes else f"{len(routes)}_{Path(f).name}"
        shutil.copyfile(f, folder / name)
        routes.append(name)
    q = json.dumps  # a JSON string or list of strings is a TOML basic string / array
    lines = [f"# written by `p2dbm scenario new` from {q(str(scen.net_file))}",
             f"description = {q(scen.description)}", f"time_limit_s = {scen.time_limit_s:.1f}",
             f"static_limit_s = {scen.static_limit_s:.1f}", "", "[ego]", f"route = {q(list(scen.ego_route))}",
             f"depart_lane = {scen.ego_depart_lane}", f"depart_pos_m = {scen.ego_depart_pos_m:.2f}",
             f"goal_xy_m = [{scen.goal_xy_m[0]:.2f}, {scen.goal_xy_m[1]:.2f}]  # on the last edge, near its end",
             f"merge_xy_m = [{scen.merge_xy_m[0]:.2f}, {scen.merge_xy_m[1]:.2f}]", "", "[traffic]",
             f"warmup_s = {scen.warmup_s:.1f}"]
    if routes:
        lines.append(f"route_files = {q(routes)}  # the network's own demand")
    for f in scen.flows:
        lines += ["", "[[traffic.flow]]", f"route = {q(list(f.route))}", f"depart_lane = {f.depart_lane}",
                  f"rate_vps = {f.rate_vps:g}"]
    path = folder / "scenario.toml"
    path.write_text("\n".join(lines) + "\n")
    return path
