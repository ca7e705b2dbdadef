"""Randomized traffic for a scenario and seed, like the paper's traffic manager; numpy + stdlib only.

`write_routes` writes one SUMO route file: every driver is an explicit `<vehicle>` with its own
vType drawn from `np.random.default_rng(seed)` (target-speed factor, minimum gap, reaction time,
imperfection, lane-change and junction temperament), departing at Poisson times per flow lane.
It also holds the ego's vType `ego` and route `ego_route`, so after the warm-up the bridge calls
`libsumo.vehicle.add("ego", "ego_route", typeID="ego", departLane=..., departPos=...)`.
Seed s gives a byte-identical file (seeds 0-19 are the benchmark). `sumo_args` is the headless
SUMO option list for that file.
"""
from __future__ import annotations

from pathlib import Path
from xml.sax.saxutils import quoteattr

import numpy as np

from sumo_scenarios import Scenario

EGO_TYPE_ID = "ego"
EGO_ROUTE_ID = "ego_route"
EGO_LENGTH_M = 4.5
EGO_WIDTH_M = 1.8

# Per-driver parameter ranges, uniform; speedFactor and minGap come from the scenario (paper values).
TAU_RANGE_S = (0.5, 1.5)            # desired time headway / reaction
SIGMA_RANGE = (0.0, 0.5)            # Krauss driver imperfection
ACCEL_RANGE_MPS2 = (2.0, 3.5)
DECEL_RANGE_MPS2 = (4.0, 5.5)
LENGTH_RANGE_M = (4.2, 5.2)
LC_COOPERATIVE_RANGE = (0.0, 1.0)   # willingness to open a gap for a merging car
LC_ASSERTIVE_RANGE = (0.7, 2.5)     # accepts smaller gaps when changing lanes
LC_SPEEDGAIN_RANGE = (0.2, 1.5)
LC_KEEPRIGHT_RANGE = (0.0, 1.0)
JM_TIMEGAP_MINOR_RANGE_S = (0.5, 2.0)   # gap a minor-road driver accepts at junctions
IMPATIENCE_RANGE = (0.0, 0.5)
PERSON_SPEED_RANGE_MPS = (1.0, 1.5)


def _attrs(d: dict) -> str:
    return " ".join(f"{k}={quoteattr(str(v))}" for k, v in d.items())


def _u(rng: np.random.Generator, r: tuple[float, float]) -> float:
    return float(rng.uniform(r[0], r[1]))


def _poisson_times(rng: np.random.Generator, rate: float, duration_s: float) -> list[float]:
    times, t = [], float(rng.exponential(1.0 / rate))
    while t < duration_s:
        times.append(t)
        t += float(rng.exponential(1.0 / rate))
    return times


def _driver_type(rng: np.random.Generator, type_id: str, sc: Scenario) -> str:
    a = {
        "id": type_id, "vClass": "passenger",
        "length": f"{_u(rng, LENGTH_RANGE_M):.2f}", "width": "1.80",
        "speedFactor": f"{_u(rng, sc.speed_factor_range):.3f}", "speedDev": "0",
        "minGap": f"{_u(rng, sc.min_gap_range_m):.2f}",
        "tau": f"{_u(rng, TAU_RANGE_S):.2f}", "sigma": f"{_u(rng, SIGMA_RANGE):.2f}",
        "accel": f"{_u(rng, ACCEL_RANGE_MPS2):.2f}", "decel": f"{_u(rng, DECEL_RANGE_MPS2):.2f}",
        "emergencyDecel": "9.0",
        "lcCooperative": f"{_u(rng, LC_COOPERATIVE_RANGE):.2f}",
        "lcAssertive": f"{_u(rng, LC_ASSERTIVE_RANGE):.2f}",
        "lcSpeedGain": f"{_u(rng, LC_SPEEDGAIN_RANGE):.2f}",
        "lcKeepRight": f"{_u(rng, LC_KEEPRIGHT_RANGE):.2f}",
        "jmTimegapMinor": f"{_u(rng, JM_TIMEGAP_MINOR_RANGE_S):.2f}",
        "impatience": f"{_u(rng, IMPATIENCE_RANGE):.2f}",
    }
    return f"    <vType {_attrs(a)}/>\n"


def write_routes(scenario: Scenario, seed: int, path: Path, duration_s: float) -> Path:
    """Write the route file of (scenario, seed) with departures in [0, duration_s); return path.

    Departures per flow lane are Poisson at the flow's rate; vehicles are listed sorted by
    depart time (ties: flow order), each preceded by its own vType."""
    rng = np.random.default_rng(seed)
    events: list[tuple[float, int, int, str]] = []  # (depart_s, kind, index, xml)
    for fi, flow in enumerate(scenario.flows):
        for k, t in enumerate(_poisson_times(rng, flow.rate_vps, duration_s)):
            vid = f"f{fi}.{k}"
            veh = {"id": vid, "type": f"t_{vid}", "route": f"r{fi}", "depart": f"{t:.2f}",
                   "departLane": str(flow.depart_lane), "departSpeed": flow.depart_speed}
            xml = _driver_type(rng, f"t_{vid}", scenario) + f"    <vehicle {_attrs(veh)}/>\n"
            events.append((round(t, 2), 0, len(events), xml))
    for pi, ped in enumerate(scenario.pedestrians):
        for k, t in enumerate(_poisson_times(rng, ped.rate_pps, duration_s)):
            person = {"id": f"p{pi}.{k}", "depart": f"{t:.2f}"}
            walk = {"edges": " ".join(ped.edges), "speed": f"{_u(rng, PERSON_SPEED_RANGE_MPS):.2f}"}
            xml = f"    <person {_attrs(person)}>\n        <walk {_attrs(walk)}/>\n    </person>\n"
            events.append((round(t, 2), 1, len(events), xml))
    events.sort(key=lambda e: (e[0], e[2]))

    ego_type = {"id": EGO_TYPE_ID, "vClass": "passenger", "length": f"{EGO_LENGTH_M}", "width": f"{EGO_WIDTH_M}",
                "minGap": "0.5", "speedFactor": "1", "speedDev": "0", "color": "1,0,0"}
    head = [f"<!-- {scenario.name}, seed {seed}, {duration_s:g} s: written by bridge/traffic.py -->\n", "<routes>\n",
            f"    <vType {_attrs(ego_type)}/>\n",
            f"    <route id={quoteattr(EGO_ROUTE_ID)} edges={quoteattr(' '.join(scenario.ego_route))}/>\n"]
    head += [f"    <route id=\"r{fi}\" edges={quoteattr(' '.join(f.route))}/>\n" for fi, f in enumerate(scenario.flows)]
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("".join(head) + "".join(e[3] for e in events) + "</routes>\n")
    return path


def sumo_args(scenario: Scenario, route_file: Path, seed: int) -> list[str]:
    """SUMO options for a headless, deterministic run (no binary name); each option once."""
    opts = {
        "-n": str(scenario.net_file), "--seed": str(seed),
        # ours first (the ego's vType and route), then a BYO network's own demand (bridge/byo.py)
        "-r": ",".join([str(route_file), *map(str, getattr(scenario, "route_files", ()))]),
        "--step-length": "0.1", "--default.action-step-length": "0.1", "--no-step-log": "true",
        "--time-to-teleport": "-1", "--collision.action": "warn", "--collision.check-junctions": "true",
        "--collision.mingap-factor": "0", "--no-warnings": "true",
    }
    return [x for kv in opts.items() for x in kv]
