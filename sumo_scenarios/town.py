"""A town of long routes, the paper's second experiment (Table II): one network, 36 routes of
1-3 km, each a chain of interactions, scored in driving score (bridge/route_score.py).

    python -m sumo_scenarios.town --out DIR       # DIR/town/ (plain XML, net.net.xml), DIR/town_00 .. town_35
    python -m sumo_scenarios.town --check         # regenerate into a temp dir, compare with town_digest.json
    p2dbm eval --scenarios DIR ...                 # every route folder under DIR

The network (x east, y north, metres; built from plain XML with netconvert like the suite's):
a 4 x 3 grid of junctions 250 m apart (`J<col><row>`), two-way streets with sidewalks at 50 km/h
(row 1 an avenue of two lanes each way; rows have priority over columns), a 150 m stub beyond
every border junction (where traffic enters and leaves), and south of the grid an 80 km/h
expressway that an on-ramp from J10's south stub joins (a 150 m acceleration lane that ends),
that drops from two lanes to one at a zipper and that leaves into J30's east stub:

    row 2 (y = 500)  J02 priority, zebras | J12 roundabout | J22 all-way stop | J32 traffic light
    row 1 (y = 250)  J01 all-way stop     | J11 traffic light, zebras | J21 traffic light | J31 priority, zebras
    row 0 (y = 0)    J00 traffic light    | J10 priority (on-ramp south) | J20 roundabout | J30 all-way stop

Stop signs stand on every arm of a stop junction (SUMO's allway_stop): with stop signs on the
minor arms only (priority_stop) the minor queues starved behind the avenue's traffic and jammed
the grid within 2-4 minutes of a route.
    expressway (y = -300): x_up, x_main, ramp -> x_accel (lane ends), x_mid -> zipper -> x_out, x_exit -> J30

Route `i` is drawn from a generator seeded by (TOWN_KEY, i): an entry stub, one or two junctions
to pass, an exit stub, the shortest paths between them; kept when it is 1-3 km long, uses no
edge twice and passes junctions of at least three kinds (every third route takes the
expressway). Its scenario folder holds scenario.toml (`[scoring] mode = "route"`, the network
`../town/net.net.xml`), with seeded traffic on every lane that enters a junction of the route
(each flow crosses or joins the route there and leaves it within a junction or two) and
pedestrians along both sidewalks through every zebra junction of the route.
"""
from __future__ import annotations

import argparse
import hashlib
import json
import math
import sys
import tempfile
from pathlib import Path

import numpy as np

from sumo_scenarios.generate import LANE_W_M, URBAN_MPS, Plain, _arc, netconvert, write_plain

TOWN_KEY = 300_036
"""Seeds route i's generator with (TOWN_KEY, i): the routes are fixed by this number."""
N_ROUTES = 36
DIGEST = Path(__file__).resolve().parent / "town_digest.json"
BLOCK_M = 250.0
STUB_M = 150.0
COLS, ROWS = 4, 3
RING_R_M = 20.0
EXPRESS_MPS = 22.22  # 80 km/h
RAMP_MPS = 16.67  # 60 km/h
SIDEWALK = {"sidewalkWidth": "2.00"}
KIND = {  # junction -> kind (the docstring's map)
    "J00": "signal", "J10": "priority", "J20": "roundabout", "J30": "stop",
    "J01": "stop", "J11": "signal", "J21": "signal", "J31": "priority",
    "J02": "priority", "J12": "roundabout", "J22": "stop", "J32": "signal",
}
ZEBRAS = ("J02", "J11", "J31")
NODE_TYPE = {"signal": "traffic_light", "priority": "priority", "stop": "allway_stop"}
LENGTH_RANGE_M = (1000.0, 3000.0)
ARM_RATE_RANGE_VPS = (0.06, 0.14)
"""Vehicles/s per approach of a junction of the route, shared by its turns and lanes: the grid
carries 150-180 cars around a route and keeps moving for 7 minutes; at 0.08-0.18 the roundabout
and zebra approaches of the longest route jammed after 5 minutes, at 0.15-0.30 the grid within 3."""
LEAD_RATE_RANGE_VPS = (0.10, 0.20)  # per lane of the ego's first edge
PEDESTRIAN_PPS = 0.05  # per sidewalk and zebra junction, as driveway_exit
SPEED_LIMIT_MPS = URBAN_MPS
STATIC_LIMIT_S = 20.0
"""Standing with the way ahead free this long ends a town route (static; the suite's 6 s would
end most routes at their first stop sign or yield line, where a driver waits for a gap in the
dense cross traffic)."""
WAIT_LIMIT_S = 180.0
"""Standing this long in all ends it (the Leaderboard's blocked agent: 180 s without moving; the
suite's 60 s is shorter than a queue through two cycles of an 84 s light)."""


def _xy(c: int, r: int) -> tuple[float, float]:
    return c * BLOCK_M, r * BLOCK_M


def _stubs() -> dict[str, tuple[str, float, float]]:
    """stub node -> (the border junction it hangs off, x, y)."""
    out = {}
    for c in range(COLS):
        out[f"S{c}"] = (f"J{c}0", c * BLOCK_M, -STUB_M)
        out[f"N{c}"] = (f"J{c}{ROWS - 1}", c * BLOCK_M, (ROWS - 1) * BLOCK_M + STUB_M)
    for r in range(ROWS):
        out[f"W{r}"] = (f"J0{r}", -STUB_M, r * BLOCK_M)
        out[f"E{r}"] = (f"J{COLS - 1}{r}", (COLS - 1) * BLOCK_M + STUB_M, r * BLOCK_M)
    return out


def _side(a: tuple[float, float], b: tuple[float, float]) -> str:
    """Which side of a junction at a the neighbour at b lies on: e, n, w or s."""
    dx, dy = b[0] - a[0], b[1] - a[1]
    return ("e" if dx > 0 else "w") if abs(dx) > abs(dy) else ("n" if dy > 0 else "s")


def network() -> Plain:
    p = Plain()
    pos: dict[str, tuple[float, float]] = {}
    for c in range(COLS):
        for r in range(ROWS):
            j = f"J{c}{r}"
            pos[j] = _xy(c, r)
            if KIND[j] == "roundabout":
                for k, a in (("e", 0.0), ("n", 90.0), ("w", 180.0), ("s", 270.0)):
                    p.node(f"{j}{k}", pos[j][0] + RING_R_M * math.cos(math.radians(a)),
                           pos[j][1] + RING_R_M * math.sin(math.radians(a)))
            else:
                p.node(j, *pos[j], NODE_TYPE[KIND[j]])
    stubs = _stubs()
    for s, (_, x, y) in stubs.items():
        pos[s] = (x, y)
        p.node(s, x, y)

    def end(j: str, other: str) -> str:  # the node an arm of j towards `other` ends on
        return f"{j}{_side(pos[j], pos[other])}" if j in KIND and KIND[j] == "roundabout" else j

    links = [(f"J{c}{r}", f"J{c + 1}{r}") for c in range(COLS - 1) for r in range(ROWS)]
    links += [(f"J{c}{r}", f"J{c}{r + 1}") for c in range(COLS) for r in range(ROWS - 1)]
    links += [(j, s) for s, (j, _, _) in stubs.items()]
    for a, b in links:
        row = abs(pos[a][1] - pos[b][1]) < 1.0  # east-west: the major road
        lanes = 2 if row and abs(pos[a][1] - BLOCK_M) < 1.0 else 1  # row 1: the avenue
        for u, v in ((a, b), (b, a)):
            p.edge(f"{u}_{v}", end(u, v), end(v, u), lanes, SPEED_LIMIT_MPS, 3 if row else 2, **SIDEWALK)
    for j in (j for j, k in KIND.items() if k == "roundabout"):
        sides = ("e", "n", "w", "s")
        ring = []
        for i, k in enumerate(sides):  # counter-clockwise
            nxt = sides[(i + 1) % 4]
            ring.append(f"{j}_{k}{nxt}")
            a0 = 90.0 * i
            p.edge(ring[-1], f"{j}{k}", f"{j}{nxt}", 1, 8.33, 5,
                   shape=_arc(pos[j][0], pos[j][1], RING_R_M, a0, a0 + 90.0))
        p.roundabouts.append({"nodes": " ".join(f"{j}{k}" for k in sides), "edges": " ".join(ring)})
    for j in ZEBRAS:  # zebras over the minor arms (columns); at a light over every arm
        arms = [(u, v) for u, v in links if j in (u, v)]
        for u, v in arms:
            other = v if u == j else u
            if KIND[j] == "signal" or abs(pos[j][1] - pos[other][1]) > 1.0:
                p.crossings.append({"node": j, "edges": f"{j}_{other} {other}_{j}", "priority": "true",
                                    "width": "3.00"})
    # the expressway: on-ramp from J10's south stub, acceleration lane, lane drop, exit to J30's east stub
    p.node("XW", -400, -300); p.node("XA", 0, -300); p.node("XB", 350, -300); p.node("XC", 500, -300)
    p.node("XZ", 800, -300, "zipper"); p.node("XX", 1000, -300)
    y0 = -300 - 1.5 * LANE_W_M  # the acceleration lane's centre (lanes spread right of the shape)
    p.edge("x_up", "XW", "XA", 2, EXPRESS_MPS, 4); p.edge("x_main", "XA", "XB", 2, EXPRESS_MPS, 4)
    p.edge("ramp", "S1", "XB", 1, RAMP_MPS, 1,
           shape=[(250, -150), (262, -200), (290, -250), (325, y0 + 1.0), (350, y0)])
    p.edge("x_accel", "XB", "XC", 3, EXPRESS_MPS, 4)
    p.edge("x_mid", "XC", "XZ", 2, EXPRESS_MPS, 4)
    p.edge("x_out", "XZ", "XX", 1, EXPRESS_MPS, 4)
    p.edge("x_exit", "XX", "E0", 1, RAMP_MPS, 4, shape=[(1000, -300), (1040, -250), (1030, -100), (900, 0)])
    p.conn("ramp", "x_accel", 0, 0)
    p.conn("x_main", "x_accel", 0, 1); p.conn("x_main", "x_accel", 1, 2)
    p.conn("x_accel", "x_mid", 1, 0); p.conn("x_accel", "x_mid", 2, 1)
    p.conn("x_mid", "x_out", 0, 0); p.conn("x_mid", "x_out", 1, 0)
    p.conn("x_out", "x_exit", 0, 0)
    p.conn("J10_S1", "ramp", 1, 0)
    p.conn("x_exit", f"E0_J{COLS - 1}0", 0, 1)
    return p


# ---- routes ---------------------------------------------------------------------------------

def _net(net_file: Path):
    import sumolib  # lazy: the sim extra (static geometry only)

    return sumolib.net.readNet(str(net_file), withInternal=False)


def junction_of(node_id: str) -> str | None:
    """The town junction a SUMO node belongs to (a ring node is its roundabout's), or None."""
    j = node_id[:3]
    return j if j in KIND and (node_id == j or KIND[j] == "roundabout") else None


def passes(net, route: list[str]) -> list[str]:
    """What a route meets, in order: town junctions, 'onramp' and 'lane_drop' (deduplicated in a row)."""
    out: list[str] = []
    for e in route[:-1]:
        node = net.getEdge(e).getToNode().getID()
        what = junction_of(node) or {"XB": "onramp", "XZ": "lane_drop"}.get(node)
        if what and (not out or out[-1] != what):
            out.append(what)
    return out


def kinds(net, route: list[str]) -> set[str]:
    k = set()
    for w in passes(net, route):
        k.add(KIND.get(w, w))
        if w in ZEBRAS:
            k.add("zebra")
    return k


def _path(net, a: str, b: str) -> list[str]:
    path, _ = net.getShortestPath(net.getEdge(a), net.getEdge(b), vClass="passenger")
    return [e.getID() for e in path] if path else []


def _entry(net, stub: str) -> str:
    return f"{stub}_{_stubs()[stub][0]}"


def _exit(net, stub: str) -> str:
    return f"{_stubs()[stub][0]}_{stub}"


def draw_route(net, i: int, taken: tuple[tuple[str, ...], ...] = (), tries: int = 500) -> list[str]:
    """Route i's edges (a pure function of i, the network and the routes `taken` before it,
    which it never repeats); see the module docstring."""
    rng = np.random.default_rng([TOWN_KEY, i])
    stubs = sorted(_stubs())
    juncs = sorted(KIND)
    express = i % 3 == 2
    for _ in range(tries):
        a, b = (str(s) for s in rng.choice(stubs, 2, replace=False))
        legs = [_entry(net, a)]
        if express:  # the expressway: to J10's south stub, up the ramp, out past J30
            legs += ["J10_S1", "x_exit"]
        else:
            for j in rng.choice(juncs, int(rng.integers(1, 3)), replace=False):
                out = sorted(e.getID() for e in net.getEdges() if e.getID().startswith(f"{j}_"))
                legs.append(out[int(rng.integers(len(out)))])
        legs.append(_exit(net, b))
        route: list[str] = [legs[0]]
        for u, v in zip(legs, legs[1:]):
            leg = _path(net, u, v)
            route = route + leg[1:] if leg and route else []
        if not route or len(set(route)) != len(route) or (express and "ramp" not in route) or tuple(route) in taken:
            continue
        seen = passes(net, route)
        if any(a == c for a, c in zip(seen, seen[2:])):  # back through the junction it just left
            continue
        length = sum(net.getEdge(e).getLength() for e in route)
        if LENGTH_RANGE_M[0] <= length <= LENGTH_RANGE_M[1] and len(kinds(net, route)) >= 3:
            return route
    raise RuntimeError(f"town route {i}: no route of 1-3 km through three kinds of junction in {tries} draws")


# ---- traffic around a route -------------------------------------------------------------------

def _turn(a, b) -> float:
    """|heading change| in radians from the end of edge a to the start of edge b."""
    sa, sb = a.getShape(), b.getShape()
    ha = math.atan2(sa[-1][1] - sa[-2][1], sa[-1][0] - sa[-2][0])
    hb = math.atan2(sb[1][1] - sb[0][1], sb[1][0] - sb[0][0])
    return abs((hb - ha + math.pi) % (2 * math.pi) - math.pi)


def _cars(edge) -> list[int]:
    return [ln.getIndex() for ln in edge.getLanes() if ln.allows("passenger")]


def _onward(edge, on_route: set[str], min_m: float = STUB_M) -> list:
    """Edges after `edge`, the straightest first, until off the route and min_m travelled."""
    out, cur, total = [], edge, 0.0
    while (total < min_m or cur.getID() in on_route) and len(out) < 12:
        nxt = sorted((e for e in cur.getOutgoing() if _cars(e) and e not in out and e is not edge),
                     key=lambda e: (e.getID() in on_route, _turn(cur, e), e.getID()))
        if not nxt:
            break
        cur = nxt[0]
        out.append(cur)
        total += cur.getLength()
    return out


def _upstream(edge, on_route: set[str], min_m: float = STUB_M) -> list:
    out, cur, total = [], edge, edge.getLength()
    while total < min_m:
        prev = sorted((e for e in cur.getIncoming() if _cars(e) and e.getID() not in on_route and e not in out
                       and e is not edge), key=lambda e: (_turn(e, cur), e.getID()))
        if not prev:
            break
        cur = prev[0]
        out.insert(0, cur)
        total += cur.getLength()
    return out


def route_flows(net, route: list[str], rng: np.random.Generator) -> list[dict]:
    """Seeded flows on every car lane entering a junction of the route from off it: each turns
    across or onto the route there and leaves it as soon as it can (then 150 m on)."""
    on = set(route)
    flows, seen = [], set()
    nodes = dict.fromkeys(net.getEdge(e).getToNode() for e in route[:-1])
    for node in nodes:
        for src in sorted(node.getIncoming(), key=lambda e: e.getID()):
            if src.getID() in on or not _cars(src):
                continue
            arm = []
            for dst in sorted(src.getOutgoing(), key=lambda e: e.getID()):
                if not _cars(dst):
                    continue
                edges = [*_upstream(src, on), src, dst, *_onward(dst, on)]
                ids = tuple(e.getID() for e in edges)
                if ids in seen or len(set(ids)) != len(ids):
                    continue
                seen.add(ids)
                arm += [(ids, lane) for lane in _cars(edges[0])]
            rate = float(rng.uniform(*ARM_RATE_RANGE_VPS)) / max(len(arm), 1)
            flows += [{"route": list(ids), "depart_lane": lane, "rate_vps": max(round(rate, 3), 0.01)}
                      for ids, lane in arm]
    first = net.getEdge(route[0])  # and traffic ahead of the ego along its first edges
    ids = [first.getID(), *(e.getID() for e in _onward(first, set(route[:1])))]
    for lane in _cars(first):
        flows.append({"route": ids, "depart_lane": lane, "rate_vps": round(float(rng.uniform(*LEAD_RATE_RANGE_VPS)), 3)})
    return flows


def route_pedestrians(net, route: list[str]) -> list[dict]:
    """Walks along both sidewalks through every zebra junction the route passes: each one
    crosses the zebras over the minor arms (at a light, walks along the columns too)."""
    out = []
    for j in dict.fromkeys(w for w in passes(net, route) if w in ZEBRAS):
        c, r = int(j[1]), int(j[2])
        pairs = [((c - 1, r), (c + 1, r))] + ([((c, r - 1), (c, r + 1))] if KIND[j] == "signal" else [])
        for a, b in pairs:
            na, nb = (_name(*a), _name(*b))
            out.append({"edges": [f"{na}_{j}", f"{j}_{nb}"], "rate_pps": PEDESTRIAN_PPS})
            out.append({"edges": [f"{nb}_{j}", f"{j}_{na}"], "rate_pps": PEDESTRIAN_PPS})
    return out


def _name(c: int, r: int) -> str:
    """The junction or stub at grid position (c, r)."""
    if c < 0:
        return f"W{r}"
    if c >= COLS:
        return f"E{r}"
    if r < 0:
        return f"S{c}"
    if r >= ROWS:
        return f"N{c}"
    return f"J{c}{r}"


# ---- writing ----------------------------------------------------------------------------------

def name(i: int) -> str:
    return f"town_{i:02d}"


def _goal(net, edge: str) -> tuple[float, float]:
    """On the last edge's rightmost car lane, 5 m before its end (as bridge/byo.py)."""
    import sumolib

    lane = [ln for ln in net.getEdge(edge).getLanes() if ln.allows("passenger")][0]
    return sumolib.geomhelper.positionAtShapeOffset(lane.getShape(), lane.getLength() - 5.0)


def write_route(net, i: int, root: Path | None, taken: tuple[tuple[str, ...], ...] = ()) -> dict:
    """Route i as the scenario folder root/town_<i>; returns its summary (edges, length, passes)."""
    route = draw_route(net, i, taken)
    rng = np.random.default_rng([TOWN_KEY, i, 1])
    edges = [net.getEdge(e) for e in route]
    depart_pos = 10.0
    length = sum(e.getLength() for e in edges) - depart_pos - 5.0
    free_flow = sum(e.getLength() / e.getSpeed() for e in edges)
    time_limit = float(min(600.0, round(2.0 * free_flow + 20.0)))
    first_j = next(n for n in (e.getToNode() for e in edges) if junction_of(n.getID()))
    goal = _goal(net, route[-1])
    seen = passes(net, route)
    lines = [f'description = "town route {i}: {length / 1000:.2f} km through {", ".join(seen)}"',
             f"time_limit_s = {time_limit:.1f}", f"static_limit_s = {STATIC_LIMIT_S:.1f}",
             f"wait_limit_s = {WAIT_LIMIT_S:.1f}", 'net_file = "../town/net.net.xml"', "",
             "[scoring]", 'mode = "route"', "",
             "[ego]", f"route = {json.dumps(route)}", f"depart_lane = {_cars(edges[0])[0]}",
             f"depart_pos_m = {depart_pos:.1f}", f"goal_xy_m = [{goal[0]:.2f}, {goal[1]:.2f}]",
             f"merge_xy_m = [{first_j.getCoord()[0]:.2f}, {first_j.getCoord()[1]:.2f}]", "",
             "[traffic]", "warmup_s = 60.0", "speed_factor_range = [0.7, 1.3]", "min_gap_range_m = [2.0, 6.0]"]
    for f in route_flows(net, route, rng):
        lines += ["", "[[traffic.flow]]", f"route = {json.dumps(f['route'])}", f"depart_lane = {f['depart_lane']}",
                  f"rate_vps = {f['rate_vps']:.3f}", 'depart_speed = "max"']
    for p in route_pedestrians(net, route):
        lines += ["", "[[pedestrians]]", f"edges = {json.dumps(p['edges'])}", f"rate_pps = {p['rate_pps']:.2f}"]
    summary = {"name": name(i), "edges": route, "length_m": round(length, 1), "passes": seen,
               "kinds": sorted(kinds(net, route)), "time_limit_s": time_limit}
    if root is None:
        return summary
    folder = root / name(i)
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "scenario.toml").write_text(f"# generated by sumo_scenarios/town.py (route {i}); do not edit\n"
                                          + "\n".join(lines) + "\n")
    return summary


def build(root: Path, ids: list[int] | None = None) -> list[Path]:
    """Write the town (root/town/) and its route folders; deterministic. Returns every file written."""
    root = Path(root)
    plain = write_plain(network(), root / "town" / "plain", "town")
    net_file = netconvert(plain, root / "town" / "net.net.xml", "town")
    net = _net(net_file)
    routes: list[dict] = []
    for i in range(N_ROUTES):  # every route, as each avoids the ones before it; written when asked for
        r = write_route(net, i, root if ids is None or i in ids else None, tuple(tuple(x["edges"]) for x in routes))
        routes.append(r)
    routes = [r for i, r in enumerate(routes) if ids is None or i in ids]
    (root / "town" / "routes.json").write_text(json.dumps(routes, indent=1) + "\n")
    return [*plain, net_file, root / "town" / "routes.json", *(root / r["name"] / "scenario.toml" for r in routes)]


def digest(root: Path, files: list[Path]) -> dict[str, str]:
    return {str(f.relative_to(root)): hashlib.sha256(f.read_bytes()).hexdigest() for f in sorted(files)}


def check() -> int:
    """Regenerate into a temp dir and compare every file's digest with town_digest.json."""
    with tempfile.TemporaryDirectory() as tmp:
        got = digest(Path(tmp), build(Path(tmp)))
    want = json.loads(DIGEST.read_text()) if DIGEST.is_file() else {}
    bad = sorted(k for k in set(got) | set(want) if got.get(k) != want.get(k))
    if bad:
        print(f"town: {len(bad)} file(s) differ from {DIGEST.name} (run python -m sumo_scenarios.town --write-digest "
              f"after a deliberate change): {', '.join(bad[:5])}", file=sys.stderr)
        return 1
    print(f"town: {len(got)} files as {DIGEST.name} says")
    return 0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m sumo_scenarios.town", description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, help="folder to write the town and its route folders into")
    ap.add_argument("--check", action="store_true", help="regenerate into a temp dir and compare with town_digest.json")
    ap.add_argument("--write-digest", action="store_true", help="regenerate and rewrite town_digest.json")
    args = ap.parse_args(argv)
    if args.check:
        return check()
    if args.write_digest:
        with tempfile.TemporaryDirectory() as tmp:
            DIGEST.write_text(json.dumps(digest(Path(tmp), build(Path(tmp))), indent=1, sort_keys=True) + "\n")
        print(f"town: wrote {DIGEST}")
        return 0
    if args.out is None:
        print("town: give --out DIR (or --check)", file=sys.stderr)
        return 2
    try:
        files = build(args.out)
    except OSError as e:
        print(f"town: cannot write to {args.out}: {e.strerror or e}", file=sys.stderr)
        return 2
    routes = json.loads((args.out / "town" / "routes.json").read_text())
    km = [r["length_m"] / 1000 for r in routes]
    print(f"town: {len(routes)} routes of {min(km):.2f}-{max(km):.2f} km -> {args.out} ({len(files)} files)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
