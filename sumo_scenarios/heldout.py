"""A held-out family of merge networks with randomised geometry: is a planner good on merges it
was never tuned on, or only on the ten of the suite?

    python -m sumo_scenarios.heldout --out DIR                 # the reserved set: ids 0-49
    python -m sumo_scenarios.heldout --out DIR --ids 1000-1019 # development networks
    p2dbm eval --scenarios DIR ...                              # every scenario folder under DIR

Network `i` is drawn from its own seeded generator (`spec(i)`), built from plain XML with
netconvert like the suite's, and written with its scenario.toml as a scenario folder
`DIR/heldout_<i>` that `run`, `eval`, `collect` and `summarize` take. Four kinds, uniformly:

    onramp      2-4 main lanes at 60-130 km/h, a ramp of drawn curvature opening a 60-250 m
                acceleration lane that ends; half of them congested past the ramp (30-60 km/h),
                the exit bending left or right on a 250-1500 m radius
    lane_drop   2-4 lanes, the right one (the ego's) ending at a zipper after 120-350 m,
                30-100 km/h, most of them congested at the drop
    roundabout  one lane, radius 12-40 m, four arms at 30-50 km/h; the ego enters from the south
                and takes the first, second or third exit
    signal      a signalised T-junction (netconvert's fixed-time program), a main road of one or
                two lanes each way at 40-70 km/h; the ego turns right or left out of the side road,
                or left off the main road across the oncoming stream (a permissive green)

Demand is drawn per lane (0.4-0.8 vehicles/s), most merges congested past the merge point as in
the suite (dense, slow streams). The ids 0-49 (RESERVED) are the held-out
benchmark: no setting, weight or threshold is ever chosen on them; choose on ids >= 1000
(DEV_START). Goals lie on the last edge's rightmost car lane (read from the built network).
"""
from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

from sumo_scenarios.generate import LANE_W_M, Plain, _arc, netconvert, write_plain

FAMILY_KEY = 290_029
"""Seeds every network's generator with (FAMILY_KEY, id): the family is fixed by this number."""
RESERVED = range(0, 50)
DEV_START = 1000
KINDS = ("onramp", "lane_drop", "roundabout", "signal")
SEEDS = range(0, 4)
"""The traffic seeds of the held-out table (50 networks x 4 seeds)."""


def kmh(v: float) -> float:
    return v / 3.6


def spec(i: int) -> dict:
    """The drawn parameters of network i (a pure function of i)."""
    if i < 0:
        raise ValueError(f"network id must be >= 0, got {i}")
    rng = np.random.default_rng([FAMILY_KEY, i])
    kind = KINDS[int(rng.integers(len(KINDS)))]
    u = lambda lo, hi, step=1.0: float(round(rng.uniform(lo, hi) / step) * step)  # noqa: E731
    s: dict = {"id": i, "kind": kind}
    if kind == "onramp":
        s.update(lanes=int(rng.integers(2, 5)), speed_kmh=u(60, 130, 10), accel_m=u(60, 250, 5),
                 ramp_len_m=u(180, 320, 10), ramp_drop_m=u(40, 100, 5), ramp_bend=u(0.2, 0.7, 0.05),
                 congested=bool(rng.random() < 0.8), zone_kmh=u(30, 60, 10),
                 exit_radius_m=u(250, 1500, 50) * (1 if rng.random() < 0.5 else -1))
    elif kind == "lane_drop":
        s.update(lanes=int(rng.integers(2, 5)), speed_kmh=u(30, 100, 10), drop_m=u(120, 350, 10),
                 congested=bool(rng.random() < 0.9), zone_kmh=u(30, 50, 10))
    elif kind == "roundabout":
        s.update(radius_m=u(12, 40), speed_kmh=u(30, 50, 10), exit=int(rng.integers(1, 4)))
    else:
        s.update(lanes=int(rng.integers(1, 3)), speed_kmh=u(40, 70, 10),
                 turn=("right", "left", "main_left")[int(rng.integers(3))], congested=bool(rng.random() < 0.7),
                 zone_kmh=30.0)
    s["rates_vps"] = [round(float(r), 2) for r in rng.uniform(0.4, 0.8, size=8)]
    return s


# ---- the four kinds: (plain network, ego route, ego start, traffic flows) -------------------------

def _onramp(s: dict) -> tuple[Plain, dict, list[dict]]:
    n, v, zone = s["lanes"], kmh(s["speed_kmh"]), kmh(min(s["zone_kmh"], s["speed_kmh"]))
    vm = zone if s["congested"] else v
    p = Plain()
    L, lr, dy = s["accel_m"], s["ramp_len_m"], s["ramp_drop_m"]
    p.node("U", -700, 0); p.node("A", -300, 0); p.node("B", 0, 0); p.node("C", L, 0)
    y0 = -(n + 0.5) * LANE_W_M  # the centre of the acceleration lane (lanes spread right of the shape)
    p.node("R", -lr, y0 - dy)
    # ramp: a quadratic Bezier from R to B's lane, its control point on the lane's line; ramp_bend
    # moves it along (small: a late, sharp bend; large: a long, gentle one)
    cx = -lr * s["ramp_bend"]
    ramp = [((1 - t) ** 2 * -lr + 2 * (1 - t) * t * cx, (1 - t) ** 2 * (y0 - dy) + (2 * (1 - t) * t + t * t) * y0)
            for t in np.linspace(0, 1, 12)]
    ramp[-1] = (0.0, y0)
    p.edge("up", "U", "A", n, v, 3)
    p.edge("main", "A", "B", n, vm, 3)
    p.edge("ramp", "R", "B", 1, min(v, kmh(80)), 1, shape=ramp)
    p.edge("accel", "B", "C", n + 1, vm, 3)
    r = s["exit_radius_m"]  # the exit bends over 250 m on this radius (left > 0)
    a = 250.0 / abs(r)
    cyc = r  # centre above (left) or below (right) the road
    pts = [(L + abs(r) * math.sin(a * t), cyc - r * math.cos(a * t)) for t in np.linspace(0, 1, 16)]
    p.node("D", *pts[-1])
    p.edge("out", "C", "D", n, vm, 3, shape=pts)
    p.conn("ramp", "accel", 0, 0)
    for k in range(n):
        p.conn("main", "accel", k, k + 1)
        p.conn("accel", "out", k + 1, k)
    ego = {"route": ["ramp", "accel", "out"], "depart_lane": 0, "depart_pos_m": 20.0, "merge": (L / 2, y0)}
    flows = [{"route": ["up", "main", "accel", "out"], "depart_lane": k} for k in range(n)]
    return p, ego, flows


def _lane_drop(s: dict) -> tuple[Plain, dict, list[dict]]:
    n, v = s["lanes"], kmh(s["speed_kmh"])
    vz = kmh(min(s["zone_kmh"], s["speed_kmh"])) if s["congested"] else v
    p = Plain()
    d = s["drop_m"]
    p.node("U", -400, 0); p.node("A", -d, 0); p.node("Z", 0, 0, "zipper"); p.node("D", 300, 0)
    p.edge("up", "U", "A", n - 1, v, 3)
    p.edge("main", "A", "Z", n, vz, 3)  # lane 0 is added at A: the ego's, fed by no lane of up
    p.edge("out", "Z", "D", n - 1, vz, 3)
    for k in range(n - 1):
        p.conn("up", "main", k, k + 1)
    p.conn("main", "out", 0, 0)
    for k in range(1, n):
        p.conn("main", "out", k, k - 1)
    ego = {"route": ["main", "out"], "depart_lane": 0, "depart_pos_m": 5.0, "merge": (0.0, -(n - 0.5) * LANE_W_M)}
    flows = [{"route": ["up", "main", "out"], "depart_lane": k} for k in range(n - 1)]
    return p, ego, flows


ARMS = ("s", "e", "n", "w")  # counter-clockwise: the ring runs s -> e -> n -> w


def _roundabout(s: dict) -> tuple[Plain, dict, list[dict]]:
    R, v = s["radius_m"], kmh(s["speed_kmh"])
    v_ring = min(v, math.sqrt(2.5 * R))  # ~2.5 m/s^2 lateral
    p = Plain()
    angles = {"s": -90.0, "e": 0.0, "n": 90.0, "w": 180.0}
    for k, a in angles.items():
        p.node(f"r{k}", R * math.cos(math.radians(a)), R * math.sin(math.radians(a)))
        p.node(k.upper(), (R + 150) * math.cos(math.radians(a)), (R + 150) * math.sin(math.radians(a)))
        p.edge(f"{k}_in", k.upper(), f"r{k}", 1, v, 2)
        p.edge(f"{k}_out", f"r{k}", k.upper(), 1, v, 2)
    ring = {}
    for j, k in enumerate(ARMS):
        nxt = ARMS[(j + 1) % 4]
        a0 = angles[k]
        ring[k] = f"ring_{k}{nxt}"
        p.edge(ring[k], f"r{k}", f"r{nxt}", 1, v_ring, 5, shape=_arc(0, 0, R, a0, a0 + 90))
    p.roundabouts.append({"nodes": " ".join(f"r{k}" for k in ARMS), "edges": " ".join(ring.values())})

    def path(entry: str, exits: int) -> list[str]:
        j = ARMS.index(entry)
        return [f"{entry}_in"] + [ring[ARMS[(j + m) % 4]] for m in range(exits)] + [f"{ARMS[(j + exits) % 4]}_out"]

    ego = {"route": path("s", s["exit"]), "depart_lane": 0, "depart_pos_m": 60.0, "merge": (0.0, -R)}
    # circulating traffic from the other three arms, each to the arm before the south one's (so
    # that it passes the ego's entry), and some leaving earlier
    flows = [{"route": path("w", 1), "depart_lane": 0}, {"route": path("n", 2), "depart_lane": 0},
             {"route": path("e", 3), "depart_lane": 0}, {"route": path("w", 3), "depart_lane": 0}]
    return p, ego, flows


def _signal(s: dict) -> tuple[Plain, dict, list[dict]]:
    n, v = s["lanes"], kmh(s["speed_kmh"])
    vz = kmh(s["zone_kmh"]) if s["congested"] else v
    p = Plain()
    p.node("W0", -450, 0); p.node("W", -300, 0); p.node("C", 0, 0, "traffic_light"); p.node("E", 300, 0)
    p.node("G", -120, 0); p.node("F", 120, 0); p.node("S", 0, -150)
    p.edge("ww", "W0", "W", n, v, 3)  # no traffic departs here: the main-road ego's start, clear of the stream
    p.edge("wc", "W", "C", n, v, 3); p.edge("ce", "C", "F", n, vz, 3); p.edge("ce_out", "F", "E", n, vz, 3)
    p.edge("ec", "E", "C", n, v, 3); p.edge("cw", "C", "G", n, vz, 3); p.edge("cw_out", "G", "W", n, vz, 3)
    p.edge("sc", "S", "C", 1, kmh(40), 1); p.edge("cs", "C", "S", 1, kmh(40), 1)
    route = {"right": ["sc", "ce", "ce_out"], "left": ["sc", "cw", "cw_out"],
             "main_left": ["ww", "wc", "cs"]}[s["turn"]]  # main_left: a permissive left turn across the oncoming stream
    ego = {"route": route, "depart_lane": n - 1 if s["turn"] == "main_left" else 0, "depart_pos_m": 60.0,
           "merge": (0.0, 0.0)}
    flows = ([{"route": ["wc", "ce", "ce_out"], "depart_lane": k} for k in range(n)]
             + [{"route": ["ec", "cw", "cw_out"], "depart_lane": k} for k in range(n)])
    return p, ego, flows


BUILDERS = {"onramp": _onramp, "lane_drop": _lane_drop, "roundabout": _roundabout, "signal": _signal}
DESCRIPTIONS = {
    "onramp": "held-out on-ramp: {lanes} lanes at {speed_kmh:.0f} km/h, a {accel_m:.0f} m acceleration lane",
    "lane_drop": "held-out lane drop: {lanes} lanes to {lanes_after} at {speed_kmh:.0f} km/h, {drop_m:.0f} m to the zipper",
    "roundabout": "held-out roundabout: radius {radius_m:.0f} m, exit {exit}, arms at {speed_kmh:.0f} km/h",
    "signal": "held-out signalised T-junction ({turn} turn), {lanes} lane(s) each way at {speed_kmh:.0f} km/h",
}


def name(i: int) -> str:
    return f"heldout_{i:04d}"


def build(i: int, root: Path) -> Path:
    """Write network i as the scenario folder root/heldout_<i> (plain/, net.net.xml,
    scenario.toml, spec.json); deterministic. Returns the folder."""
    s = spec(i)
    plain, ego, flows = BUILDERS[s["kind"]](s)
    folder = Path(root) / name(i)
    files = write_plain(plain, folder / "plain", name(i))
    net = netconvert(files, folder / "net.net.xml", name(i))
    goal, goal_pos = _goal(net, ego["route"][-1])
    route_len = _route_length(net, ego["route"][:-1]) - ego["depart_pos_m"] + goal_pos  # to the goal
    slowest = min(float(e["speed"]) for e in plain.edges if e["id"] in ego["route"])
    wait = 30.0 if s["kind"] == "signal" else 0.0  # a red phase and its queue
    time_limit = float(min(120.0, max(40.0, round(route_len / (0.5 * slowest) + 10.0 + wait))))
    rates = s["rates_vps"]
    lines = [f'description = "{DESCRIPTIONS[s["kind"]].format(lanes_after=s.get("lanes", 2) - 1, **s)}"',
             f"time_limit_s = {time_limit:.1f}", "static_limit_s = 6.0", "",
             "[ego]", f"route = {json.dumps(ego['route'])}", f"depart_lane = {ego['depart_lane']}",
             f"depart_pos_m = {ego['depart_pos_m']:.1f}", f"goal_xy_m = [{goal[0]:.2f}, {goal[1]:.2f}]",
             f"merge_xy_m = [{ego['merge'][0]:.2f}, {ego['merge'][1]:.2f}]", "",
             "[traffic]", "warmup_s = 60.0", "speed_factor_range = [0.7, 1.3]", "min_gap_range_m = [2.0, 6.0]"]
    for j, f in enumerate(flows):
        lines += ["", "[[traffic.flow]]", f"route = {json.dumps(f['route'])}", f"depart_lane = {f['depart_lane']}",
                  f"rate_vps = {rates[j % len(rates)]:.2f}", 'depart_speed = "max"']
    (folder / "scenario.toml").write_text(f"# generated by sumo_scenarios/heldout.py (network {i}); do not edit\n"
                                          + "\n".join(lines) + "\n")
    (folder / "spec.json").write_text(json.dumps(s, indent=1) + "\n")
    return folder


def _goal(net_file: Path, edge: str) -> tuple[tuple[float, float], float]:
    """A point on the last edge's rightmost car lane, 60 m in (or 10 m before its end), and
    that offset along the lane."""
    import sumolib  # lazy: the sim extra (static geometry only)

    lane = [ln for ln in sumolib.net.readNet(str(net_file)).getEdge(edge).getLanes() if ln.allows("passenger")][0]
    pos = min(60.0, lane.getLength() - 10.0)
    x, y = sumolib.geomhelper.positionAtShapeOffset(lane.getShape(), pos)
    return (float(x), float(y)), pos


def _route_length(net_file: Path, route: list[str]) -> float:
    import sumolib

    net = sumolib.net.readNet(str(net_file), withInternal=False)
    return float(sum(net.getEdge(e).getLength() for e in route))


def parse_ids(text: str) -> list[int]:
    """'0-49' or '3,7,1000-1003' -> ids; ValueError with the accepted forms."""
    out: list[int] = []
    try:
        for part in (p.strip() for p in text.split(",") if p.strip()):
            a, _, b = part.partition("-")
            lo, hi = int(a), int(b) if b else int(a)
            if hi < lo or lo < 0:
                raise ValueError
            out += range(lo, hi + 1)
    except ValueError:
        raise ValueError(f"--ids {text!r}: give ids >= 0 as 'A-B' or 'A,B,C'") from None
    if not out:
        raise ValueError(f"--ids {text!r}: no ids")
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m sumo_scenarios.heldout", description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, required=True, help="folder to write the scenario folders into")
    ap.add_argument("--ids", default=f"{RESERVED.start}-{RESERVED.stop - 1}",
                    help=f"network ids (default {RESERVED.start}-{RESERVED.stop - 1}: the reserved set; "
                         f"develop on ids >= {DEV_START})")
    args = ap.parse_args(argv)
    try:
        ids = parse_ids(args.ids)
    except ValueError as e:
        print(f"heldout: {e}", file=sys.stderr)
        return 2
    kinds: dict[str, int] = {}
    for i in ids:
        build(i, args.out)
        k = spec(i)["kind"]
        kinds[k] = kinds.get(k, 0) + 1
    print(f"{len(ids)} held-out networks -> {args.out} ({', '.join(f'{v} {k}' for k, v in sorted(kinds.items()))})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
